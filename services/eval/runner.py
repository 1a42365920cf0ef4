"""`locoman eval SCENARIO [SCENARIO ...] --modes shared,baseline,anticipate --seeds N [--profiles SET]
[--sweep-switch S,S,..] [--json OUT] [--out DIR]`: run the paper's experiments (scenario files, `scenarios/`) in
lockstep, headless, with the paper's shared control and with two baseline operators who switch the control
point by hand (Fig. 6): "baseline" when the hand stalls, "anticipate" as soon as the target is beyond the arm's
reach, with a shorter switch time (the best case for the baseline), over N seeds, and compare. Each seed is
another operator: its reaction delay, gain, switch time and noise are drawn from the scenario's profile set
(`locoman.ingest.profiles`; `--profiles fixed` is the scenario's own operator on every seed).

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
- effort_Ns, beta_min, below_s, base_path_m: as `locoman report` counts them (one definition each, in
  `locoman.sessions.metrics`): the operator's effort, the integral of |f| dt of the virtual force (Eq. 9) while a
  person drives; the minimum VTR (Eq. 4) per axis over the driven arms; the time with beta_used below d - Delta
  per axis (any driven arm) [s]; the pelvis path in the floor plane [m].
- actions, input_starts, dead_s, w_swings_10s (one definition each, in `locoman.sessions.metrics`): the operator's
  actions (control-point switches plus the starts and stops of their push), the dead time (a person at the task,
  no hand moving), the most full swings of the weight w per axis in any 10 s (chatter).
- slip_mm, drops (box tasks): the largest motion of the box relative to the ball hands' midpoint while carried
  [mm]; falls of the box (vertical speed below -0.25 m/s, not resting).

With `--out`, the report figures (`locoman report`) of the first run of each scenario and mode go to
`DIR/report-<scenario>-<mode>/`. The table is printed and, with `--json`, written with every run's numbers.
"""

from __future__ import annotations

import argparse
import collections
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

from locoman.eval.judges import Judge, judge_session, make_judge, tilt_deg
from locoman.eval.table import format_table, json_default, summarise
from locoman.ingest.scenario import Scenario, load_scenario
from locoman.schemas.config import GraphConfig, load_graph, merge
from locoman.schemas.keys import ARMS, Keys, Stream
from locoman.schemas.messages import JointState, SceneState
from locoman.sessions.metrics import common_stamps, once_per_stamp, operator_metrics, upto, w_obj
from locoman.shell.session import free_port

SIM_DIAG = Stream.diag("sim")  # the robot side's guard counts (guard_counts)
READ = (Stream.STATE_JOINTS, Stream.STATE_SCENE, Stream.FORCES, Stream.OBJECT_VELOCITY, Stream.VTRS, Stream.CMD_BASE,
        Stream.MODE, SIM_DIAG)


# ---- metrics from a recorded session ------------------------------------------------------------------------
def metrics(sess, sc: Scenario, graph: GraphConfig, judge: Judge) -> dict:
    """The table's numbers for one run (module docstring), up to the completion time."""
    dt = graph.dt
    arms = list(graph.ingest.arms)
    t_end = judge.t_done if judge.success and judge.t_done is not None else math.inf
    k_end = t_end * 1e9 + 1
    out: dict[str, Any] = {"success": judge.success, "reason": judge.reason or "timeout",
                           "time_s": judge.t_done if judge.success else None}
    modes = once_per_stamp(sess.msgs(Stream.MODE))
    modes = [m for m in modes if m.stamp_ns <= k_end] or modes[:1]
    out["switches"] = modes[-1].switches if modes else 0
    out.update(operator_metrics(sess, arms, dt, dt * graph.operator_every, k_end))  # sessions/metrics.py
    out["actions"] = out["switches"] + 2 * out["input_starts"]  # each push is started and stopped
    if "slip_m" in judge.extra:
        out["slip_mm"] = 1e3 * judge.extra["slip_m"]
        out["drops"] = judge.extra["drops"]
        out.update(base_follow(sess, k_end))
    out.update(guard_counts(sess, dt))
    out["tilt_max_deg"] = max((tilt_deg(m.pelvis_quat) for m in sess.msgs(Stream.STATE_JOINTS) if m.stamp_ns <= k_end),
                              default=0.0)  # (the judge's, FALL_TILT_DEG)
    out["judge"] = judge.extra
    return out


def guard_counts(sess, dt: float) -> dict:
    """What the robot side's guard on the base did over the run (`locoman.sim.drives.BaseGuard`), from the sim's
    last diag: tip_stops (times the tip watch brought the base to rest), contact_cut_s (sim time [s] its motion
    into a contact was cut), contact_force_peak_n (the largest net contact force [N] the world exerted on the
    robot), tip_margin_min_m (the least tipping margin [m]), arm_lead_s (sim time [s] the arm drives'
    following-error bound held a reference back, summed over the arms). Empty if the run has no sim diag."""
    ds = sess.msgs(SIM_DIAG)
    if not ds:
        return {}
    c = ds[-1].counters
    return {"tip_stops": int(c.get("tip_stops", 0)), "contact_cut_s": c.get("contact_cut_ticks", 0) * dt,
            "contact_force_peak_n": c.get("contact_force_peak_n", 0.0),
            "tip_margin_min_m": c.get("tip_margin_min_m", -1.0), "arm_lead_s": c.get("arm_lead_ticks", 0) * dt}


def base_follow(sess, k_end: float) -> dict:
    """Transport: how the lateral base motion follows the commanded object velocity (Eq. 13 + 12) while the
    operator drives the object: the correlation of the base's lateral command with the object velocity's y,
    and the ratio of the base's lateral displacement to the box's; the mean W_obj per axis over the carry,
    the paper's and the per-axis minimum (`locoman.sessions.metrics.w_obj`); and the arms' share of the vertical
    object velocity (Eq. 12-13 on z, with the W_obj the controllers apply, the per-axis minimum):
    sum |W_obj,z xd*_z| / sum |xd*_z| over the carry's ticks (the rest went to squatting)."""
    obj = {m.stamp_ns: m.v for m in once_per_stamp(sess.msgs(Stream.OBJECT_VELOCITY)) if m.stamp_ns <= k_end}
    base = {m.stamp_ns: m.v for m in once_per_stamp(sess.msgs(Stream.CMD_BASE)) if m.stamp_ns in obj}
    ks = sorted(base)
    if len(ks) < 10:
        return {"carry_s": 0.0}
    vo = np.array([obj[k][1] for k in ks])
    vb = np.array([base[k][1] for k in ks])
    corr = float(np.corrcoef(vo, vb)[0, 1]) if vo.std() > 0 and vb.std() > 0 else 0.0
    js = {m.stamp_ns: m.pelvis_pos for m in once_per_stamp(sess.msgs(Stream.STATE_JOINTS))}
    sc = once_per_stamp(sess.msgs(Stream.STATE_SCENE))
    box = [m for m in sc if ks[0] <= m.stamp_ns <= ks[-1]]
    dy_box = box[-1].box_pos[1] - box[0].box_pos[1] if len(box) > 1 else 0.0
    dy_base = js[ks[-1]][1] - js[ks[0]][1] if ks[0] in js and ks[-1] in js else 0.0
    vtrs = {a: upto(sess.msgs(Stream.vtr(a)), k_end) for a in ARMS}
    common = common_stamps(vtrs, set(ks))
    paper, mins = w_obj(vtrs, set(common))
    wo = {f"w_obj_{n}_{ax}": float(x[:, i].mean()) for n, x in (("paper", paper), ("min", mins)) if len(x)
          for i, ax in enumerate("xyz")}
    vz = np.abs([obj[k][2] for k in common])  # the rows of `mins`
    share = float((mins[:, 2] * vz).sum() / vz.sum()) if vz.sum() > 0 else 0.0
    return {"carry_s": (ks[-1] - ks[0]) / 1e9, "base_obj_corr_y": corr, "box_dy_m": float(dy_box),
            "base_dy_m": float(dy_base), "arm_z_share": share, **wo}


# ---- one run ------------------------------------------------------------------------------------------------
MODES = {"shared": ("shared", "stall"), "baseline": ("baseline", "stall"), "anticipate": ("baseline", "anticipate")}
"""eval mode -> (ingest.mode, the operator's switch rule): the paper's method, the stall baseline, the
anticipating baseline (switches ahead, short switch time: the best case for the baseline)."""


@dataclass
class RunSpec:
    scenario: Path
    mode: str  # a key of MODES
    seed: int
    mcap: Path | None
    sets: dict = field(default_factory=dict)
    profiles: str | None = None  # the operator profile set; None: the scenario's
    switch_s: float | None = None  # [s] the switch time, fixed (the sweep); None: the profile's


def operator_of(sc: Scenario, spec: RunSpec) -> tuple[dict, dict]:
    """The run's operator: the scenario's (its graph, with the --set overrides), as the person the profile set
    draws for this seed (`locoman.ingest.profiles`), with the mode's switch rule. Returns (the profile drawn,
    the operator config as a dict for the graph)."""
    from locoman.ingest.profiles import apply_profile, draw_profile, profile_set

    base = load_graph(None, merge(sc.graph, spec.sets)).ingest.operator
    prof = draw_profile(profile_set(spec.profiles or sc.scenario.profiles), spec.seed)
    op = apply_profile(base, prof, MODES[spec.mode][1])
    if spec.switch_s is not None:
        op = msgspec.structs.replace(op, switch_s=spec.switch_s)
    return prof, msgspec.structs.asdict(op)


def break_even(switch_s: list[float], times: list[float], shared: float) -> dict:
    """The switch time [s] at which the baseline would match shared control: a least-squares line through the
    baseline's mean completion times `times` [s] at the switch times `switch_s` [s], solved for the shared
    mean `shared` [s]. `within`: inside the swept range (else an extrapolation); None when the line is flat."""
    x, y = np.asarray(switch_s, float), np.asarray(times, float)
    if len(x) < 2 or np.ptp(x) == 0:
        raise ValueError("the break-even needs at least two different switch times")
    b, a = np.polyfit(x, y, 1)
    s = (shared - a) / b if abs(b) > 1e-12 else None
    return {"slope_s_per_s": float(b), "intercept_s": float(a), "break_even_s": None if s is None else float(s),
            "within": bool(s is not None and x.min() <= s <= x.max())}


def sweep_table(rows: list[dict], switch_times: list[float]) -> tuple[str, list[dict]]:
    """The switch-time sweep's table per scenario: mean time of shared and of each baseline mode per switch time,
    and the break-even switch time (break_even)."""
    lines, out = [], []
    for scn in dict.fromkeys(r["scenario"] for r in rows):
        rs = [r for r in rows if r["scenario"] == scn and r.get("success")]
        sh = [r["time_s"] for r in rs if r["mode"] == "shared"]
        if not sh:
            lines.append(f"{scn}: no successful shared run: no break-even")
            continue
        m_sh = float(np.mean(sh))
        lines.append(f"{scn}: shared {m_sh:.1f} s (n={len(sh)})")
        for mode in [m for m in MODES if m != "shared"]:
            xs, ys = [], []
            for s in switch_times:
                ts = [r["time_s"] for r in rs if r["mode"] == mode and r.get("switch_s") == s]
                if ts:
                    xs.append(s)
                    ys.append(float(np.mean(ts)))
            if len(xs) < 2:
                continue
            be = break_even(xs, ys, m_sh)
            out.append({"scenario": scn, "mode": mode, "switch_s": xs, "time_s": ys, "shared_s": m_sh, **be})
            pts = ", ".join(f"{x:g} s: {y:.1f} s" for x, y in zip(xs, ys, strict=True))
            s_be = be["break_even_s"]
            verdict = "-" if s_be is None else (f"{s_be:.2f} s" + ("" if be["within"] else " (extrapolated)"))
            lines.append(f"  {mode:<10} {pts}; {be['slope_s_per_s']:.1f} s per s of switch time; "
                         f"break-even switch time {verdict}")
    return "\n".join(lines), out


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
    _, op = operator_of(sc, spec)
    ov = {"clock": "lockstep", "router": {"listen": [ep]}, "zenoh": {"connect": [ep]}, "launch": launch,
          "ingest": {"source": "script", "script": str(spec.scenario), "mode": MODES[spec.mode][0],
                     "seed": spec.seed, "loop": False, "udp_port": 0, "operator": op},
          "sim": {"duration_s": sc.scenario.timeout_s, "paused": True}}
    if spec.mcap is not None:
        ov["recorder"] = {"out": str(spec.mcap)}
    return merge(merge(sc.graph, ov), spec.sets)


class _ArmStateLite(msgspec.Struct, kw_only=True):
    """What the metrics need of an arm's part of `vtr` (the Jacobian and the ellipsoid are left undecoded)."""

    beta: list[float]
    beta_used: list[float]
    w: list[float]
    d: list[float]
    delta: list[float]


class _ArmsStateLite(msgspec.Struct):
    stamp_ns: int
    arms: dict[str, _ArmStateLite]


class _ArmStateLiteView(_ArmStateLite, kw_only=True):
    """One arm's lite view of `vtr`, kept as `vtr/<arm>` (what a recorded Session reads)."""

    stamp_ns: int


class _Live:
    """The run's streams as they arrive (the same `msgs(stream)` access as a recorded Session), and the scene and
    joint states not yet shown to the judge."""

    def __init__(self, session, keys: Keys, arms: list[str]) -> None:
        from locoman.schemas.messages import message_type

        self.lock = threading.Condition()  # (notified on every message: wait_for)
        self.new = threading.Event()  # a scene state arrived
        self.streams: dict[str, list] = {}
        self.pending: dict[str, list] = {Stream.STATE_SCENE: [], Stream.STATE_JOINTS: []}
        names = [Stream.STATE_JOINTS, Stream.STATE_SCENE, Stream.MODE, Stream.CMD_BASE, Stream.OBJECT_VELOCITY,
                 *(Stream.force(a) for a in arms), Stream.VTR, SIM_DIAG]
        self.subs = []
        for st in names:
            dec = msgspec.json.Decoder(_ArmsStateLite if st == Stream.VTR else message_type(st))
            self.streams[st] = []

            def cb(sample, st=st, dec=dec) -> None:
                m = dec.decode(sample.payload.to_bytes())
                with self.lock:
                    if st == Stream.VTR:  # kept per arm, lite, as `vtr/<arm>` (a recorded Session reads it so too)
                        for a, p in m.arms.items():
                            self.streams.setdefault(Stream.vtr(a), []).append(_ArmStateLiteView(
                                stamp_ns=m.stamp_ns, beta=p.beta, beta_used=p.beta_used, w=p.w, d=p.d, delta=p.delta))
                        return
                    self.streams[st].append(m)
                    if st in self.pending:
                        self.pending[st].append(m)
                    self.lock.notify_all()
                if st == Stream.STATE_SCENE:
                    self.new.set()

            self.subs.append(session.declare_subscriber(f"{keys.prefix}/{st}", cb))

    def wait_for(self, stream: str, timeout_s: float) -> bool:
        """Wait (at most timeout_s [s]) for one more message of `stream`; whether it came."""
        with self.lock:
            n = len(self.streams[stream])
            return self.lock.wait_for(lambda: len(self.streams[stream]) > n, timeout_s)

    def take(self) -> tuple[list[SceneState], list[JointState]]:
        with self.lock:
            sc, js = self.pending[Stream.STATE_SCENE], self.pending[Stream.STATE_JOINTS]
            self.pending = {Stream.STATE_SCENE: [], Stream.STATE_JOINTS: []}
        return sc, js

    def msgs(self, stream: str) -> list:
        with self.lock:
            return list(self.streams.get(stream, []))


class ScenePairing:
    """The scene states paired with the joint state of their tick, in stamp order, as the two arrive. They come on
    two keys, so in either order: a scene state waits until its tick's joint state (or a later one) is in, and is
    then paired with the newest one up to its stamp, as `judge_session` pairs them in a recording. (Paired with
    the newest joint state in at its arrival instead, a scene state could meet the hands of ticks before it, and
    the judge see the box move against them.) Each key's messages arrive in stamp order."""

    def __init__(self) -> None:
        self.scenes: collections.deque[SceneState] = collections.deque()
        self.joints: collections.deque[JointState] = collections.deque()
        self.last: JointState | None = None  # the newest joint state paired so far
        self.newest_ns = 0  # the newest joint state's stamp [ns]

    def add(self, scenes: list[SceneState], joints: list[JointState]) -> None:
        self.scenes.extend(scenes)
        self.joints.extend(joints)
        if joints:
            self.newest_ns = max(self.newest_ns, joints[-1].stamp_ns)

    def ready(self, flush: bool = False) -> list[tuple[SceneState, JointState | None]]:
        """The scene states whose joint state is in, each with it (flush: every one left, with what there is)."""
        out = []
        while self.scenes:
            s = self.scenes[0]
            while self.joints and self.joints[0].stamp_ns <= s.stamp_ns:
                self.last = self.joints.popleft()
            if not (flush or self.joints or (self.last is not None and self.last.stamp_ns == s.stamp_ns)):
                break  # its tick's joint state is not in yet
            out.append((self.scenes.popleft(), self.last))
        return out


def run_one(spec: RunSpec, log=None, wall_timeout_s: float = 3600.0) -> dict:
    """Launch, run to completion (or failure, or the timeout), stop; return the run's row."""
    import tempfile

    from locoman.graph_client import HeadlessGraph
    from locoman.launch import LaunchError
    from locoman.robot_models import scene_xml
    from locoman.sessions.reader import read_session

    sc = load_scenario(spec.scenario)
    if spec.mcap is not None:
        spec.mcap.parent.mkdir(parents=True, exist_ok=True)
        spec.mcap.unlink(missing_ok=True)
    buf = io.StringIO()
    ov = overrides(sc, spec)
    tmp = tempfile.TemporaryDirectory(prefix="locoman-scene-")
    if sc.physics.options():
        sim = load_graph(None, ov).sim
        src = Path(sim.scene or scene_xml(sim.base))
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
        pairs = ScenePairing()
        ended: dict | None = None  # why the run ended, if not by the judge
        sim = hg.launcher.procs["sim"]
        while True:
            exited = sim.popen is None or sim.popen.poll() is not None
            pairs.add(*live.take())
            for s, js in pairs.ready(flush=exited):
                judge.feed(s, js)
                if judge.done:
                    break
            if judge.done:
                hg.client.pause()
                live.wait_for(SIM_DIAG, 3.0)  # one diag from the paused sim: its guard counts are final
                break
            if exited:
                # the scenario's timeout (duration) is over, or the sim failed: say which, with the launcher's log
                code = sim.popen.returncode if sim.popen is not None else None
                ended = {"sim_exit": code, "sim_time_s": pairs.newest_ns / 1e9}
                if code != 0:
                    ended["log_tail"] = buf.getvalue()[-3000:]
                break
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
           "switch_s": spec.switch_s,
           "mcap": str(spec.mcap) if spec.mcap else None, "profiles": spec.profiles or sc.scenario.profiles,
           "profile": operator_of(sc, spec)[0]}
    if ended is not None:
        row["ended"] = ended
    if trouble := [ln for ln in buf.getvalue().splitlines() if "did not stop" in ln or "exited with code" in ln]:
        row["launcher_trouble"] = trouble[-10:]  # a service that crashed, or was killed at the stop
    if spec.mcap is None:  # the metrics from what this process received
        row.update(metrics(live, sc, graph, judge))
        return row
    t0 = time.monotonic()
    sess = read_session(spec.mcap, READ)
    j2 = judge_session(sess, sc, graph)  # the recorded file is the truth: judge it again from the file
    row.update(metrics(sess, sc, graph, j2))
    tm["metrics_s"] = time.monotonic() - t0
    row["live_judge"] = {"success": judge.success, "t_done": judge.t_done, "reason": judge.reason}
    return row


def figures(rows: list[dict], out: Path) -> list[Path]:
    """The report figures of the first recorded run of each scenario and mode (`locoman.sessions.report`)."""
    try:
        from locoman.sessions import report
    except ImportError:
        return []
    from locoman.sessions.reader import read_session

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
    ap.add_argument("--modes", default="shared,baseline,anticipate",
                    help="comma-separated: shared (the paper), baseline (switches on a stall), anticipate (switches "
                         "ahead, short switch time)")
    ap.add_argument("--sweep-switch", default=None, metavar="S,S,..",
                    help="switch-time sensitivity: run the baseline modes at each of these switch times [s] (shared "
                         "once) and print the switch time at which the baseline would match shared control")
    ap.add_argument("--profiles", default=None, metavar="SET",
                    help="operator profile set for every scenario (default: each scenario's; fixed, people)")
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
    bad = [m for m in modes if m not in MODES]
    if bad:
        ap.error(f"unknown mode(s) {bad}; valid: {', '.join(MODES)}")
    try:
        sweep = [float(x) for x in args.sweep_switch.split(",") if x.strip()] if args.sweep_switch else [None]
        if any(x is not None and not 0 <= x <= 10 for x in sweep):
            raise ValueError(f"--sweep-switch: switch times must be in [0, 10] s, got {args.sweep_switch}")
        if args.profiles is not None:
            from locoman.ingest.profiles import profile_set

            profile_set(args.profiles)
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
                for sw in ([None] if mode == "shared" else sweep):
                    for seed in range(args.seed0, args.seed0 + args.seeds):
                        tag = "" if sw is None else f"-switch{sw:g}"
                        mcap = None if args.no_record else out / f"{sc.name}-{mode}{tag}-seed{seed}.mcap"
                        spec = RunSpec(p.resolve(), mode, seed, mcap, sets, args.profiles, sw)
                        r = run_one(spec, log)
                        rows.append(r)
                        t = f"{r['time_s']:.1f} s" if r.get("time_s") is not None else "-"
                        print(f"{sc.name} {mode}{tag} seed {seed}: {'ok' if r['success'] else 'FAILED'} "
                              f"({r['reason']}), time {t}, switches {r.get('switches')}, wall {r['wall_s']:.0f} s",
                              flush=True)
        summary = summarise(rows)
        print(format_table(summary))
        sweep_out = None
        if sweep != [None]:
            txt, sweep_out = sweep_table(rows, sweep)
            print("switch-time sweep (mean completion time of the successful runs):\n" + txt)
        dirs = figures(rows, out) if args.out else []
        for d in dirs:
            print(f"figures: {d}")
        if args.json:
            doc = {"argv": argv, "runs": rows, "summary": summary, "sweep": sweep_out}
            Path(args.json).write_text(json.dumps(doc, indent=1, default=json_default))
            print(f"wrote {args.json}")
    finally:
        if log is not None:
            log.close()
        if tmp is not None:
            tmp.cleanup()
    return 0 if all(r["success"] for r in rows) else 1
