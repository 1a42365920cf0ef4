"""The evaluation's judges: success and completion time decided from what the sim reports (`state/scene`,
`state/joints`), never from what ingest believes; incremental, fed the scene states in order (each with the
newest joint state). The success rules per task are in the runner's docstring (`locoman eval --help`)."""

from __future__ import annotations

from typing import Any

import numpy as np

from locoman.core.frames import quat_to_rotation
from locoman.ingest.scenario import BoxGeometry, Carry, Drive, Scenario, quat_yaw, resolve_targets
from locoman.schemas.config import GraphConfig
from locoman.schemas.keys import ARMS, Stream
from locoman.schemas.messages import JointState, SceneState
from locoman.sessions.metrics import once_per_stamp

DROP_VZ = -0.25  # [m/s] a box falling away from the hands faster than this is dropping (lowered in them, it is not)
# [deg] the pelvis tilted further than this from upright: the robot fell. Measured tilts in completed runs: under
# 1 deg on the box tasks, up to 16 deg on reaching with the arm stretched sideways under a full push; a fall (the
# robot on its side) reads 95-108 deg.
FALL_TILT_DEG = 45.0


def tilt_deg(quat_wxyz) -> float:
    """The angle [deg] between the pelvis z axis and the world's vertical, from the pelvis quaternion (w, x, y, z)."""
    return float(np.degrees(np.arccos(np.clip(quat_to_rotation(quat_wxyz)[2, 2], -1.0, 1.0))))


class Kin:
    """Ball-hand centres [m] world from a joint state (the body carrying each arm's end-effector site)."""

    def __init__(self) -> None:
        from locoman.core.world import WorldKinematics

        self.wk = WorldKinematics()
        self.body = {a: int(self.wk.m.site_bodyid[self.wk.ee_site[a]]) for a in ARMS}

    def balls(self, js: JointState) -> dict[str, np.ndarray]:
        self.wk.set_state(js.names, js.q, js.pelvis_pos, js.pelvis_quat)
        return {a: self.wk.d.xpos[b].copy() for a, b in self.body.items()}


class Judge:
    """Decides success and completion time from what the sim reports (never from what ingest believes)."""

    def __init__(self) -> None:
        self.done = False  # finished: success or failure decided
        self.success = False
        self.t_done: float | None = None  # [s] completion (success) or failure time
        self.reason = ""
        self.extra: dict[str, Any] = {}

    def feed(self, sc: SceneState, js: JointState | None) -> None:
        """One scene state with its tick's joint state (None: none yet). A robot that fell fails the run, whatever
        the task: the pelvis tilted more than FALL_TILT_DEG."""
        if self.done:
            return
        if js is not None and (tilt := tilt_deg(js.pelvis_quat)) > FALL_TILT_DEG:
            self._finish(False, sc.stamp_ns / 1e9, f"the robot fell (pelvis tilted {tilt:.0f} deg)")
        else:
            self._feed(sc, js)

    def _feed(self, sc: SceneState, js: JointState | None) -> None:
        raise NotImplementedError

    def _finish(self, ok: bool, t: float, reason: str) -> None:
        if not self.done:
            self.done, self.success, self.t_done, self.reason = True, ok, t, reason


class ReachJudge(Judge):
    """Every target with a touch sensor must fire, in order (rising edges; other presses are counted)."""

    def __init__(self, presses: list[int]) -> None:
        super().__init__()
        self.order = presses
        self.j = 0
        self.prev: list[bool] = []
        self.extra = {"press_t_s": [], "other_presses": 0}

    def _feed(self, sc, js) -> None:
        t = sc.stamp_ns / 1e9
        for i, b in enumerate(sc.buttons):
            if b and not (self.prev[i] if i < len(self.prev) else False):
                if self.j < len(self.order) and i == self.order[self.j]:
                    self.extra["press_t_s"].append(t)
                    self.j += 1
                else:
                    self.extra["other_presses"] += 1
        self.prev = list(sc.buttons)
        if self.j == len(self.order):
            self._finish(True, self.extra["press_t_s"][-1] if self.order else t, "all buttons pressed in order")


class ApproachJudge(Judge):
    """The ball centres at the pre-grasp points (from the true box pose), without lateral base motion."""

    def __init__(self, sc: Scenario, geo: BoxGeometry, kin: Kin) -> None:
        super().__init__()
        self.sc, self.geo, self.kin = sc, geo, kin
        drives = [p for p in sc.phases if isinstance(p, Drive)]
        self.drive_goal = np.asarray(drives[-1].pelvis) if drives else None
        self.drive_tol = drives[-1].tolerance_m if drives else 0.0
        self.y0: float | None = None  # pelvis y when the approach began
        self.extra = {"lateral_m": 0.0, "approach_start_s": None, "grip_error_m": None}

    def _feed(self, sc, js) -> None:
        if js is None:
            return
        t = sc.stamp_ns / 1e9
        p = np.asarray(js.pelvis_pos)
        if self.y0 is None:
            if self.drive_goal is None or np.linalg.norm(p[:2] - self.drive_goal) < self.drive_tol:
                self.y0 = float(p[1])
                self.extra["approach_start_s"] = t
            return
        lat = abs(float(p[1]) - self.y0)
        self.extra["lateral_m"] = max(self.extra["lateral_m"], lat)
        goals = self.geo.grip_points(np.asarray(sc.box_pos), quat_yaw(sc.box_quat), self.geo.cfg.clearance)
        balls = self.kin.balls(js)
        err = max(float(np.linalg.norm(goals[a] - balls[a])) for a in ARMS)
        self.extra["grip_error_m"] = err
        s = self.sc.success
        if self.extra["lateral_m"] > s.lateral_max_m:
            self._finish(False, t, f"the base moved {self.extra['lateral_m']:.3f} m sideways while approaching")
        elif err < s.approach_tolerance_m:
            self._finish(True, t, "both hands at the pre-grasp points")


class TransportJudge(Judge):
    """Grasped, lifted, carried, set down at the spot and released; no drop, little slip."""

    def __init__(self, sc: Scenario, kin: Kin) -> None:
        super().__init__()
        self.sc, self.kin = sc, kin
        carry = [p for p in sc.phases if isinstance(p, Carry)]
        if not carry:
            raise ValueError(f"scenario {sc.name}: a transport needs a carry phase (its spot)")
        self.spot = np.asarray(carry[-1].spot)
        self.z0: float | None = None
        self.held_since: float | None = None
        self.rel0: np.ndarray | None = None  # box relative to the hands' midpoint when the grasp settled
        self.lifted = False
        self.rest_since: float | None = None
        self.prev: tuple[float, float, float] | None = None  # (t, box z, box z relative to the hands)
        self.falling = 0
        self.extra = {"slip_m": 0.0, "drops": 0, "lifted": False, "spot_error_m": None, "held_s": 0.0}

    def _feed(self, sc, js) -> None:
        if js is None:
            return
        t = sc.stamp_ns / 1e9
        s = self.sc.success
        box = np.asarray(sc.box_pos)
        self.z0 = float(box[2]) if self.z0 is None else self.z0
        held = all(sc.hand_force.get(a, 0.0) > s.contact_n for a in ARMS)
        balls = self.kin.balls(js)
        rel = box - 0.5 * (balls["left"] + balls["right"])
        vz = vz_rel = 0.0  # the box's vertical speed in the world, and relative to the hands' midpoint [m/s]
        if self.prev is not None and t > self.prev[0]:
            vz = (box[2] - self.prev[1]) / (t - self.prev[0])
            vz_rel = (rel[2] - self.prev[2]) / (t - self.prev[0])
        self.prev = (t, float(box[2]), float(rel[2]))
        spot_err = float(np.linalg.norm(box[:2] - self.spot[:2]))
        at_spot = spot_err < s.spot_tolerance_m and abs(box[2] - self.spot[2]) < 0.01
        self.extra["spot_error_m"] = spot_err
        if held:
            if self.held_since is None:
                self.held_since = t
            elif self.rel0 is None and t - self.held_since > 0.5:  # the squeeze has settled
                self.rel0 = rel
            if self.rel0 is not None and box[2] > self.z0 + 0.005:  # carried (off its support)
                self.extra["slip_m"] = max(self.extra["slip_m"], float(np.linalg.norm(rel - self.rel0)))
            self.extra["held_s"] = t - self.held_since
        else:
            self.held_since, self.rel0 = None, None
        if box[2] > self.z0 + 0.01:
            self.lifted = self.extra["lifted"] = True
        if vz_rel < DROP_VZ and not at_spot:
            self.falling += 1
            if self.falling == 2:
                self.extra["drops"] += 1
                self._finish(False, t, "the box dropped")
        else:
            self.falling = 0
        if self.extra["slip_m"] > s.slip_max_m:
            self._finish(False, t, f"the box slipped {1e3 * self.extra['slip_m']:.0f} mm in the hands")
        if self.lifted and at_spot and not held and abs(vz) < 0.01:
            self.rest_since = t if self.rest_since is None else self.rest_since
            if t - self.rest_since >= s.rest_s:
                self._finish(True, self.rest_since, "the box rests at the spot, released")
        else:
            self.rest_since = None


def make_judge(sc: Scenario, graph: GraphConfig) -> Judge:
    task = sc.scenario.task
    if task == "reach":
        from locoman.core.world import WorldKinematics
        from locoman.ingest.scenario import default_targets

        wk = WorldKinematics()
        aims = resolve_targets(sc.targets or default_targets(wk), wk, list(graph.ingest.arms))
        # the press order across arms follows the file (one arm in the paper's task)
        presses = [x.press for a in graph.ingest.arms for x in aims[a] if x.press >= 0]
        return ReachJudge(presses)
    kin = Kin()
    if task == "approach":
        return ApproachJudge(sc, BoxGeometry(kin.wk.m, sc.box), kin)
    return TransportJudge(sc, kin)


def judge_session(sess, sc: Scenario, graph: GraphConfig) -> Judge:
    """Run the judge over a session's scene states (each with the newest joint state up to its stamp)."""
    j = make_judge(sc, graph)
    js = once_per_stamp(sess.msgs(Stream.STATE_JOINTS))
    k = -1
    for s in once_per_stamp(sess.msgs(Stream.STATE_SCENE)):
        while k + 1 < len(js) and js[k + 1].stamp_ns <= s.stamp_ns:
            k += 1
        j.feed(s, js[k] if k >= 0 else None)
        if j.done:
            break
    return j


