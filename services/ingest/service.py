"""The ingest service: on every `state/joints` tick, turn the operator source into the operator messages of that
tick for every driven arm, and publish `mode`.

- force input: `operator/<arm>/force` with f = k_cam s(r) (Eq. 9), expressed in torso_2;
- velocity input (autonomy, Eq. 12): `operator/<arm>/velocity` (desired hand velocity, torso_2), then the force
  message with `input = "velocity"`;
- object input (Eq. 13): `operator/object/velocity` with xd* = K_cart f (f from the object's displacement by
  Eq. 9, K_cart = `base.K_cart`), then every arm's force message with that f and `input = "object"`.

Sources: `script` runs a scenario file (`ingest.script`, see `scenario.py` / `task.py`; empty: the scene's
buttons with the modelled operator), `file`, `udp`, `zenoh` (see `sources.py`). `operator/<arm>/raw` from a
device overrides the modelled operator for that arm while it is fresh and tracking.
"""

from __future__ import annotations

import logging

import msgspec
import numpy as np
import zenoh

from locoman.core import model as rm
from locoman.core.filters import ForceFilter
from locoman.core.frames import quat_yaw, yaw_rotation
from locoman.core.world import WorldKinematics
from locoman.schemas.graph import VTR_SERVICE
from locoman.schemas.keys import ARMS, params_from_attachment
from locoman.schemas.messages import (
    FORCE_MAX,
    LIN_VEL_MAX,
    CartesianVelocity,
    JointState,
    ModeState,
    OperatorForce,
    OperatorRaw,
    SceneState,
)
from locoman.shell.checks import check_joint_state
from locoman.shell.service import Service

from .scenario import load_scenario, resolve_targets
from .scene_gate import SceneGate
from .sources import LOST, FileSource, LatestSource, Raw, UdpSource
from .task import ArmPlan, Obs, TaskRunner, _Switcher

log = logging.getLogger("locoman")
STATE_NEEDS = (*rm.TORSO_JOINTS, *(j for a in ARMS for j in rm.ARM_JOINTS[a]))  # the joints the hands' poses need


def script_targets(path: str, wk: WorldKinematics, arms: list[str]) -> dict[str, list[np.ndarray]]:
    """Targets per arm [m, world]: from a scenario/script TOML (`[[targets]] arm=..., body=... | pos=[...]`), or by
    default the scene's buttons (`button_*` bodies) in order, for the first driven arm."""
    if path:
        ts = load_scenario(path).targets
    else:
        from .scenario import default_targets

        ts = default_targets(wk)
    return {a: [x.pos for x in v] for a, v in resolve_targets(ts, wk, arms).items()}


class IngestService(Service):
    def setup(self) -> None:
        cfg = self.cfg
        self.wk = WorldKinematics()
        self.pub = {a: self.publisher(self.keys.operator_force(a)) for a in ARMS}
        self.pub_vel = {a: self.publisher(self.keys.operator_velocity(a)) for a in ARMS}
        self.pub_obj = self.publisher(self.keys.operator_object_velocity)
        self.pub_mode = self.publisher(self.keys.mode, express=False)
        scripted = cfg.source == "script"  # (the modelled operator: the only one that reads the scene)
        self.gate = SceneGate(self.graph.scene_tick_ns, self.graph.clock == "lockstep" and scripted)
        self.hand_body = {a: int(self.wk.m.site_bodyid[self.wk.ee_site[a]]) for a in ARMS}
        # each hand at rest (the model's home posture), in the pelvis frame [m] (a fresh model is at home)
        pelvis0 = self.wk.d.qpos[self.wk.base_qadr[:3]].copy()
        self.rest_offset = {a: self.wk.ee_pos(a) - pelvis0 for a in ARMS}
        self.source = None
        self._scenario = load_scenario(cfg.script) if scripted and cfg.script else None
        self._start_over()
        if scripted:
            self.subscribe(self.keys.state_scene, SceneState, self._on_scene)
        elif cfg.source == "file":
            self.source = FileSource(cfg.file, cfg.loop)
        elif cfg.source == "udp":
            self.source = UdpSource(cfg.udp_host, cfg.udp_port, cfg.tracking_timeout_s, self._udp_reject)
            self.counters["udp_port"] = self.source.port
        # `operator/<arm>/raw` (the panel's drag handle, other devices) is always accepted: while it is fresh and
        # tracking it overrides the configured source for that arm; with source = "zenoh" it is the source.
        self.live = LatestSource(cfg.tracking_timeout_s)
        if cfg.source == "zenoh":
            self.source = self.live
        for a in ARMS:
            self.subscribe(self.keys.operator_raw(a), OperatorRaw, lambda m, a=a: self._on_raw(a, m), locked=False)
        self.subscribe(self.keys.state_joints, JointState, self._on_state,
                       validate=lambda m: check_joint_state(m, STATE_NEEDS))

    def _start_over(self) -> None:
        """The operator's state from the start: filters at rest, control points at the end-effectors, no tick
        stepped yet, a scripted task from its first phase (at setup, and when the sim's clock starts over)."""
        self._new_filters()
        self.cp = {a: "ee" for a in ARMS}
        self.last_tick_ns = -1  # the last operator tick stepped [ns]
        self.last_state_ns = -1  # the stamp of the last state received [ns]
        self.switcher = _Switcher()
        self.runner = (TaskRunner(self._scenario, self.cfg, self.cfg.mode, self.wk) if self.cfg.source == "script"
                       else None)

    def _new_filters(self) -> None:
        self.filters = {a: self._filter() for a in ARMS}
        self.obj_filter = self._filter()

    def _filter(self) -> ForceFilter:
        dt = self.graph.dt * self.graph.operator_every  # [s] it steps once per operator tick
        return ForceFilter(self.cfg.k_cam, dt, self.cfg.filter)

    def on_params(self, new) -> None:
        old = self.cfg
        self.cfg = new
        if (new.k_cam, new.filter) != (old.k_cam, old.filter):
            self._new_filters()
        self._mode_dirty = new.mode != old.mode
        if self.runner is not None:
            self.runner.set_mode(new.mode, new.operator)

    def _udp_reject(self, err: str) -> None:
        self.count("udp_rejected")
        self.last_error = f"udp: {err}"[:300]

    def _on_scene(self, m: SceneState) -> None:
        if (p := self.gate.on_scene(m)) is not None:  # a lockstep tick that waited for its scene
            self._on_state(p)

    def _on_raw(self, arm: str, m: OperatorRaw) -> None:
        self.live.put(arm, Raw(np.asarray(m.r), m.tracking, m.control_point))

    # ---- per tick ----------------------------------------------------------------------------------------
    def _source_plans(self, t: float) -> dict[str, ArmPlan]:
        """file / udp / zenoh sources (and live overrides): a displacement per driven arm."""
        out = {}
        for a in self.cfg.arms:
            live = self.live.get(a, t)
            raw = live if live.tracking else (self.source.get(a, t) if self.source is not None else LOST)
            if live.tracking:
                self.count("live_ticks")
            out[a] = ArmPlan("force", r=raw.r, tracking=raw.tracking, control_point=raw.control_point, person=True)
            if raw.tracking:
                self.switcher.see(a, raw.control_point)
        return out

    def _obs(self, m: JointState, t: float) -> Obs:
        wk, sc = self.wk, self.gate.scene
        live = {}
        for a in ARMS:
            x = self.live.get(a, t)
            if x.tracking:
                live[a] = x
                self.count("live_ticks")
        Rz = yaw_rotation(m.pelvis_quat)  # yaw-only pelvis
        rest = {a: np.asarray(m.pelvis_pos) + Rz @ self.rest_offset[a] for a in ARMS}
        return Obs(t=t, hand={a: wk.ee_pos(a) for a in ARMS}, rest=rest,
                   ball={a: wk.d.xpos[self.hand_body[a]].copy() for a in ARMS}, pelvis=np.asarray(m.pelvis_pos),
                   pressed=list(sc.buttons) if sc else [], box_pos=np.asarray(sc.box_pos) if sc else None,
                   box_yaw=quat_yaw(sc.box_quat) if sc else 0.0, hand_force=dict(sc.hand_force) if sc else {},
                   live=live)

    def on_new_clock(self, stamp_ns: int) -> None:
        """A restarted sim (the world is back at its start): the operator starts over too, filters at rest,
        control points at the end-effectors, a scripted task from its first phase."""
        self._start_over()
        self.gate.new_clock(stamp_ns)
        self.counters.pop("task_done_t", None)

    def _vtr_params(self, change: dict, k: int) -> None:
        """A phase's vtr params, decided at tick k. Lockstep: from tick k + 1 (`keys.params_from`), so the run
        repeats itself (taken at once, they landed on vtr's tick k or k + 1 by the machine's timing). The put
        is sent before this tick's operator input, and tick k + 1 exists only once the controllers answered that
        input and the sim stepped, so it reaches vtr first. Real time: at once."""
        att = params_from_attachment(k + self.graph.dt_ns) if self.graph.clock == "lockstep" else None
        # (express, at the operator messages' priority: not held in a batch while they go out, so it is ahead of
        # them on the link)
        self.session.put(self.keys.params(VTR_SERVICE), msgspec.json.encode(change), attachment=att, express=True,
                         priority=zenoh.Priority.REAL_TIME, congestion_control=zenoh.CongestionControl.BLOCK)

    def _on_state(self, m: JointState) -> None:
        tick = self.graph.operator_tick_ns(m.stamp_ns)
        repeated, self.last_state_ns = m.stamp_ns == self.last_state_ns, m.stamp_ns
        if repeated and tick == self.last_tick_ns:
            # the sim's lockstep nudge (a participant that joined late, a restarted controller, missed tick k):
            # this operator tick's input again, as it was, else that participant waits for it forever
            for p in (*self.pub.values(), *self.pub_vel.values(), self.pub_obj):
                p.resend()
            return
        if tick <= self.last_tick_ns:
            return  # a tick between operator ticks (or a repeated state of an older operator tick)
        if self.gate.on_state(m) is None:
            return  # lockstep: this tick's scene is not in yet (`scene_gate.py`); handled when it is
        self.last_tick_ns = tick  # realtime: the first state of an operator tick (in lockstep: that tick's)
        self.stamp_ns = k = m.stamp_ns
        self.wk.set_state(m.names, m.q, m.pelvis_pos, m.pelvis_quat)
        R = self.wk.R_world_torso()  # (3, 3) torso_2 -> world
        t = k / 1e9
        obj_r = None
        if self.runner is not None:
            plan = self.runner.step(self._obs(m, t))
            if plan.vtr_params:
                self._vtr_params(plan.vtr_params, k)
                log.info("phase %s: vtr params %s", plan.phase, plan.vtr_params)
            plans, obj_r = plan.arms, plan.object_r
            for e in self.runner.events:
                log.info("%s", e)
            self.runner.events.clear()
            switches = self.runner.switches
            self.counters.update(phase=float(self.runner.i), task_done=float(plan.done),
                                 targets_reached=float(self.runner.reached))
            if plan.done and "task_done_t" not in self.counters:
                self.counters["task_done_t"] = t
        else:
            plans = self._source_plans(t)
            switches = self.switcher.count
        # an arm the operator does not drive, which a device drives now
        for a in ARMS:
            if a not in plans and (x := self.live.get(a, t)).tracking:
                plans[a] = ArmPlan("force", r=x.r, control_point=x.control_point, person=True)
        f_obj = np.zeros(3)
        if obj_r is not None:
            f_obj = np.clip(R.T @ self.obj_filter.step(obj_r), -FORCE_MAX, FORCE_MAX)  # Eq. 9, torso_2 [N]
            v = np.clip(np.asarray(self.graph.base.K_cart) * f_obj, -LIN_VEL_MAX, LIN_VEL_MAX)  # Eq. 13 [m/s]
            self.pub_obj.send(CartesianVelocity, stamp_ns=k, v=v.tolist(), mode=self.cfg.mode)
        else:
            self.obj_filter.reset()
        changed = False
        for a in (*self.cfg.arms, *(x for x in plans if x not in self.cfg.arms)):
            p = plans.get(a)
            flt = self.filters[a]
            if p is None:
                p = ArmPlan("force", tracking=False)
            f = np.zeros(3)
            if p.input == "force" and p.tracking:
                f = np.clip(R.T @ flt.step(p.r), -FORCE_MAX, FORCE_MAX)  # Eq. 9 in world, expressed in torso_2 [N]
            else:
                flt.reset()
            if p.input == "velocity":
                v = np.clip(R.T @ p.xd, -LIN_VEL_MAX, LIN_VEL_MAX)  # [m/s] torso_2
                self.pub_vel[a].send(CartesianVelocity, stamp_ns=k, v=v.tolist(), mode=p.mode or self.cfg.mode)
            elif p.input == "object":
                f = f_obj
            if p.control_point != self.cp[a]:
                self.cp[a] = p.control_point
                changed = True
            self.pub[a].send(OperatorForce, stamp_ns=k, arm=a, f=f.tolist(), tracking=p.tracking,
                             mode=p.mode or self.cfg.mode, control_point=p.control_point, input=p.input)
        heartbeat = k % 100_000_000 < self.graph.dt_ns * self.graph.operator_every  # and at 10 Hz
        if changed or getattr(self, "_mode_dirty", False) or self.pub_mode.seq == 0 or heartbeat:
            self.pub_mode.send(ModeState, stamp_ns=k, mode=self.cfg.mode, control_point=dict(self.cp),
                               switches=switches)
            self._mode_dirty = False
        self.counters["switches"] = switches

    def close(self) -> None:
        if isinstance(self.source, UdpSource):
            self.source.close()


__all__ = ["IngestService", "script_targets"]
