"""The simulated CENTAURO, without Zenoh: position-controlled arms and torso with gravity compensation, a
base realising a pelvis twist reference the way CartesI/O does (clamped, expiring), and squatting through the
legs' joints so the wheels stay on the floor.

sim.base = "wheels" (default): a free-floating pelvis carried by the legs' servos and driven by its four
steered wheels on the floor (`locomotion`, `wheels`); the pelvis pose and twist are measured.
sim.base = "ideal": planar base joints (x, y, z, yaw) velocity-servoed to the twist; no roll/pitch, no slip,
no steering; kept for fast tests.

Frames: world (MuJoCo), pelvis, torso_2. Quaternions are wxyz.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import mujoco
import numpy as np

from locoman.core import model as rm
from locoman.core.fast import index
from locoman.robot_models import scene_xml
from locoman.schemas.config import SimConfig

from .drives import BaseGuard, Drives, arm_parts, support_margin
from .wheels import FREE_JOINT, WheelsBase

_BADQPOS, _BADQVEL, _BADQACC = (int(w) for w in (mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL,
                                                  mujoco.mjtWarning.mjWARN_BADQACC))


@dataclass
class _ArmRef:
    q_ref: np.ndarray  # (N,) [rad]
    qd_ref: np.ndarray  # (N,) [rad/s]
    stamp_ns: int = -1
    seq: int = -1


@dataclass
class _BaseRef:
    v: np.ndarray = field(default_factory=lambda: np.zeros(3))  # [m/s] pelvis frame, z = squat rate
    wz: float = 0.0  # [rad/s]
    stamp_ns: int = -1
    seq: int = -1


class SimCore:
    def __init__(self, cfg: SimConfig, dt: float) -> None:
        self.cfg = cfg
        self.m = mujoco.MjModel.from_xml_path(cfg.scene or str(scene_xml(cfg.base)))
        wheels = mujoco.mj_name2id(self.m, mujoco.mjtObj.mjOBJ_JOINT, FREE_JOINT) >= 0
        if wheels != (cfg.base == "wheels"):
            raise ValueError(f"sim.base = {cfg.base!r} but the scene {cfg.scene or scene_xml(cfg.base)} has "
                             f"{'a free pelvis (wheels)' if wheels else 'the ideal base joints'}")
        self.d = mujoco.MjData(self.m)
        self._warnings = self.d.warning.number  # (a view: MuJoCo's count of each warning, as it counts them)
        m = self.m
        key = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_KEY, "home")
        mujoco.mj_resetDataKeyframe(m, self.d, key)
        mujoco.mj_forward(m, self.d)
        self.dt = dt
        nsub = dt / m.opt.timestep
        if abs(nsub - round(nsub)) > 1e-6 or round(nsub) < 1:
            raise ValueError(f"control period {dt} s is not a multiple of the model timestep {m.opt.timestep} s")
        self.nsub = int(round(nsub))
        self.dt_ns = int(round(dt * 1e9))
        self.k = 0  # tick
        jid = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, i): i for i in range(m.njnt)}
        self.names = tuple(n for n in jid if n not in rm.BASE_JOINTS and int(m.jnt_type[jid[n]]) in
                           (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)) and
                           m.jnt_bodyid[jid[n]] != 0 and not self._is_scene_joint(jid[n]))
        self.qadr = np.array(dtype=int, object=[m.jnt_qposadr[jid[n]] for n in self.names])
        self.vadr = np.array([m.jnt_dofadr[jid[n]] for n in self.names])
        act = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, i): i for i in range(m.nu)}
        self.wheels = WheelsBase(m, self.d) if wheels else None
        if not wheels:
            self.base_q = np.array([m.jnt_qposadr[jid[n]] for n in rm.BASE_JOINTS])
            self.base_v = np.array([m.jnt_dofadr[jid[n]] for n in rm.BASE_JOINTS])
            self.base_act = np.array([act[j] for j in rm.BASE_ACTUATORS])
        self.act = act
        self.arm_act = {a: np.array([act[j] for j in rm.ARM_JOINTS[a]]) for a in rm.ARMS}
        self.arm_dof = {a: np.array([m.jnt_dofadr[jid[j]] for j in rm.ARM_JOINTS[a]]) for a in rm.ARMS}
        self.arm_qadr = {a: np.array([m.jnt_qposadr[jid[j]] for j in rm.ARM_JOINTS[a]]) for a in rm.ARMS}
        self.leg_act = {j: act[j] for j in rm.LEG_JOINTS if j in act}
        # gravity compensation on the upper body (arms + torso): qfrc_applied = qfrc_bias on these dofs
        arms_dof = np.concatenate([self.arm_dof[a] for a in rm.ARMS])  # both arms, rm.ARMS order
        torso_dof = np.array([m.jnt_dofadr[jid[j]] for j in rm.TORSO_JOINTS], dtype=int)
        self._gc = index(np.sort(np.concatenate([arms_dof, torso_dof])))  # (sorted: a slice where they are a run)
        # the static load of the legs (so the position servos hold home, or a squat, without sag)
        self.leg_ff = rm.LegLoadFeedforward(m)
        # per tick: the same indices as slices where they are consecutive (views, not gathers: `fast.index`)
        self._leg_dof = index(self.leg_ff.dof_ids)
        self._arms_dof = index(arms_dof)
        # the arm actuators' damping kv (their biasprm[2] is -kv), for the velocity feed-forward
        self._arms_kv = np.concatenate([-m.actuator_biasprm[self.arm_act[a], 2] for a in rm.ARMS])
        self._q_ix, self._v_ix = index(self.qadr), index(self.vadr)
        self._names_list = list(self.names)  # (JointState's names: built once)
        self._substeps = 0
        self._leg_tau = self.leg_ff(self.d)
        home = self.d.qpos[self.qadr].copy()
        self.home = dict(zip(self.names, home, strict=True))
        # both arms' references in one array each (rm.ARMS order), each arm's `_ArmRef` holding views of its part
        self._q_ref = np.array([self.home[j] for a in rm.ARMS for j in rm.ARM_JOINTS[a]])
        self._qd_ref = np.zeros(len(self._q_ref))
        self.drives = Drives({a: self._q_ref[sl] for a, sl in arm_parts().items()}, self.arm_dof,
                             dt)  # the robot's own limits
        self.arm = {a: _ArmRef(q_ref=self._q_ref[sl], qd_ref=self._qd_ref[sl]) for a, sl in arm_parts().items()}
        self.base = _BaseRef()
        self._arms_q = index(np.concatenate([self.arm_qadr[a] for a in rm.ARMS]))
        self._arms_ctrl = index(np.concatenate([self.arm_act[a] for a in rm.ARMS]))
        lo, hi = rm.SQUAT_DZ_RANGE
        if cfg.squat_min < lo or cfg.squat_max > hi:
            raise ValueError(f"squat range [{cfg.squat_min}, {cfg.squat_max}] m exceeds what the legs reach "
                             f"[{lo}, {hi}] m (locoman.core.model.SQUAT_DZ_RANGE)")
        self.dz = 0.0  # pelvis height offset from home [m] (squat)
        self._dz_applied = None
        self.v_applied = np.zeros(3)  # [m/s] pelvis frame, what the base realised this tick (after clamps)
        self.wz_applied = 0.0
        sid = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_SENSOR, i): i for i in range(m.nsensor)}
        self.button_sensors = [sid[n] for n in sorted(s for s in sid if s.startswith("button_"))]
        self.box_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "box")
        self.ee_site = {a: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, rm.EE_SITE[a]) for a in rm.ARMS}
        self.button_threshold_n = 1.0  # [N] touch above this = pressed
        self.hand_body = {a: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, b)
                          for a, b in zip(rm.ARMS, ("ball1", "ball2"), strict=True)}
        self._cf = np.zeros(6)
        # the robot side's guard on the base (drives.BaseGuard), from the contacts of the last physics step
        pelvis = m.body("pelvis").id
        self.pelvis_body = pelvis
        robot_body = m.body_rootid == m.body_rootid[pelvis]  # (nbody,) bodies of the robot
        wheel_of = np.full(m.nbody, -1)  # body -> its wheel's index in rm.LEGS, or -1
        self._elliptic = int(m.opt.cone) == int(mujoco.mjtCone.mjCONE_ELLIPTIC)
        if wheels:
            for n, i in enumerate(rm.LEGS):
                wheel_of[m.body(f"wheel_{i}").id] = n
        # per geom, as plain lists (`contacts` reads a handful of contacts a tick): of the robot; its body's wheel or
        # -1; the floor
        self._geom_robot = robot_body[m.geom_bodyid].tolist()
        self._geom_wheel = wheel_of[m.geom_bodyid].tolist()
        self._geom_floor = ((m.geom_bodyid == 0) & (m.geom_type == int(mujoco.mjtGeom.mjGEOM_PLANE))).tolist()
        self._contact_site = np.array([m.site(s).id for s in rm.CONTACT_SITES]) if wheels else None
        self.guard = BaseGuard(dt)
        self.contact_force, self.wheel_loads = self.contacts()
        self.tip_margin = self._tip_margin()
        self._apply_legs()

    def _is_scene_joint(self, j: int) -> bool:
        """Joints of scene objects (the box's free joint, button sliders) are not robot joints."""
        b = self.m.jnt_bodyid[j]
        root = self.m.body_rootid[b]
        name = mujoco.mj_id2name(self.m, mujoco.mjtObj.mjOBJ_BODY, root)
        return name != "pelvis"

    @property
    def stamp_ns(self) -> int:
        return self.k * self.dt_ns

    # ---- commands ----------------------------------------------------------------------------------
    def set_arm(self, arm: str, q_ref: np.ndarray | list[float], qd_ref: np.ndarray | list[float], stamp_ns: int,
                seq: int) -> None:
        """The arm's reference q_ref [rad] and feed-forward qd_ref [rad/s] (its joints, the model's order), copied."""
        r = self.arm[arm]
        r.q_ref[:] = q_ref
        r.qd_ref[:] = qd_ref
        r.stamp_ns, r.seq = stamp_ns, seq

    def set_base(self, v: np.ndarray | list[float], wz: float, stamp_ns: int, seq: int) -> None:
        """The pelvis twist reference: v (3,) [m/s] pelvis frame (z: the squat rate), wz [rad/s]; copied."""
        self.base.v[:] = v
        self.base.wz = wz
        self.base.stamp_ns, self.base.seq = stamp_ns, seq

    def hold(self) -> None:
        """E-stop: arms hold their current reference with zero velocity, base stops now."""
        for a, r in self.arm.items():
            r.q_ref[:] = self.drives.arm[a].q  # where the servos' reference is now
            r.qd_ref[:] = 0.0
        self.drives.base.stop_now()
        self.base.v[:] = 0.0
        self.base.wz = 0.0
        self.base.stamp_ns = -1

    # ---- stepping ----------------------------------------------------------------------------------
    def _apply_legs(self) -> None:
        if self.wheels is not None or self._dz_applied == self.dz:  # (wheels: the locomotion layer's IK)
            return
        for j, val in rm.leg_targets_for_height(self.dz).items():
            if j in self.leg_act:
                self.d.ctrl[self.leg_act[j]] = val
        self._dz_applied = self.dz

    def step(self) -> None:
        """Advance one control tick with the references in force."""
        m, d, t = self.m, self.d, self.stamp_ns
        ttl = int(self.cfg.cmd_timeout_s * 1e9)
        for r in self.arm.values():
            if r.stamp_ns >= 0 and t - r.stamp_ns > ttl:
                r.qd_ref[:] = 0.0  # expired: hold position
        d.ctrl[self._arms_ctrl] = self.drives.arms.track(self._q_ref, self._qd_ref, d.qpos[self._arms_q],
                                                         self.cfg.arm_lead_max_rad, self.guard.tipping)
        b = self.base
        if b.stamp_ns < 0 or t - b.stamp_ns > ttl:
            v, wz = np.zeros(3), 0.0  # expired (CartesI/O TTL): stop
        else:
            v, wz = b.v.copy(), b.wz
        sp = math.hypot(v[0], v[1])
        if sp > self.cfg.base_v_max:
            v[:2] *= self.cfg.base_v_max / sp
        v[2] = min(max(v[2], -self.cfg.squat_rate_max), self.cfg.squat_rate_max)
        wz = min(max(wz, -self.cfg.base_wz_max), self.cfg.base_wz_max)
        base = self.drives.base  # (to rest, gently, while a wheel is nearly unloaded)
        v, wz = self.guard.command(v, wz, self.tip_margin, self.cfg, base.v, base.wz)
        v, wz = self.drives.base.step(v, wz, self.cfg, self.dz)  # (its squat rate keeps dz in the legs' range)
        v = self.guard.realised(v, self.contact_force[:2], self.cfg)  # (none of it into a contact beyond the bound)
        self.drives.base.v[:] = v  # (the ramp goes on from what was realised)
        dz = min(max(self.dz + v[2] * self.dt, self.cfg.squat_min), self.cfg.squat_max)  # (rounding only)
        self.dz = dz
        if self.wheels is not None:
            self.wheels.apply(v, wz, dz, self.dt)
        else:
            yaw = d.qpos[self.base_q[3]]
            c, s = math.cos(yaw), math.sin(yaw)
            d.ctrl[self.base_act[0]] = c * v[0] - s * v[1]
            d.ctrl[self.base_act[1]] = s * v[0] + c * v[1]
            d.ctrl[self.base_act[2]] = wz
            self._apply_legs()
        self.v_applied, self.wz_applied = v, wz
        # velocity feed-forward through the actuator's damping: kv * qd_ref, both arms (the drives' qd: this tick's)
        ff = self._arms_kv * self.drives.arms.qd
        bias, applied = d.qfrc_bias, d.qfrc_applied
        for _ in range(self.nsub):
            applied[self._gc] = bias[self._gc]  # gravity compensation of the upper body
            if self._substeps % 10 == 0:  # the static load changes slowly: refresh every 10 steps
                self._leg_tau = self.leg_ff(d)
            applied[self._leg_dof] = self._leg_tau
            self._substeps += 1
            applied[self._arms_dof] += ff
            mujoco.mj_step(m, d)
            self.drives.saturate(d.qvel)
        self.contact_force, self.wheel_loads = self.contacts()
        self.tip_margin = self._tip_margin()
        self.k += 1

    # ---- readout -----------------------------------------------------------------------------------
    def joint_state(self) -> dict:
        d = self.d
        if self.wheels is not None:  # measured from the free joint
            pos, quat, lin, ang = self.wheels.pelvis()
        else:
            x, y, z, yaw = (float(d.qpos[i]) for i in self.base_q)
            vx, vy, vz, wyaw = (float(d.qvel[i]) for i in self.base_v)
            pos, quat = [x, y, z], [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
            lin, ang = [vx, vy, vz], [0.0, 0.0, wyaw]
        return dict(names=self._names_list, q=d.qpos[self._q_ix].tolist(), dq=d.qvel[self._v_ix].tolist(),
                    pelvis_pos=pos, pelvis_quat=quat, pelvis_lin_vel=lin, pelvis_ang_vel=ang)

    def scene_state(self) -> dict:
        d = self.d
        mujoco.mj_kinematics(self.m, d)  # positions of the state after the last step (mj_step leaves them one behind)
        forces = [max(float(d.sensordata[self.m.sensor_adr[s]]), 0.0) for s in self.button_sensors]
        box_pos = d.xpos[self.box_body].tolist() if self.box_body >= 0 else [0.0, 0.0, 0.0]
        box_quat = d.xquat[self.box_body].tolist() if self.box_body >= 0 else [1.0, 0.0, 0.0, 0.0]
        return dict(box_pos=box_pos, box_quat=box_quat, buttons=[f > self.button_threshold_n for f in forces],
                    button_force=forces, ee_pos={a: d.site_xpos[s].tolist() for a, s in self.ee_site.items()},
                    hand_force=self.hand_forces())

    def contacts(self) -> tuple[np.ndarray, np.ndarray | None]:
        """From the last physics step: the net force [N] (pelvis frame, (3,)) the world exerts on the robot through
        its contacts, the floor's left out; and each wheel's normal load on the floor [N] ((4,), in
        rm.LEGS order; None for the ideal base, which has no wheels). (A loop over plain lists: a tick has a handful
        of contacts, where numpy's per-call cost is most of the time.)"""
        m, d = self.m, self.d
        f = None
        loads = [0.0] * len(rm.LEGS) if self.wheels is not None else None
        n = d.ncon
        if n:
            con = d.contact
            robot, wheel_of, floor = self._geom_robot, self._geom_wheel, self._geom_floor
            efc = con.efc_address[:n].tolist() if loads is not None and self._elliptic else None
            efc_force = d.efc_force if efc is not None else None
            frames = None
            for i, (g0, g1) in enumerate(con.geom[:n].tolist()):
                r0 = robot[g0]
                if r0 == robot[g1]:  # within the robot, or the world's own
                    continue
                mine, other = (g0, g1) if r0 else (g1, g0)  # the robot's geom, the world's
                if floor[other]:  # (the floor's push is not what the base drives into)
                    w = wheel_of[mine]
                    if loads is not None and w >= 0:
                        if efc is not None:  # the normal force: the first of the contact's efc rows (mj_contactForce's)
                            loads[w] += float(efc_force[efc[i]])
                        else:
                            mujoco.mj_contactForce(m, d, i, self._cf)
                            loads[w] += float(self._cf[0])
                    continue
                if frames is None:
                    frames, f = con.frame[:n], np.zeros(3)
                mujoco.mj_contactForce(m, d, i, self._cf)
                fw = frames[i].reshape(3, 3).T @ self._cf[:3]  # on geom[1]'s body
                f += -fw if r0 else fw
        if f is None:  # (only the floor's contacts: nothing to turn into the pelvis frame)
            f_pelvis = np.zeros(3)
        else:
            f_pelvis = d.xmat[self.pelvis_body].reshape(3, 3).T @ f
        return f_pelvis, (np.array(loads) if loads is not None else None)

    def _tip_margin(self) -> float | None:
        """The tipping margin [m] (drives.support_margin) of the wheels' loads at their contact sites; None for the
        ideal base."""
        if self.wheel_loads is None:
            return None
        return support_margin(self.d.site_xpos[self._contact_site][:, :2], self.wheel_loads)

    def hand_forces(self) -> dict[str, float]:
        """Total normal contact force [N] on each hand's ball from bodies that are not the robot."""
        m, d = self.m, self.d
        out = {a: 0.0 for a in self.hand_body}
        robot_root = m.body("pelvis").id
        for i in range(d.ncon):
            c = d.contact[i]
            b1, b2 = m.geom_bodyid[c.geom[0]], m.geom_bodyid[c.geom[1]]
            for a, hb in self.hand_body.items():
                other = b2 if b1 == hb else b1 if b2 == hb else -1
                if other >= 0 and m.body_rootid[other] != robot_root:
                    mujoco.mj_contactForce(m, d, i, self._cf)
                    out[a] += abs(float(self._cf[0]))
        return out

    def finite(self) -> bool:
        """False once a step diverged: MuJoCo found a NaN, an infinity or a huge value in qpos, qvel or qacc (its
        mj_checkPos / mj_checkVel / mj_checkAcc, every step). It then resets the data (auto-reset), so every number
        is finite again and the robot stands at the model's qpos0: the numbers alone would not show it, MuJoCo's
        warning counts do."""
        w = self._warnings
        return bool(w[_BADQPOS] + w[_BADQVEL] + w[_BADQACC] == 0)
