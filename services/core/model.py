"""The CENTAURO model: names, limits, home pose, MuJoCo / pinocchio loaders, fast arm kinematics, squat IK.

One model file, `robot_models/centauro/centauro.xml` (MJCF, generated from the public model facts; see its
README), is read by both MuJoCo and pinocchio. Conventions:

* Frames: world = pelvis frame at home (x forward, y left, z up). The arm Jacobian frame is `torso_2`, as in
  the paper (Fig. 3). End-effectors are the ball-tip sites `ee_left` / `ee_right`; `arm1_8` / `arm2_8` (ball
  centres) are kept for CartesI/O parity.
* Quaternions: MuJoCo (and the MJCF) are wxyz; pinocchio's `Quaternion.coeffs()` are xyzw.
* Units: m, rad, s, kg, N, N m.
* Base: ideal (`base_x`, `base_y`, `base_z`, `base_yaw`; no roll/pitch), pelvis origin at base_z above the
  floor. qpos0 (all zeros) is not a standing pose: start from the keyframe `home`.

Pure core: never imports zenoh.
"""

from __future__ import annotations

import functools
from collections.abc import Iterable

import mujoco
import numpy as np
import pinocchio as pin

from locoman.core.errors import InvalidParameter
from locoman.robot_models import CENTAURO_SCENE_XML, CENTAURO_XML
from locoman.schemas.config import SQUAT_REACH

ARMS = ("left", "right")
ARM_JOINTS: dict[str, tuple[str, ...]] = {
    "left": tuple(f"j_arm1_{k}" for k in range(1, 7)),
    "right": tuple(f"j_arm2_{k}" for k in range(1, 7)),
}
EE_SITE: dict[str, str] = {"left": "ee_left", "right": "ee_right"}  # ball tips
BALL_SITE: dict[str, str] = {"left": "arm1_8", "right": "arm2_8"}  # ball centres (CartesI/O EE frames)
REFERENCE_BODY = "torso_2"  # the Jacobian frame, as in the paper
BASE_JOINTS = ("base_x", "base_y", "base_z", "base_yaw")
BASE_ACTUATORS = ("base_x", "base_y", "base_yaw")  # velocity servos [m/s, m/s, rad/s]; base_z is passive
TORSO_JOINTS = ("torso_yaw",)
LEGS = (1, 2, 3, 4)  # 1 front-left, 2 front-right, 3 hind-left, 4 hind-right
LEG_JOINT_KINDS = ("hip_yaw", "hip_pitch", "knee_pitch", "ankle_pitch", "ankle_yaw")
LEG_JOINTS: tuple[str, ...] = tuple(f"{k}_{i}" for i in LEGS for k in LEG_JOINT_KINDS)  # position-servoed
WHEEL_JOINTS: tuple[str, ...] = tuple(f"j_wheel_{i}" for i in LEGS)  # velocity-servoed
WHEEL_BODIES: tuple[str, ...] = tuple(f"wheel_{i}" for i in LEGS)
CONTACT_SITES: tuple[str, ...] = tuple(f"contact_{i}" for i in LEGS)  # wheel/ground contact frames
# Joints with position servos (actuator name = joint name): the keys of home_q().
POSITION_JOINTS: tuple[str, ...] = TORSO_JOINTS + ARM_JOINTS["left"] + ARM_JOINTS["right"] + LEG_JOINTS

# URDF velocity limits [rad/s] (facts §2, centauro_urdf limits.urdf.xacro). Position limits live in the MJCF.
VELOCITY_LIMITS: dict[str, float] = {
    "torso_yaw": 5.7,
    **{f"j_arm{a}_{k}": v for a in (1, 2) for k, v in zip(range(1, 7), (3.86, 3.86, 6.06, 6.06, 11.72, 11.72),
                                                           strict=True)},
    **{f"{k}_{i}": v for i in LEGS for k, v in zip(LEG_JOINT_KINDS, (8.8, 8.8, 8.8, 8.1, 20.0), strict=True)},
    **dict.fromkeys(WHEEL_JOINTS, 20.0),
}

# Squat range of leg_targets_for_height [m] (pelvis height change from home); inputs are clamped to it. What the
# legs reach, defined with the sim's squat bounds in the config.
SQUAT_DZ_RANGE = SQUAT_REACH
_SQUAT_DZ_STEP = 0.0025  # [m] table spacing (linear interpolation error < 0.01 mm)


class UnknownNameError(InvalidParameter):
    """A joint / arm name that the CENTAURO model does not have; the message lists the valid ones."""


def _check(kind: str, name: str, valid: Iterable[str]) -> None:
    valid = tuple(valid)
    if name not in valid:
        raise UnknownNameError(f"unknown {kind} {name!r}; valid {kind}s: {', '.join(valid)}")


# ----------------------------------------------------------------------------------------------------------
# Loading


def load_mujoco(scene: bool = True) -> mujoco.MjModel:
    """A fresh MjModel of the scene (robot + floor + wall/buttons + table/box) or of the robot alone."""
    return mujoco.MjModel.from_xml_path(str(CENTAURO_SCENE_XML if scene else CENTAURO_XML))


def load_pinocchio() -> pin.Model:
    """A fresh pinocchio Model from the same MJCF (the four base joints become one composite joint)."""
    return pin.buildModelFromMJCF(str(CENTAURO_XML))


@functools.cache
def _mj_robot() -> mujoco.MjModel:  # read-only, shared
    return load_mujoco(scene=False)


@functools.cache
def _pin_robot() -> pin.Model:  # read-only, shared
    return load_pinocchio()


# ----------------------------------------------------------------------------------------------------------
# Limits and home


def joint_limits(names: Iterable[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lower (n,) [rad], upper (n,) [rad], vmax (n,) [rad/s]) of torso/arm/leg/wheel joints.

    Wheels are continuous: lower = -inf, upper = +inf.
    """
    names = list(names)
    for n in names:
        _check("joint", n, VELOCITY_LIMITS)
    m = _mj_robot()
    lo, hi = np.full(len(names), -np.inf), np.full(len(names), np.inf)
    for k, n in enumerate(names):
        j = m.joint(n)
        if m.jnt_limited[j.id]:
            lo[k], hi[k] = j.range
    return lo, hi, np.array([VELOCITY_LIMITS[n] for n in names])


def home_q() -> dict[str, float]:
    """Home joint targets [rad] of the position-servoed joints (POSITION_JOINTS), from keyframe `home`."""
    m = _mj_robot()
    qpos = m.key("home").qpos
    return {n: float(qpos[m.joint(n).qposadr[0]]) for n in POSITION_JOINTS}


def home_pelvis_height() -> float:
    """Pelvis height above the floor at home [m] (base_z of the `home` keyframe)."""
    m = _mj_robot()
    return float(m.key("home").qpos[m.joint("base_z").qposadr[0]])


def _pin_q(model: pin.Model, values: dict[str, float]) -> np.ndarray:
    """pinocchio configuration with the named 1-dof joints set (others at zero; base at the pelvis origin)."""
    q = pin.neutral(model)
    for n, v in values.items():
        q[model.joints[model.getJointId(n)].idx_q] = v
    return q


# ----------------------------------------------------------------------------------------------------------
# Arm kinematics (1 kHz path)


class ArmKinematics:
    """Position and linear Jacobian of one arm's EE site (ball tip), in `torso_2`, arm joints only.

    A reduced pinocchio model of the arm chain (torso, other arm and legs locked at home) re-rooted at
    torso_2, so that one `computeFrameJacobian(LOCAL_WORLD_ALIGNED)` call gives both results in torso_2.
    The torso_2-frame results do not depend on the torso yaw; `torso_yaw` [rad] only sets
    `R_pelvis_torso` (3, 3) and `p_pelvis_torso` (3,) [m], the torso_2 pose in the pelvis frame, for callers
    that need pelvis-frame quantities (x_pelvis = R_pelvis_torso @ x_torso + p_pelvis_torso).
    """

    def __init__(self, arm: str, torso_yaw: float = 0.0) -> None:
        _check("arm", arm, ARMS)
        (lo,), (hi,), _ = joint_limits(TORSO_JOINTS)
        if not lo <= torso_yaw <= hi:
            raise InvalidParameter(f"torso_yaw {torso_yaw} rad is outside its limits [{lo}, {hi}] rad")
        self.arm = arm
        self.joint_names: tuple[str, ...] = ARM_JOINTS[arm]
        self.lower, self.upper, self.vmax = joint_limits(self.joint_names)  # (N,) [rad], [rad], [rad/s]
        self.torso_yaw = float(torso_yaw)

        full = _pin_robot()
        q_ref = _pin_q(full, {**home_q(), "torso_yaw": self.torso_yaw})
        keep = {full.getJointId(n) for n in self.joint_names}
        lock = [j for j in range(1, full.njoints) if j not in keep]
        model = pin.buildReducedModel(full, lock, q_ref)
        assert tuple(model.names[1:]) == self.joint_names, model.names  # chain order = ARM_JOINTS order

        data = model.createData()
        pin.framesForwardKinematics(model, data, pin.neutral(model))
        T_pelvis_torso = data.oMf[model.getFrameId(REFERENCE_BODY, pin.BODY)].copy()
        self.R_pelvis_torso = T_pelvis_torso.rotation.copy()
        self.p_pelvis_torso = T_pelvis_torso.translation.copy()
        # Re-root: the universe becomes torso_2 (the first arm joint hangs from the universe).
        T_torso_pelvis = T_pelvis_torso.inverse()
        model.jointPlacements[1] = T_torso_pelvis * model.jointPlacements[1]
        for i, fr in enumerate(model.frames):
            if fr.parentJoint == 0:
                fr.placement = T_torso_pelvis * fr.placement
                model.frames[i] = fr
        self._model = model
        self._data = model.createData()
        self._fid = model.getFrameId(EE_SITE[arm])

    def jacobian(self, q_arm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(p_ee (3,) [m], J (3, N) [m/rad]) of the EE site, linear part, arm joints only, in torso_2.

        p_dot_ee = J q_dot_arm: the linear Jacobian of the paper's manipulability ellipsoid and VTR (Eq. 1-4).
        """
        T, J = self._frame(q_arm)
        return T.translation.copy(), J[:3]

    def rotation(self, q_arm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(R (3, 3), J_w (3, N) [rad/rad]) of the EE site in torso_2: its orientation, and its angular Jacobian
        (omega = J_w q_dot_arm [rad/s], in torso_2)."""
        T, J = self._frame(q_arm)
        return T.rotation.copy(), J[3:]

    def _frame(self, q_arm: np.ndarray):
        """(placement, J (6, N): linear rows, then angular) of the EE site in torso_2 at q_arm."""
        J = pin.computeFrameJacobian(self._model, self._data, q_arm, self._fid, pin.LOCAL_WORLD_ALIGNED)
        return self._data.oMf[self._fid], J


# ----------------------------------------------------------------------------------------------------------
# Feedforward helpers for the simulator


def gravity_feedforward(m: mujoco.MjModel, d: mujoco.MjData, dof_ids: np.ndarray) -> np.ndarray:
    """tau_ff = qfrc_bias[dof_ids] [N m] (gravity + Coriolis of the state of the last mj_forward/mj_step).

    Written to `d.qfrc_applied[dof_ids]` it lets a position servo hold the arm without steady-state error;
    a joint torque is internal, so the arm's weight still reaches the floor.
    """
    return d.qfrc_bias[dof_ids]  # fancy indexing: a copy


class LegLoadFeedforward:
    """Static leg torques that carry the robot on its wheels: tau = g_leg(q) - sum_i J_i^T f_i [N m].

    g_leg = qfrc_bias on the leg dofs, J_i (3, nv) the Jacobian of wheel centre i, f_i = (0, 0, F_i) the
    vertical support force. F (4,) sums to the robot's weight m g and balances its moment about the CoM
    (sum F_i x_i = m g x_com, same for y); of that one-parameter family, the one closest to the equal share
    (min ||F - m g / 4||). Negative shares (CoM outside the support) are clipped and the rest rescaled.
    With it, home (or any squat pose) is a static equilibrium of the position servos: no sag.
    """

    def __init__(self, m: mujoco.MjModel) -> None:
        self.dof_ids = np.array([m.joint(n).dofadr[0] for n in LEG_JOINTS])  # (20,)
        first = self.dof_ids[:: len(LEG_JOINT_KINDS)]
        assert np.all(self.dof_ids.reshape(len(LEGS), -1) == first[:, None] + np.arange(len(LEG_JOINT_KINDS)))
        self._legs = [slice(int(a), int(a) + len(LEG_JOINT_KINDS)) for a in first]  # each leg's dofs
        self._wheels = np.array([m.body(n).id for n in WHEEL_BODIES])  # (4,)
        self._root = m.body("pelvis").id
        self._weight = float(m.body_subtreemass[self._root] * np.linalg.norm(m.opt.gravity))  # [N]
        self._m = m
        self._jac = np.zeros((3, m.nv))
        self._A = np.ones((3, len(LEGS)))

    def __call__(self, d: mujoco.MjData) -> np.ndarray:
        """(20,) [N m] leg torques for LEG_JOINTS, for `d.qfrc_applied[self.dof_ids]`."""
        W, A = self._weight, self._A
        A[1:] = (d.xpos[self._wheels, :2] - d.subtree_com[self._root, :2]).T  # wheel xy about the CoM
        # F = W/4 + A^T lam with A F = (W, 0, 0): the min-norm deviation from the equal share.
        F = W / 4 - A.T @ np.linalg.solve(A @ A.T, (W / 4) * np.array([0.0, A[1].sum(), A[2].sum()]))
        if F.min() < 0:
            F = np.clip(F, 0.0, None)
            F *= W / F.sum()
        tau = d.qfrc_bias[self.dof_ids]  # (20,) copy
        for k, (body, sl) in enumerate(zip(self._wheels, self._legs, strict=True)):
            mujoco.mj_jacBody(self._m, d, self._jac, None, body)
            tau[5 * k : 5 * k + 5] -= F[k] * self._jac[2, sl]
        return tau


# ----------------------------------------------------------------------------------------------------------
# Squatting


def _leg_ik(model, data, q, fid, idx_q, idx_v, p_goal, R_goal, iters: int = 50) -> np.ndarray:
    """Gauss-Newton on one leg's joints: contact frame to (p_goal, R_goal) in the pelvis frame."""
    for _ in range(iters):
        J = pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL_WORLD_ALIGNED)[:, idx_v]  # (6, 5)
        T = data.oMf[fid]
        err = np.concatenate([T.translation - p_goal, pin.log3(T.rotation @ R_goal.T)])  # (6,)
        if np.linalg.norm(err) < 1e-12:
            return q
        q[idx_q] -= np.linalg.lstsq(J, err, rcond=None)[0]
    raise RuntimeError(f"squat IK did not converge (|err| = {np.linalg.norm(err):.2e})")


@functools.cache
def _squat_table() -> tuple[np.ndarray, np.ndarray]:
    """(dz (K,) [m], leg targets (K, 20) [rad]) over SQUAT_DZ_RANGE; solved once by numeric IK."""
    model = _pin_robot()
    data = model.createData()
    lo, hi, _ = joint_limits(LEG_JOINTS)
    q_home = _pin_q(model, home_q())
    n_down = round(-SQUAT_DZ_RANGE[0] / _SQUAT_DZ_STEP)
    n_up = round(SQUAT_DZ_RANGE[1] / _SQUAT_DZ_STEP)
    dz = _SQUAT_DZ_STEP * np.arange(-n_down, n_up + 1)  # (K,)
    table = np.zeros((dz.size, len(LEG_JOINTS)))
    for i in LEGS:
        names = [f"{k}_{i}" for k in LEG_JOINT_KINDS]
        jids = [model.getJointId(n) for n in names]
        idx_q = [model.joints[j].idx_q for j in jids]
        idx_v = [model.joints[j].idx_v for j in jids]
        fid = model.getFrameId(CONTACT_SITES[i - 1])
        pin.framesForwardKinematics(model, data, q_home)
        p0, R0 = data.oMf[fid].translation.copy(), data.oMf[fid].rotation.copy()
        cols = [LEG_JOINTS.index(n) for n in names]
        for order in (range(n_down, -1, -1), range(n_down, dz.size)):  # from home outwards, warm-started
            q = q_home.copy()
            for k in order:
                q = _leg_ik(model, data, q, fid, idx_q, idx_v, p0 - np.array([0.0, 0.0, dz[k]]), R0)
                table[k, cols] = q[idx_q]
    assert np.all(table >= lo) and np.all(table <= hi), "SQUAT_DZ_RANGE leaves the leg joint limits"
    return dz, table


def leg_targets_for_height(dz: float) -> dict[str, float]:
    """Leg joint targets [rad] (LEG_JOINTS) that raise (dz > 0) or lower (dz < 0) the pelvis by dz [m].

    Squatting: each wheel contact keeps its home x, y (and the wheel its orientation) in the pelvis frame,
    while the pelvis-to-contact height becomes h_home + dz (h_home = home_pelvis_height()). Valid for dz in
    SQUAT_DZ_RANGE = (-0.20, +0.10) m; dz outside it is clamped. The table (2.5 mm spacing) is solved by
    Gauss-Newton IK on the first call (about 0.1 s) and linearly interpolated afterwards.
    """
    grid, table = _squat_table()
    x = (min(max(float(dz), grid[0]), grid[-1]) - grid[0]) / _SQUAT_DZ_STEP
    k = min(int(x), grid.size - 2)
    t = x - k
    q = (1.0 - t) * table[k] + t * table[k + 1]  # (20,)
    return dict(zip(LEG_JOINTS, q.tolist(), strict=True))
