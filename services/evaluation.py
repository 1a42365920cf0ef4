"""`locoman eval SCENARIO [SCENARIO ...] --modes shared,baseline --seeds N [--json OUT] [--out DIR]`: run the
paper's experiments (scenario files, `scenarios/`) in lockstep, headless, with the shared control of the paper
and with the baseline operator (manual control-point switching, Fig. 6), over N seeds, and compare.

Each run is a fresh graph (the scenario's `[graph]` merged into the default graph; clock lockstep, the sim
paused until everything is connected, no panel, the recorder writing `DIR/<scenario>-<mode>-seed<k>.mcap`).
While it runs, a judge watches `state/scene` and `state/joints` and the run stops once the task is done or has
failed, or at the scenario's timeout (sim time). The metrics are then computed from the recorded file (judged
again from it), up to the completion time (the whole run when it failed); with `--no-record`, from the streams
as this process received them:

- success: reach: every press target's touch sensor fired, in order; approach: every ball centre within
  `success.approach_tolerance_m` of its pre-grasp point (true box pose), the pelvis having moved less than
  `lateral_max_m` sideways while approaching; transport: the box came to rest at the spot (xy within
  `spot_tolerance_m`, on the surface), released, never dropped, slip below `slip_max_m`.
- time_s: sim time of completion: the last press; the hands at the pre-grasp points; the box resting released.
- switches: control-point switches the operator made (the `mode` stream: ingest's count; the box task's
  autonomous locomotion phases are not switches).
- effort_Ns: operator effort, the integral of |f| dt of the virtual force (Eq. 9) while a person drives (force or
  object input; the object's force counted once).
- beta_min: minimum VTR (Eq. 4) per axis over the driven arms.
- below_s: time with beta_i < d_i - Delta_i per axis (any driven arm) [s].
- base_path_m: pelvis path length in the floor plane.
- slip_mm, drops (box tasks): the largest motion of the box relative to the ball hands' midpoint while carried
  [mm]; falls of the box (vertical speed below -0.25 m/s, not resting).

With `--out`, the report figures (`locoman report`) of the first run of each scenario and mode go to
`DIR/report-<scenario>-<mode>/`. The table is printed and, with `--json`, written with every run's numbers.
"""

from __future__ import annotations

import argparse
import io
import json
import math
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec
import numpy as np

from locoman.ingest.scenario import BoxGeometry, Carry, Drive, Scenario, load_scenario, quat_yaw, resolve_targets
from locoman.schemas.config import GraphConfig, load_graph, merge
from locoman.schemas.keys import ARMS, Keys
from locoman.schemas.messages import JointState, SceneState
from locoman.shell.session import free_port

AXES = ("x", "y", "z")
DROP_VZ = -0.25  # [m/s] a box falling faster than this is dropping
READ = ("state/joints", "state/scene", "operator/*/force", "operator/object/velocity", "vtr/*", "cmd/base", "mode")


# ---- judges: incremental, fed the scene states in order (with the newest joint state) ------------------------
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

    def feed(self, sc, js) -> None:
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

    def feed(self, sc, js) -> None:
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
        self.prev: tuple[float, float] | None = None
        self.falling = 0
        self.extra = {"slip_m": 0.0, "drops": 0, "lifted": False, "spot_error_m": None, "held_s": 0.0}

    def feed(self, sc, js) -> None:
        if js is None:
            return
        t = sc.stamp_ns / 1e9
        s = self.sc.success
        box = np.asarray(sc.box_pos)
        self.z0 = float(box[2]) if self.z0 is None else self.z0
        held = all(sc.hand_force.get(a, 0.0) > s.contact_n for a in ARMS)
        balls = self.kin.balls(js)
        rel = box - 0.5 * (balls["left"] + balls["right"])
        vz = 0.0
        if self.prev is not None and t > self.prev[0]:
            vz = (box[2] - self.prev[1]) / (t - self.prev[0])
        self.prev = (t, float(box[2]))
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
        if vz < DROP_VZ and not at_spot:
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


# ---- metrics from a recorded session ------------------------------------------------------------------------
def once_per_stamp(msgs: list) -> list:
    seen: dict[int, Any] = {}
    for m in msgs:
        seen.setdefault(m.stamp_ns, m)
    return [seen[k] for k in sorted(seen)]


def judge_session(sess, sc: Scenario, graph: GraphConfig) -> Judge:
    """Run the judge over a session's scene states (each with the newest joint state up to its stamp)."""
    j = make_judge(sc, graph)
    js = once_per_stamp(sess.msgs("state/joints"))
    k = -1
    for s in once_per_stamp(sess.msgs("state/scene")):
        while k + 1 < len(js) and js[k + 1].stamp_ns <= s.stamp_ns:
            k += 1
        j.feed(s, js[k] if k >= 0 else None)
        if j.done:
            break
    return j


def metrics(sess, sc: Scenario, graph: GraphConfig, judge: Judge) -> dict:
    """The table's numbers for one run (module docstring), up to the completion time."""
    dt = graph.dt
    arms = list(graph.ingest.arms)
    t_end = judge.t_done if judge.success and judge.t_done is not None else math.inf
    k_end = t_end * 1e9 + 1
    out: dict[str, Any] = {"success": judge.success, "reason": judge.reason or "timeout",
                           "time_s": judge.t_done if judge.success else None}
    modes = once_per_stamp(sess.msgs("mode"))
    modes = [m for m in modes if m.stamp_ns <= k_end] or modes[:1]
    out["switches"] = modes[-1].switches if modes else 0
    # effort: the operator's force while a person drives (force input; the object's force once). Ingest runs on
    # every operator_every-th tick (ingest.rate_hz) and the controllers hold its input in between: each message
    # stands for that many ticks
    dt_op = dt * graph.operator_every
    eff = 0.0
    forces = {a: once_per_stamp(sess.msgs(f"operator/{a}/force")) for a in arms}
    for i, a in enumerate(arms):
        for m in forces[a]:
            if m.stamp_ns > k_end or not m.tracking:
                continue
            if m.input == "force" or (m.input == "object" and i == 0):
                eff += math.sqrt(m.f[0] ** 2 + m.f[1] ** 2 + m.f[2] ** 2) * dt_op
    out["effort_Ns"] = eff
    bmin = np.full(3, np.inf)
    below = {}
    for a in arms:
        v = [m for m in once_per_stamp(sess.msgs(f"vtr/{a}")) if m.stamp_ns <= k_end]
        if not v:
            continue
        beta = np.array([m.beta for m in v])  # (n, 3)
        lo = np.array([np.subtract(m.d, m.delta) for m in v])
        bmin = np.minimum(bmin, beta.min(axis=0))
        for m, b, low in zip(v, beta, lo, strict=True):
            below.setdefault(m.stamp_ns, np.zeros(3, bool))
            below[m.stamp_ns] |= b < low
    out["beta_min"] = [float(x) if math.isfinite(x) else None for x in bmin]
    out["below_s"] = [float(sum(b[i] for b in below.values()) * dt) for i in range(3)]
    js = [m for m in once_per_stamp(sess.msgs("state/joints")) if m.stamp_ns <= k_end]
    p = np.array([m.pelvis_pos for m in js]).reshape(-1, 3)
    out["base_path_m"] = float(np.linalg.norm(np.diff(p[:, :2], axis=0), axis=1).sum()) if len(p) > 1 else 0.0
    out["sim_s"] = js[-1].stamp_ns / 1e9 if js else 0.0
    if "slip_m" in judge.extra:
        out["slip_mm"] = 1e3 * judge.extra["slip_m"]
        out["drops"] = judge.extra["drops"]
        out.update(base_follow(sess, k_end))
    out["judge"] = judge.extra
    return out


def base_follow(sess, k_end: float) -> dict:
    """Transport: how the lateral base motion follows the commanded object velocity (Eq. 13 + 12) while the
    operator drives the object: the correlation of the base's lateral command with the object velocity's y,
    and the ratio of the base's lateral displacement to the box's."""
    obj = {m.stamp_ns: m.v for m in once_per_stamp(sess.msgs("operator/object/velocity")) if m.stamp_ns <= k_end}
    base = {m.stamp_ns: m.v for m in once_per_stamp(sess.msgs("cmd/base")) if m.stamp_ns in obj}
    ks = sorted(base)
    if len(ks) < 10:
        return {"carry_s": 0.0}
    vo = np.array([obj[k][1] for k in ks])
    vb = np.array([base[k][1] for k in ks])
    corr = float(np.corrcoef(vo, vb)[0, 1]) if vo.std() > 0 and vb.std() > 0 else 0.0
    js = {m.stamp_ns: m.pelvis_pos for m in once_per_stamp(sess.msgs("state/joints"))}
    sc = once_per_stamp(sess.msgs("state/scene"))
    box = [m for m in sc if ks[0] <= m.stamp_ns <= ks[-1]]
    dy_box = box[-1].box_pos[1] - box[0].box_pos[1] if len(box) > 1 else 0.0
    dy_base = js[ks[-1]][1] - js[ks[0]][1] if ks[0] in js and ks[-1] in js else 0.0
    return {"carry_s": (ks[-1] - ks[0]) / 1e9, "base_obj_corr_y": corr, "box_dy_m": float(dy_box),
            "base_dy_m": float(dy_base)}


# ---- one run ------------------------------------------------------------------------------------------------
@dataclass
class RunSpec:
    scenario: Path
    mode: str
    seed: int
    mcap: Path | None
    sets: dict = field(default_factory=dict)


def patched_scene(src: Path, options: dict[str, str], dst: Path) -> Path:
    """A copy of the scene `src` (with the MJCF files beside it, for its includes) in `dst`, with an extra
    `<option .../>` of `options` (MuJoCo merges it with the model's own)."""
    import re

    dst.mkdir(parents=True, exist_ok=True)
    for f in src.parent.glob("*.xml"):
        (dst / f.name).write_text(f.read_text())
    text = src.read_text()
    opt = "<option " + " ".join(f'{k}="{v}"' for k, v in options.items()) + "/>"
    head = re.search(r"<mujoco\b[^>]*>", text)
    if head is None:
        raise ValueError(f"{src}: no <mujoco> element")
    (dst / src.name).write_text(text[:head.end()] + "\n  " + opt + text[head.end():])
    return dst / src.name


def overrides(sc: Scenario, spec: RunSpec) -> dict:
    """The graph of one run: the scenario's `[graph]`, then what the evaluation fixes."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    launch = {"panel": {"enabled": False}, "recorder": {"enabled": spec.mcap is not None}}
    ov = {"clock": "lockstep", "router": {"listen": [ep]}, "zenoh": {"connect": [ep]}, "launch": launch,
          "ingest": {"source": "script", "script": str(spec.scenario), "mode": spec.mode, "seed": spec.seed,
                     "loop": False, "udp_port": 0},
          "sim": {"duration_s": sc.scenario.timeout_s, "paused": True, "seed": spec.seed}}
    if spec.mcap is not None:
        ov["recorder"] = {"out": str(spec.mcap)}
    return merge(merge(sc.graph, ov), spec.sets)


class _VtrLite(msgspec.Struct):
    """What the metrics need of `vtr/<arm>` (the Jacobian and the ellipsoid are left undecoded)."""

    stamp_ns: int
    beta: list[float]
    d: list[float]
    delta: list[float]


class _Live:
    """The run's streams as they arrive (the same `msgs(stream)` access as a recorded Session), and the scene and
    joint states not yet shown to the judge."""

    def __init__(self, session, keys: Keys, arms: list[str]) -> None:
        from locoman.schemas.messages import message_type

        self.lock = threading.Lock()
        self.new = threading.Event()  # a scene state arrived
        self.streams: dict[str, list] = {}
        self.pending: dict[str, list] = {"state/scene": [], "state/joints": []}
        names = ["state/joints", "state/scene", "mode", "cmd/base", "operator/object/velocity",
                 *(f"operator/{a}/force" for a in arms), *(f"vtr/{a}" for a in arms)]
        self.subs = []
        for st in names:
            dec = msgspec.json.Decoder(_VtrLite if st.startswith("vtr/") else message_type(st))
            self.streams[st] = []

            def cb(sample, st=st, dec=dec) -> None:
                m = dec.decode(sample.payload.to_bytes())
                with self.lock:
                    self.streams[st].append(m)
                    if st in self.pending:
                        self.pending[st].append(m)
                if st == "state/scene":
                    self.new.set()

            self.subs.append(session.declare_subscriber(f"{keys.prefix}/{st}", cb))

    def take(self) -> tuple[list[SceneState], list[JointState]]:
        with self.lock:
            sc, js = self.pending["state/scene"], self.pending["state/joints"]
            self.pending = {"state/scene": [], "state/joints": []}
        return sc, js

    def msgs(self, stream: str) -> list:
        with self.lock:
            return list(self.streams.get(stream, []))


def run_one(spec: RunSpec, log=None, wall_timeout_s: float = 3600.0) -> dict:
    """Launch, run to completion (or failure, or the timeout), stop; return the run's row."""
    import tempfile

    from locoman.graph_client import HeadlessGraph
    from locoman.launch import LaunchError
    from locoman.robot_models import CENTAURO_SCENE_XML
    from locoman.session import read_session

    sc = load_scenario(spec.scenario)
    if spec.mcap is not None:
        spec.mcap.parent.mkdir(parents=True, exist_ok=True)
        spec.mcap.unlink(missing_ok=True)
    buf = io.StringIO()
    ov = overrides(sc, spec)
    tmp = tempfile.TemporaryDirectory(prefix="locoman-scene-")
    if sc.physics.options():
        src = Path(load_graph(None, ov).sim.scene or CENTAURO_SCENE_XML)
        ov = merge(ov, {"sim": {"scene": str(patched_scene(src, sc.physics.options(), Path(tmp.name)))}})
    hg = HeadlessGraph(None, ov, out=buf)
    graph = hg.graph
    judge = make_judge(sc, graph)
    t_wall = time.monotonic()
    tm: dict[str, float] = {}
    try:
        hg.start()
        live = _Live(hg.session, hg.keys, list(graph.ingest.arms))
        hg.go()  # every service has seen this session's subscriptions: nothing is missed
        tm["start_s"] = time.monotonic() - t_wall
        last_js: JointState | None = None
        sim = hg.launcher.procs["sim"]
        while True:
            scene, js = live.take()
            i = 0
            for s in scene:
                while i < len(js) and js[i].stamp_ns <= s.stamp_ns:
                    last_js = js[i]
                    i += 1
                judge.feed(s, last_js)
                if judge.done:
                    break
            if js:
                last_js = js[-1] if last_js is None or js[-1].stamp_ns > last_js.stamp_ns else last_js
            if judge.done:
                hg.client.pause()
                break
            if sim.popen is None or sim.popen.poll() is not None:
                break  # the scenario's timeout (duration) is over, or the sim failed
            if time.monotonic() - t_wall > wall_timeout_s:
                raise RuntimeError(f"run {spec} took more than {wall_timeout_s:.0f} s of wall time")
            live.new.wait(0.5)
            live.new.clear()
    except (LaunchError, RuntimeError, AssertionError, TimeoutError) as e:
        raise RuntimeError(f"{e}\n--- launcher log (tail) ---\n{buf.getvalue()[-4000:]}") from e
    finally:
        hg.close()
        tmp.cleanup()
        if log is not None:
            log.write(buf.getvalue())
    wall = time.monotonic() - t_wall
    tm["run_s"] = wall - tm.get("start_s", 0.0)
    row = {"scenario": sc.name, "mode": spec.mode, "seed": spec.seed, "wall_s": wall, "timing": tm,
           "mcap": str(spec.mcap) if spec.mcap else None}
    if spec.mcap is None:  # the metrics from what this process received
        row.update(metrics(live, sc, graph, judge))
        return row
    t0 = time.monotonic()
    sess = read_session(spec.mcap, READ)
    j2 = judge_session(sess, sc, graph)  # the recorded file is the truth: judge it again from the file
    row.update(metrics(sess, sc, graph, j2))
    tm["metrics_s"] = time.monotonic() - t0
    row["live_judge"] = {"success": judge.success, "t_done": judge.t_done}
    return row


# ---- the table ----------------------------------------------------------------------------------------------
def _mean_sd(xs: list) -> tuple[float, float] | None:
    xs = [x for x in xs if x is not None]
    if not xs:
        return None
    return float(np.mean(xs)), float(np.std(xs))


def summarise(rows: list[dict]) -> list[dict]:
    """Per scenario and mode: success count, and mean / sd (over seeds) of every number."""
    out = []
    for key in dict.fromkeys((r["scenario"], r["mode"]) for r in rows):
        rs = [r for r in rows if (r["scenario"], r["mode"]) == key]
        s: dict[str, Any] = {"scenario": key[0], "mode": key[1], "n": len(rs),
                             "success": sum(bool(r.get("success")) for r in rs)}
        for k in ("time_s", "switches", "effort_Ns", "base_path_m", "slip_mm", "drops"):
            if any(k in r for r in rs):
                s[k] = _mean_sd([r.get(k) for r in rs])
        for k in ("beta_min", "below_s"):
            if any(k in r for r in rs):
                s[k] = [_mean_sd([r[k][i] for r in rs if k in r]) for i in range(3)]
        out.append(s)
    return out


def format_table(summary: list[dict]) -> str:
    def ms(x, f="{:.1f}") -> str:
        return "-" if x is None else (f.format(x[0]) + ("" if x[1] == 0 else "±" + f.format(x[1])))

    def v3(xs, f) -> str:
        return "/".join("-" if x is None else f.format(x[0]) for x in xs) if xs else "-"

    head = (f"{'scenario':<14} {'mode':<9} {'ok':>5} {'time [s]':>11} {'switches':>9} {'effort [Ns]':>13} "
            f"{'beta_min x/y/z [m/rad]':>23} {'below d-Δ x/y/z [s]':>20} {'path [m]':>10} {'slip [mm]':>10} "
            f"{'drops':>5}")
    lines = [head, "-" * len(head)]
    for s in summary:
        lines.append(
            f"{s['scenario']:<14} {s['mode']:<9} {s['success']:>2}/{s['n']:<2} {ms(s.get('time_s')):>11} "
            f"{ms(s.get('switches')):>9} {ms(s.get('effort_Ns'), '{:.0f}'):>13} "
            f"{v3(s.get('beta_min'), '{:.3f}'):>23} {v3(s.get('below_s'), '{:.1f}'):>20} "
            f"{ms(s.get('base_path_m'), '{:.2f}'):>10} {ms(s.get('slip_mm')):>10} {ms(s.get('drops'), '{:.0f}'):>5}")
    return "\n".join(lines)


def figures(rows: list[dict], out: Path) -> list[Path]:
    """The report figures of the first recorded run of each scenario and mode (if `locoman.report` exists)."""
    try:
        from locoman import report
    except ImportError:
        return []
    from locoman.session import read_session

    done, dirs = set(), []
    for r in rows:
        key = (r["scenario"], r["mode"])
        if key in done or not r.get("mcap"):
            continue
        done.add(key)
        d = out / f"report-{r['scenario']}-{r['mode']}"
        report.write_report(read_session(r["mcap"], report.READ), d)
        dirs.append(d)
    return dirs


def run(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="locoman eval", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scenarios", nargs="+", metavar="SCENARIO", help="scenario files (scenarios/*.toml)")
    ap.add_argument("--modes", default="shared,baseline", help="comma-separated: shared, baseline")
    ap.add_argument("--seeds", type=int, default=3, help="runs per scenario and mode, seeds seed0 .. seed0+N-1")
    ap.add_argument("--seed0", type=int, default=0)
    ap.add_argument("--json", default=None, metavar="OUT", help="write every run and the summary here")
    ap.add_argument("--out", default=None, metavar="DIR",
                    help="recordings (MCAP) and report figures; default: a temporary directory, deleted")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a graph field for every run (after the scenario's), e.g. --set rate_hz=500")
    ap.add_argument("--log", default=None, metavar="FILE", help="append every run's launcher log here")
    ap.add_argument("--no-record", action="store_true",
                    help="no MCAP (and no figures): the metrics from the streams as received")
    args = ap.parse_args(argv)
    from locoman.launch import parse_sets

    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    bad = [m for m in modes if m not in ("shared", "baseline")]
    if bad:
        ap.error(f"unknown mode(s) {bad}; valid: shared, baseline")
    try:
        scs = [(Path(p), load_scenario(p)) for p in args.scenarios]
        sets = parse_sets(args.set)
        for _, sc in scs:  # validate the graphs before running anything
            load_graph(None, merge(sc.graph, sets))
    except (ValueError, OSError) as e:
        print(f"locoman eval: {e}", file=sys.stderr)
        return 2
    import tempfile

    tmp = None
    if args.out:
        out = Path(args.out)
    else:
        tmp = tempfile.TemporaryDirectory(prefix="locoman-eval-")
        out = Path(tmp.name)
    log = open(args.log, "a") if args.log else None  # noqa: SIM115 - closed below
    rows = []
    try:
        for p, sc in scs:
            for mode in modes:
                for seed in range(args.seed0, args.seed0 + args.seeds):
                    mcap = None if args.no_record else out / f"{sc.name}-{mode}-seed{seed}.mcap"
                    spec = RunSpec(p.resolve(), mode, seed, mcap, sets)
                    r = run_one(spec, log)
                    rows.append(r)
                    t = f"{r['time_s']:.1f} s" if r.get("time_s") is not None else "-"
                    print(f"{sc.name} {mode} seed {seed}: {'ok' if r['success'] else 'FAILED'} ({r['reason']}), "
                          f"time {t}, switches {r.get('switches')}, wall {r['wall_s']:.0f} s", flush=True)
        summary = summarise(rows)
        print(format_table(summary))
        dirs = figures(rows, out) if args.out else []
        for d in dirs:
            print(f"figures: {d}")
        if args.json:
            Path(args.json).write_text(json.dumps({"argv": argv, "runs": rows, "summary": summary}, indent=1,
                                                  default=_json_default))
            print(f"wrote {args.json}")
    finally:
        if log is not None:
            log.close()
        if tmp is not None:
            tmp.cleanup()
    return 0 if all(r["success"] for r in rows) else 1


def _json_default(x):
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"not JSON: {type(x)}")
