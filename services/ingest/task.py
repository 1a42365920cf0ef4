"""The task runner: a scenario's targets or phases turned, tick by tick, into what the operator side sends.

Per tick it gets what the operator side can see (`Obs`: the hands and the pelvis from the joint state, the
scene's buttons, box pose and hand forces, any live device input) and returns a `Plan`: for every arm the
input that drives it this tick (`ArmPlan`: a displacement r for Eq. 9, or a desired hand velocity for
Eq. 12) and, in object mode, the displacement that drives the object (Eq. 13). The service turns r into the
virtual force f = k_cam s(r) and, for the object, into xd* = K_cart f.

Who acts in each phase (Sec. IV):
- reach (`[[targets]]`): the modelled operator (`operator.py`), one per arm, force input (Eq. 7, 10, 11).
- drive, lift: locomotion control point (TPO's "Locomotion" control, the base follows a commanded velocity
  and the arms hold): the message says mode "baseline", control point "base", which routes it so.
- approach: autonomous Cartesian velocities (Eq. 12) to the pre-grasp points from the tracked box pose; in
  baseline mode the arms alone (W = I) and, when the hands stall, the base alone (same rule as the person).
- squeeze, release: arms only (mode "baseline", control point "ee": W = I), velocity input.
- carry: the modelled operator drives the object (Eq. 13) through the waypoints to the spot.

A live device (`operator/<arm>/raw` or UDP) overrides the model wherever a person acts (reach, carry) while
its samples are fresh. Pure: no Zenoh.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from locoman.schemas.config import IngestConfig, OperatorModelConfig
from locoman.schemas.keys import ARMS

from .operator import ModelledOperator
from .scenario import (
    Aim,
    Approach,
    BoxGeometry,
    Carry,
    Drive,
    Lift,
    Release,
    Scenario,
    Squeeze,
    Target,
    Tracker,
    resolve_targets,
)
from .sources import Raw

Z3 = np.zeros(3)


@dataclass(frozen=True)
class ArmPlan:
    input: str  # "force" | "velocity" | "object"
    r: np.ndarray = field(default_factory=lambda: Z3)  # [m] world: operator displacement (force input)
    xd: np.ndarray = field(default_factory=lambda: Z3)  # [m/s] world: desired hand velocity (velocity input)
    tracking: bool = True
    control_point: str = "ee"
    mode: str | None = None  # the message's mode; None: the run's mode
    person: bool = False  # a person (model or device) gives this input: their control-point switches count


@dataclass
class Plan:
    arms: dict[str, ArmPlan]
    object_r: np.ndarray | None = None  # [m] world: the displacement driving the object (object input)
    object_tracking: bool = True
    vtr_params: dict | None = None  # a params/vtr change to send now (phase thresholds)
    phase: str = ""
    done: bool = False


@dataclass
class Obs:
    t: float  # [s] sim time
    hand: dict[str, np.ndarray]  # [m] world: end-effector (ball tip) of each arm
    ball: dict[str, np.ndarray]  # [m] world: ball centre of each arm
    pelvis: np.ndarray  # [m] world
    pressed: list[bool] = field(default_factory=list)  # SceneState.buttons
    box_pos: np.ndarray | None = None  # [m] world, true (the sim's)
    box_yaw: float = 0.0  # [rad]
    hand_force: dict[str, float] = field(default_factory=dict)  # [N]
    live: dict[str, Raw] = field(default_factory=dict)  # fresh, tracking device input per arm
    rest: dict[str, np.ndarray] = field(default_factory=dict)  # [m] world: each hand at rest (home arm posture)


def _sat(v: np.ndarray, vmax: float) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v * (vmax / n) if n > vmax else v


class BoxTracker:
    """The marker tracker model (scenario.Tracker): noisy frames at a fixed rate, random dropouts holding the
    last estimate. Seeded."""

    def __init__(self, cfg: Tracker, seed: int) -> None:
        self.cfg = cfg
        self.rng = np.random.default_rng(seed)
        self.pos: np.ndarray | None = None
        self.yaw = 0.0
        self.t_next = 0.0
        self.lost_until = -1.0
        self.frames = 0
        self.dropped = 0

    def update(self, t: float, pos: np.ndarray | None, yaw: float) -> tuple[np.ndarray | None, float]:
        c = self.cfg
        if pos is None or t < self.t_next:
            return self.pos, self.yaw
        period = 1.0 / c.rate_hz
        self.t_next = max(self.t_next + period, t)
        if t < self.lost_until:
            self.dropped += 1
            return self.pos, self.yaw
        if self.pos is not None and c.dropout_per_s > 0 and self.rng.random() < c.dropout_per_s * period:
            self.lost_until = t + self.rng.exponential(c.dropout_s) if c.dropout_s > 0 else t
            self.dropped += 1
            return self.pos, self.yaw
        self.frames += 1
        self.pos = np.asarray(pos) + self.rng.normal(0.0, c.noise_m, 3)
        self.yaw = float(yaw + self.rng.normal(0.0, c.yaw_noise_rad))
        return self.pos, self.yaw


class _Switcher:
    """Counts a person's control-point switches per input stream (an arm, or the object)."""

    def __init__(self) -> None:
        self.cp: dict[str, str] = {}
        self.count = 0

    def see(self, stream: str, cp: str) -> None:
        if self.cp.setdefault(stream, "ee") != cp:  # a person starts on the end-effector
            self.count += 1
            self.cp[stream] = cp


class _Phase:
    name = ""
    events: list[str]  # what happened (targets reached, switches), for the log; the runner empties it

    def start(self, obs: Obs) -> dict | None:
        """Called once at the phase's first tick; may return a params/vtr change."""
        return None

    def step(self, obs: Obs) -> tuple[dict[str, ArmPlan], np.ndarray | None, bool]:
        raise NotImplementedError


class ReachPhase(_Phase):
    """One modelled operator per arm drives its hand through the targets (force input, Eq. 9-11)."""

    name = "reach"

    def __init__(self, targets: dict[str, list[Aim]], cfg: OperatorModelConfig, mode: str, seed: int,
                 loop: bool) -> None:
        self.events = []
        self.press = {a: [x.press for x in ts] for a, ts in targets.items() if ts}
        self.ops = {a: ModelledOperator(cfg, [x.pos for x in ts], mode, seed + k, loop, [x.dwell_s for x in ts],
                                        [x.tolerance_m for x in ts])
                    for k, (a, ts) in enumerate(targets.items()) if ts}

    def step(self, obs: Obs):
        out = {}
        for a, op in self.ops.items():
            live = obs.live.get(a)
            if live is not None:
                out[a] = ArmPlan("force", r=live.r, control_point=live.control_point, person=True)
                continue
            idx = self.press[a][op.i]
            pressed = bool(obs.pressed[idx]) if 0 <= idx < len(obs.pressed) else False
            n, cp = op.reached, op.control_point
            o = op.step(obs.t, obs.hand[a], pressed, obs.rest.get(a))
            if op.reached != n:
                self.events.append(f"{a}: target {n} reached at t={obs.t:.2f} s (pressed={pressed}, hand="
                                   f"{np.round(obs.hand[a], 3).tolist()})")
            if op.control_point != cp:
                self.events.append(f"{a}: control point -> {op.control_point} at t={obs.t:.2f} s")
            out[a] = ArmPlan("force", r=o.r, tracking=o.tracking, control_point=o.control_point, person=True)
        return out, None, all(op.done for op in self.ops.values())


class DrivePhase(_Phase):
    name = "drive"

    def __init__(self, p: Drive, arms: list[str]) -> None:
        self.p, self.arms = p, arms

    def step(self, obs: Obs):
        e = np.zeros(3)
        e[:2] = np.asarray(self.p.pelvis) - obs.pelvis[:2]
        v = _sat(self.p.gain * e, self.p.speed)
        plan = ArmPlan("velocity", xd=v, control_point="base", mode="baseline")
        return {a: plan for a in self.arms}, None, float(np.linalg.norm(e)) < self.p.tolerance_m


class ApproachPhase(_Phase):
    """Eq. 12 to the pre-grasp points of the tracked box: above them first, then onto them."""

    name = "approach"

    def __init__(self, p: Approach, geo: BoxGeometry, tracker: BoxTracker, mode: str, op: OperatorModelConfig,
                 arms: list[str]) -> None:
        self.p, self.geo, self.tracker, self.mode, self.op = p, geo, tracker, mode, op
        self.arms = [a for a in arms if a in p.arms]
        self.others = [a for a in arms if a not in p.arms]
        self.stage = 0  # 0: above the pre-grasp points, 1: onto them
        self.within_since: float | None = None
        self.cp = "ee"  # baseline: where the autonomy's command goes
        self.drive: str | None = None  # baseline, on the base: None (to the rest reach) or the arm it brings in
        self.hist: deque[tuple[float, float]] = deque()  # baseline: (t, distance to the goals) over stall_s

    def goals(self, box_pos: np.ndarray, box_yaw: float) -> dict[str, np.ndarray]:
        up = self.geo.cfg.above if self.stage == 0 else 0.0
        return self.geo.grip_points(box_pos, box_yaw, self.geo.cfg.clearance, up)

    def step(self, obs: Obs):
        pos, yaw = self.tracker.update(obs.t, obs.box_pos, obs.box_yaw)
        hold = {a: ArmPlan("velocity", control_point="ee", mode="baseline") for a in self.others}
        if pos is None:  # not seen yet
            return {**hold, **{a: ArmPlan("velocity") for a in self.arms}}, None, False
        g = self.goals(pos, yaw)
        err = {a: g[a] - obs.ball[a] for a in self.arms}
        dist = max(float(np.linalg.norm(e)) for e in err.values())
        tol = self.p.tolerance_m if self.stage == 1 else 2 * self.p.tolerance_m
        done = False
        if dist < tol:
            self.within_since = obs.t if self.within_since is None else self.within_since
            if self.stage == 0:
                self.stage, self.within_since = 1, None
            elif obs.t - self.within_since >= self.p.hold_s:
                done = True
        else:
            self.within_since = None
        xd = {a: _sat(self.p.gain * e, self.p.speed) for a, e in err.items()}
        if self.mode == "baseline":
            return {**hold, **self._baseline(obs, err, xd, dist, tol)}, None, done
        return {**hold, **{a: ArmPlan("velocity", xd=v) for a, v in xd.items()}}, None, done

    def _baseline(self, obs: Obs, err: dict, xd: dict, dist: float, tol: float) -> dict[str, ArmPlan]:
        """Without Eq. 12's split: the arms alone until the hands stop getting closer (less than 1 cm in stall_s:
        the tracker's noise keeps them moving), then the base alone (along x, forward or back: no lateral motion,
        as in shared mode; the arms hold): until the goals are `baseline_reach_m` ahead of where the hands would
        rest; or, when they already are, by the stalled hand's own x error (the arm with the largest one), until
        that hand is within tolerance. The second case: after a base step with the arms stretched, a hand can
        stall short of a goal behind it, its arm near singular along x (it cannot pull back; seed 2 deadlocked
        so); moving the base brings that hand to its goal. With the operator's switch_rule "anticipate" the base
        moves first, without waiting for a stall, whenever the goals are not within reach."""
        c = self.op
        self.hist.append((obs.t, dist))
        while len(self.hist) > 1 and self.hist[1][0] <= obs.t - c.stall_s:
            self.hist.popleft()
        goal_x = np.mean([err[a][0] + obs.ball[a][0] for a in self.arms])
        rest_x = np.mean([obs.rest.get(a, obs.ball[a])[0] for a in self.arms])
        ahead = goal_x - rest_x - self.p.baseline_reach_m  # [m] how much further the base should go
        worst = max(self.arms, key=lambda a: abs(err[a][0]))
        if self.cp == "ee":
            t0, d0 = self.hist[0]
            stalled = obs.t - t0 >= c.stall_s * (1 - 1e-9) and d0 - dist < 0.01 and dist > tol
            if abs(ahead) > tol and (stalled or c.switch_rule == "anticipate"):
                self.cp, self.drive = "base", None
            elif stalled and abs(err[worst][0]) > tol:
                self.cp, self.drive = "base", worst
        e_base = ahead if self.drive is None else float(err[self.drive][0])
        if self.cp == "base" and abs(e_base) < tol:
            self.cp = "ee"
            self.hist.clear()
            self.hist.append((obs.t, dist))
        if self.cp == "base":
            v = np.array([float(np.clip(self.p.gain * e_base, -self.p.speed, self.p.speed)), 0.0, 0.0])
            return {a: ArmPlan("velocity", xd=v, control_point="base", mode="baseline") for a in self.arms}
        return {a: ArmPlan("velocity", xd=v, control_point="ee", mode="baseline") for a, v in xd.items()}


class SqueezePhase(_Phase):
    name = "squeeze"

    def __init__(self, p: Squeeze, tracker: BoxTracker, arms: list[str]) -> None:
        self.p, self.tracker, self.arms = p, tracker, arms
        self.within_since: float | None = None

    def start(self, obs: Obs) -> dict | None:
        return {"thresholds": self.p.vtr} if self.p.vtr else None

    def step(self, obs: Obs):
        _, yaw = self.tracker.update(obs.t, obs.box_pos, obs.box_yaw)
        out, ok = {}, True
        for a in self.arms:
            f = obs.hand_force.get(a, 0.0)
            ok &= abs(self.p.force_n - f) < self.p.tolerance_n
            v = float(np.clip(self.p.gain * (self.p.force_n - f), -self.p.speed, self.p.speed))
            out[a] = ArmPlan("velocity", xd=v * BoxGeometry.inward(a, yaw), mode="baseline")
        if ok:
            self.within_since = obs.t if self.within_since is None else self.within_since
        else:
            self.within_since = None
        return out, None, ok and obs.t - self.within_since >= self.p.hold_s


class LiftPhase(_Phase):
    name = "lift"

    def __init__(self, p: Lift, arms: list[str]) -> None:
        self.p, self.arms = p, arms
        self.z0: float | None = None
        self.last: tuple[float, float] | None = None  # (t, z) when z last rose

    def step(self, obs: Obs):
        z = float(obs.pelvis[2])
        if self.z0 is None:
            self.z0, self.last = z, (obs.t, z)
        if z > self.last[1] + 1e-4:
            self.last = (obs.t, z)
        done = z >= self.z0 + self.p.height - 1e-3 or obs.t - self.last[0] > 0.3  # up, or at the squat limit
        v = np.array([0.0, 0.0, 0.0 if done else self.p.rate])
        plan = ArmPlan("velocity", xd=v, control_point="base", mode="baseline")
        return {a: plan for a in self.arms}, None, done


class CarryPhase(_Phase):
    """The modelled operator drives the box (Eq. 13) through the waypoints to the spot and sets it down."""

    name = "carry"

    def __init__(self, p: Carry, cfg: OperatorModelConfig, mode: str, seed: int, arms: list[str]) -> None:
        self.p, self.arms = p, arms
        spot = np.asarray(p.spot)
        targets = [np.asarray(w) for w in p.waypoints] + [spot + [0, 0, p.above], spot - [0, 0, p.press_m]]
        self.op = ModelledOperator(cfg, targets, mode, seed, loop=False)

    def step(self, obs: Obs):
        live = next((obs.live[a] for a in ARMS if a in obs.live), None)
        if live is not None:
            r, cp = live.r, live.control_point
        else:
            down = False
            if obs.box_pos is not None and self.op.i == len(self.op.targets) - 1:
                e = obs.box_pos - np.asarray(self.p.spot)
                down = abs(e[2]) < self.p.rest_m
            o = self.op.step(obs.t, obs.box_pos if obs.box_pos is not None else np.zeros(3), down)
            r, cp = o.r, o.control_point
        plan = ArmPlan("object", control_point=cp, person=True)
        return {a: plan for a in self.arms}, r, self.op.done and live is None


class ReleasePhase(_Phase):
    name = "release"

    def __init__(self, p: Release, tracker: BoxTracker, arms: list[str]) -> None:
        self.p, self.tracker, self.arms = p, tracker, arms
        self.t0: float | None = None

    def step(self, obs: Obs):
        self.t0 = obs.t if self.t0 is None else self.t0
        done = obs.t - self.t0 >= self.p.open_m / self.p.speed
        yaw = self.tracker.yaw
        out = {a: ArmPlan("velocity", xd=(0.0 if done else -self.p.speed) * BoxGeometry.inward(a, yaw),
                          mode="baseline") for a in self.arms}
        return out, None, done


class TaskRunner:
    """Runs a scenario's reaching targets, or its box phases in order (module docstring)."""

    def __init__(self, sc: Scenario | None, cfg: IngestConfig, mode: str, wk) -> None:
        self.mode = mode
        self.arms = list(cfg.arms)
        self.switcher = _Switcher()
        self.events: list[str] = []  # for the log: phases done, targets reached, switches
        self.i = 0
        self.started = False
        self.done = False
        targets = sc.targets if sc is not None and not sc.phases else None
        if sc is None or targets is not None:
            from .scenario import default_targets

            ts = targets if sc is not None else default_targets(wk)
            self.phases: list[_Phase] = [ReachPhase(resolve_targets(ts, wk, self.arms), cfg.operator, mode, cfg.seed,
                                                    cfg.loop)]
            return
        geo = BoxGeometry(wk.m, sc.box)
        self.tracker = BoxTracker(sc.box.tracker, cfg.seed + 1000)
        self.geometry = geo
        self.phases = []
        for k, p in enumerate(sc.phases):
            if isinstance(p, Drive):
                self.phases.append(DrivePhase(p, self.arms))
            elif isinstance(p, Approach):
                self.phases.append(ApproachPhase(p, geo, self.tracker, mode, cfg.operator, self.arms))
            elif isinstance(p, Squeeze):
                self.phases.append(SqueezePhase(p, self.tracker, self.arms))
            elif isinstance(p, Lift):
                self.phases.append(LiftPhase(p, self.arms))
            elif isinstance(p, Carry):
                self.phases.append(CarryPhase(p, cfg.operator, mode, cfg.seed + 10 * k, self.arms))
            elif isinstance(p, Release):
                self.phases.append(ReleasePhase(p, self.tracker, self.arms))

    def set_mode(self, mode: str, cfg: OperatorModelConfig) -> None:
        """A live params change of the run's mode or of the operator model."""
        self.mode = mode
        for ph in self.phases:
            for op in [*getattr(ph, "ops", {}).values(), *([ph.op] if isinstance(ph, CarryPhase) else [])]:
                op.mode, op.cfg = mode, cfg
            if isinstance(ph, ApproachPhase):
                ph.mode, ph.op = mode, cfg

    @property
    def phase(self) -> str:
        return self.phases[self.i].name if not self.done else "done"

    @property
    def switches(self) -> int:
        return self.switcher.count

    @property
    def reached(self) -> int:
        ph = self.phases[0]
        return sum(op.reached for op in ph.ops.values()) if isinstance(ph, ReachPhase) else self.i

    def step(self, obs: Obs) -> Plan:
        if self.done:
            rest = ArmPlan("force")
            return Plan({a: rest for a in self.arms}, phase="done", done=True)
        ph = self.phases[self.i]
        params = None
        if not self.started:
            params = ph.start(obs)
            self.started = True
        arms, obj_r, finished = ph.step(obs)
        ev = getattr(ph, "events", None)
        if ev:
            self.events.extend(ev)
            ev.clear()
        if finished:
            self.events.append(f"phase {ph.name} done at t={obs.t:.2f} s")
        for a, p in arms.items():
            if p.person and p.input != "object":
                self.switcher.see(a, p.control_point)
        if obj_r is not None:
            self.switcher.see("object", next(iter(arms.values())).control_point)
        plan = Plan(arms, obj_r, vtr_params=params, phase=ph.name)
        if finished:
            self.i += 1
            self.started = False
            if self.i >= len(self.phases):
                self.done = True
                self.i = len(self.phases) - 1
        plan.done = self.done
        return plan


__all__ = ["ArmPlan", "Plan", "Obs", "BoxTracker", "TaskRunner", "Target"]
