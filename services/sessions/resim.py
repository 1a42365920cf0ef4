"""`locoman resim FILE [--set KEY=VALUE ...] [--out NEW.mcap]`: re-simulate a recorded session in lockstep and
compare the new joint and base trajectories with the recorded ones.

    locoman resim FILE [--set KEY=VALUE ...] [--out NEW.mcap [--force]] [--duration S] [--tol RAD]
                       [--json RESULT.json] [--log LAUNCH.log] [--stall-timeout S]

- A FRESH graph is launched from the file's recorded graph config, with `clock = "lockstep"`, the sim paused
  until everything is connected, the operator source (`ingest`) and the panel disabled, the recorder enabled
  only with `--out` (it writes NEW.mcap), a free router port, and the `--set` overrides on top (a what-if:
  e.g. `--set vtr.thresholds.left.d=[0.2,0.2,0.2]`).
- This process is the operator source: it holds the liveliness token `locoman/<robot>/@alive/ingest` and, when
  the new sim's `state/joints` of stamp k arrives, publishes the recorded operator messages of stamp k
  (`operator/<arm>/force`, which carry the mode and the control point, `operator/<arm>/velocity`,
  `operator/object/velocity`, and `mode`) with the same payload and its own seq/t_pub_ns. A tick without a
  recorded force for an arm the operator drives (a recording made in real time) gets the previous one,
  restamped ("held"), so the lockstep graph never waits forever.
- Params changes (`params/<svc>/applied`, as the change from the previous params of that service) are applied
  at the recorded stamp s, at the point of the lockstep cycle where the recorded service had them: the sim
  before it steps tick s; vtr after its tick s (in force from tick s + 1); an arm or the base after its
  command of tick s (from tick s + 1). Changes recorded before the first tick are applied before the sim
  starts. The sim's `paused` and `duration_s` are the resim's own; a field given with --set keeps the --set
  value (the recorded change of that field is dropped and reported).
- Recorded e-stops are sent at the tick that was the newest one when they were received (approximate: the
  e-stop is latched asynchronously by every service).
- The comparison matches ticks by stamp and prints the largest deviation per joint group (arms, torso, legs
  with wheels, base position [m], base yaw [rad]). `--tol`: exit code 1 if a joint or base deviation exceeds
  it (default: no check).

Two re-simulations of one file are identical; re-simulating a session recorded in lockstep reproduces it
(0 deviation here; the requirement is 1e-6 rad).
"""

from __future__ import annotations

import argparse
import bisect
import io
import json
import queue
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec

from locoman.graph_client import HeadlessGraph, ParamsError
from locoman.schemas.config import RENAMED_SERVICES, SECTIONS, merge
from locoman.schemas.graph import LOCKSTEP_PARTICIPANTS, NODES
from locoman.schemas.keys import ARMS, Stream
from locoman.schemas.messages import HEAD, EStop, JointState, OperatorForce
from locoman.sessions.compare import compare, format_comparison, max_deviation
from locoman.sessions.reader import Session, read_session
from locoman.sessions.ticks import TickFeed
from locoman.shell.publish import StreamPublisher
from locoman.shell.session import free_port
from locoman.version import commit_note

OPERATOR = "ingest"  # the service name this process stands in for
# Streams the resim feeds into the new graph, as the operator source.
FED = (Stream.FORCES, Stream.VELOCITIES, Stream.OBJECT_VELOCITY, Stream.MODE)
ESTOPS = (Stream.ESTOP, Stream.ESTOP_OPERATOR)  # the robot side's and the operator's, each sent on its own key
READ = FED + (Stream.STATE_JOINTS, Stream.PARAMS_APPLIED, *ESTOPS)
# Params fields that belong to the resim, not to the recorded session.
OWN_FIELDS = {"sim": {"paused", "duration_s"}}
# The services a resim runs (the clock, the relay, the participants) and the command stream each participant
# publishes: from the graph declaration (schemas/graph.py).
CORE_SERVICES = tuple(n.name for n in NODES if n.lockstep in ("clock", "relay", "participant"))
CMD_STREAM = {n.name: n.outputs[0] for n in NODES if n.lockstep == "participant"}


class ResimError(RuntimeError):
    pass


# ---- what to feed -------------------------------------------------------------------------------------
def diff(old: Any, new: Any) -> dict:
    """The leaves of `new` that differ from `old` (nested dicts), as a partial params change."""
    out: dict = {}
    for k, v in new.items():
        o = old.get(k, _MISSING) if isinstance(old, dict) else _MISSING
        if isinstance(v, dict) and isinstance(o, dict):
            d = diff(o, v)
            if d:
                out[k] = d
        elif v != o:
            out[k] = v
    return out


_MISSING = object()


def _paths(d: dict, pre: tuple = ()) -> list[tuple]:
    out = []
    for k, v in d.items():
        if isinstance(v, dict) and v:
            out += _paths(v, (*pre, k))
        else:
            out.append((*pre, k))
    return out


def prune(change: dict, keep_out: dict) -> tuple[dict, list[str]]:
    """`change` without the paths that `keep_out` (a nested dict) sets or lies under; and what was dropped."""
    taken = _paths(keep_out)
    out: dict = {}
    dropped: list[str] = []
    for p in _paths(change):
        if any(p[:len(t)] == t or t[:len(p)] == p for t in taken):
            dropped.append(".".join(map(str, p)))
            continue
        v: Any = change
        for k in p:
            v = v[k]
        d = out
        for k in p[:-1]:
            d = d.setdefault(k, {})
        d[p[-1]] = v
    return out, dropped


@dataclass
class Change:
    service: str
    stamp_ns: int
    params: dict  # partial change
    before_start: bool  # recorded before the first tick: applied before the sim starts
    dropped: list[str] = field(default_factory=list)  # fields kept at their --set value


def params_changes(sess: Session, sets: dict, services: set[str]) -> tuple[list[Change], list[str]]:
    """The recorded params changes of the services that run in the resim, each as the change from that
    service's previous params; and notes."""
    gd = sess.graph_dict or {}
    t0 = sess.log_times(Stream.STATE_JOINTS)[0] if sess.log_times(Stream.STATE_JOINTS) else 0
    out: list[Change] = []
    notes: list[str] = []
    for name, msgs in sess.matching(Stream.PARAMS_APPLIED).items():
        old = name.split("/")[1]
        svc = RENAMED_SERVICES.get(old, old)  # a recording made before the service was renamed
        if svc != old and svc in services:
            notes.append(f"params/{old} (recorded) applied to {svc}, the service that took its place")
        sec = SECTIONS.get(svc)
        if svc not in services or sec is None:
            continue
        prev = gd.get(sec, {})
        for m, log_ns in zip(msgs, sess.log_times(name), strict=True):
            d = diff(prev, m.params)
            prev = m.params
            for f in OWN_FIELDS.get(svc, ()):
                d.pop(f, None)
            if not d:
                continue
            d, dropped = prune(d, sets.get(sec, {}))
            if dropped:
                notes.append(f"params/{svc} at t={m.stamp_ns / 1e9:.3f} s: kept the --set value of "
                             f"{', '.join(dropped)}")
            if d:
                out.append(Change(svc, m.stamp_ns, d, log_ns < t0, dropped))
    out.sort(key=lambda c: (c.stamp_ns, c.service))
    return out, notes


@dataclass
class Plan:
    """What the resim sends, per tick stamp."""

    by_stamp: dict[int, list[tuple[str, Any]]]  # stamp -> [(stream, message)] in recorded order
    stamps: list[int]  # sorted keys of by_stamp
    required: tuple[str, ...]  # arms whose force is needed at every tick (ingest.arms)
    first: dict[str, Any]  # stream -> its first recorded message (for the filler)
    estops: dict[int, list[tuple[str, EStop]]]  # tick stamp -> [(stream, e-stop)] to send before that tick's input
    estops_before: list[tuple[str, EStop]]


def plan(sess: Session) -> Plan:
    by: dict[int, list[tuple[str, Any]]] = {}
    seen: set[tuple[str, int]] = set()
    first: dict[str, Any] = {}
    items: list[tuple[int, str, Any]] = []
    for g in FED:
        for stream, msgs in sess.matching(g).items():
            for m, log_ns in zip(msgs, sess.log_times(stream), strict=True):
                if (stream, m.stamp_ns) in seen:  # a re-published tick: its first message counts
                    continue
                seen.add((stream, m.stamp_ns))
                first.setdefault(stream, m)
                items.append((log_ns, stream, m))
    items.sort(key=lambda x: x[0])
    for _, stream, m in items:
        by.setdefault(m.stamp_ns, []).append((stream, m))
    # force last within a tick: velocities first, so the force (the tick) finds them
    for lst in by.values():
        lst.sort(key=lambda x: x[0].endswith("/force"))
    gd = sess.graph_dict or {}
    required = tuple(a for a in (gd.get("ingest", {}).get("arms") or []) if a in ARMS)
    estops: dict[int, list[tuple[str, EStop]]] = {}
    before: list[tuple[str, EStop]] = []
    jl = sess.log_times(Stream.STATE_JOINTS)
    js = [m.stamp_ns for m in sess.msgs(Stream.STATE_JOINTS)]
    got = sorted(((log_ns, st, m) for st in ESTOPS for m, log_ns in zip(sess.msgs(st), sess.log_times(st),
                                                                         strict=True)), key=lambda x: x[0])
    for log_ns, st, m in got:
        i = bisect.bisect_right(jl, log_ns) - 1
        (before.append((st, m)) if i < 0 else estops.setdefault(js[i], []).append((st, m)))
    return Plan(by, sorted(by), required, first, estops, before)


# ---- the new graph ------------------------------------------------------------------------------------
def resim_graph(sess: Session, sets: dict, out: Path | None, duration_s: float | None,
                scene_dir: Path | None = None) -> tuple[dict, float]:
    """The new graph's config (a dict): the recorded one, made local, lockstep and paused, the operator source
    off, the recorder on only for `out`, then `sets`. Returns it and the duration to re-simulate [s].

    The controllers wait for operator input on every tick (`ingest.rate_hz = 0`): this process then holds the
    recorded input over the ticks between the recorded operator ticks (what the recorded controllers did), and
    every tick is gated, so a params change lands exactly where it was recorded."""
    if sess.graph_dict is None:
        raise ResimError(f"{sess.paths[0]} has no graph config in its metadata: cannot re-simulate it")
    gd = sess.graph_dict
    stamps = [m.stamp_ns for m in sess.msgs(Stream.STATE_JOINTS)]
    if not stamps:
        raise ResimError(f"{sess.paths[0]} has no state/joints: nothing to re-simulate")
    dt_ns = round(1e9 / float(gd.get("rate_hz", 1000.0)))
    end_ns = max(stamps)
    if duration_s is not None:
        end_ns = min(end_ns, int(round(duration_s * 1e9 / dt_ns)) * dt_ns)
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    rec_launch = gd.get("launch", {}) or {}
    from locoman.registry import DEFAULT_ENABLED, SERVICES

    launch = {}
    for n in SERVICES:
        on = bool(rec_launch.get(n, {}).get("enabled", n in DEFAULT_ENABLED)) if n in CORE_SERVICES else False
        launch[n] = {"enabled": on, "restart": "never", "host": "local"}
    launch["router"]["enabled"] = True
    launch["recorder"]["enabled"] = out is not None
    fixed: dict = {
        "clock": "lockstep",
        "zenoh": {"mode": "peer", "connect": [ep], "listen": ["tcp/127.0.0.1:0"], "multicast": False,
                  "config_file": "", "user": "", "password": ""},
        "router": {"enabled": True, "listen": [ep], "config_file": ""},
        # the sim stops at the first stamp >= duration: half a tick before the end, so it ends exactly there
        "sim": {"paused": True, "duration_s": (end_ns - dt_ns / 2) / 1e9 if end_ns > 0 else dt_ns / 2e9},
        "panel": {"port": free_port()},
        "ingest": {"rate_hz": 0.0},
        "launch": launch,
    }
    if out is not None:
        fixed["recorder"] = {"out": str(out), "split_mb": 0.0, "split_s": 0.0}
    if "scene" not in (sets.get("sim") or {}) and scene_dir is not None:
        # (an evaluation's patched scene, in a temporary folder since removed: the copy the session carries)
        if (scene := sess.scene_file(scene_dir)) is None:
            raise ResimError(f"the session's sim scene {sess.graph.sim.scene!r} is not here, and the session carries "
                             "no copy of it (--set sim.scene=FILE)")
        if scene:
            fixed["sim"]["scene"] = scene
    cfg = merge(merge(gd, fixed), sets)
    if cfg.get("clock") != "lockstep":
        raise ResimError("resim runs the graph in lockstep: do not --set clock")
    return cfg, end_ns / 1e9


# ---- the run ------------------------------------------------------------------------------------------
@dataclass
class Result:
    comparison: dict
    new_joints: list[JointState]
    out: Path | None
    ticks: int  # operator ticks sent
    held: int  # (arm, tick) without a recorded force: the previous one was sent again
    filled: int  # (arm, tick) before any recorded force: a zero, not-tracking force was sent
    changes: list[Change]
    notes: list[str]
    wall_s: float


class Resim:
    def __init__(self, sess: Session, sets: dict | None = None, out: Path | None = None,
                 duration_s: float | None = None, log: io.TextIOBase | None = None,
                 stall_timeout_s: float = 60.0, say: Callable[[str], None] | None = None) -> None:
        self.sess = sess
        self.sets = sets or {}
        self.out = out
        self._scene_dir = tempfile.TemporaryDirectory(prefix="locoman-resim-scene-")  # (removed with this object)
        self.cfg, self.end_s = resim_graph(sess, self.sets, out, duration_s, Path(self._scene_dir.name))
        self.end_ns = int(round(self.end_s * 1e9))
        self.plan = plan(sess)
        self.log = log if log is not None else io.StringIO()
        self.stall_timeout_s = stall_timeout_s
        self.say = say or (lambda s: None)
        self.notes: list[str] = list(sess.notes)
        if (n := commit_note(sess.commit)) is not None:
            self.notes.append(n)
        gd = sess.graph_dict or {}
        if gd.get("clock") != "lockstep":
            self.notes.append(f"the session was recorded with clock = {gd.get('clock')!r}: the re-simulation feeds "
                              "its operator input by stamp and is not expected to reproduce it exactly")
        js = sess.msgs(Stream.STATE_JOINTS)
        if js and js[0].stamp_ns != 0:
            self.notes.append(f"the recording starts at t = {js[0].stamp_ns / 1e9:.3f} s, not at the sim's start: "
                              "the re-simulation starts from the initial state")
        if not self.plan.required:
            self.notes.append("ingest.arms is empty: the lockstep graph does not wait for the operator input, so "
                              "params changes cannot be placed exactly")
        self.dt_ns = round(1e9 / float(self.cfg.get("rate_hz", 1000.0)))
        # per-run state
        self.pubs: dict[str, Any] = {}
        self.seq: dict[str, int] = {}
        self.last_sent: dict[str, Any] = {}  # stream -> the message last sent on it (as recorded)
        self.fillers: dict[str, OperatorForce] = {}  # force stream -> the zero force sent before the first one
        self.feed = TickFeed()  # the live sim's ticks; the newest one input was sent for, and what
        self.ticks = self.held = self.filled = 0
        self.changes: list[Change] = []
        self.changes_at: dict[tuple[str, int], list[Change]] = {}
        self.applied: list[Change] = []
        self.cv = threading.Condition()
        self.vtr_stamp: dict[str, int] = {}
        self.cmd_stamp: dict[str, int] = {}

    # ---- helpers -------------------------------------------------------------------------------------
    def _query(self, service: str, change: dict | None) -> dict:
        try:
            return self.graph.params(service, change)
        except ParamsError as e:
            raise ResimError(f"params/{service} rejected {change}: {e}" if e.replied else str(e)) from e

    def _wait_stamp(self, what: dict[str, int], streams: list[str], k: int, timeout: float = 30.0) -> None:
        deadline = time.monotonic() + timeout
        with self.cv:
            while any(what.get(s, -1) < k for s in streams):
                self._check_procs()
                left = deadline - time.monotonic()
                if left <= 0:
                    raise ResimError(f"timed out waiting for {streams} of t={k / 1e9:.3f} s")
                self.cv.wait(min(left, 0.1))

    def _check_procs(self, allow_sim_exit: bool = False) -> None:
        for n, p in self.launcher.procs.items():
            if p.popen is None:
                continue
            code = p.popen.poll()
            if code is None or (n == "sim" and code == 0 and allow_sim_exit):
                continue
            raise ResimError(f"service {n} exited with code {code} during the re-simulation")

    def _send(self, stream: str, m: Any, stamp_ns: int | None = None) -> None:
        seq = self.seq.get(stream, 0)
        fields: dict[str, Any] = {"seq": seq, "t_pub_ns": time.monotonic_ns()}
        if stamp_ns is not None:
            fields["stamp_ns"] = stamp_ns
        self.pubs[stream].put(msgspec.json.encode(msgspec.structs.replace(m, **fields)))
        self.seq[stream] = seq + 1

    def _pub(self, stream: str) -> None:
        if stream not in self.pubs:
            self.pubs[stream] = StreamPublisher(self.session, self.keys, stream,
                                                view_rate_hz=self.launcher.graph.view_rate_hz)

    # ---- one tick ------------------------------------------------------------------------------------
    def _batch(self, k: int, prev_k: int) -> list[tuple[str, Any, int | None]]:
        """What to send for tick k: recorded messages stamped in (prev_k, k], then held/filled forces."""
        p = self.plan
        out: list[tuple[str, Any, int | None]] = []
        lo = bisect.bisect_right(p.stamps, prev_k)
        hi = bisect.bisect_right(p.stamps, k)
        for s in p.stamps[lo:hi]:
            out += [(st, m, None) for st, m in p.by_stamp[s]]
        got = {st: m for st, m, _ in out if m.stamp_ns == k}
        extra: list[tuple[str, Any, int | None]] = []
        for a in p.required:
            fk = Stream.force(a)
            f = got.get(fk)
            if f is None:
                last = next((m for st, m, _ in reversed(out) if st == fk), self.last_sent.get(fk))
                if last is not None and last is not self.fillers.get(fk):
                    f = last
                    self.held += 1
                else:  # before the operator's first force: none (tracking off), so nothing waits forever
                    f = self.fillers.get(fk)
                    if f is None:
                        f0 = p.first.get(fk)
                        f = self.fillers[fk] = OperatorForce(stamp_ns=0, seq=0, arm=a, f=[0.0, 0.0, 0.0],
                                                             tracking=False,
                                                             mode=f0.mode if f0 is not None else "shared")
                    self.filled += 1
                extra.append((fk, f, k))
            src = {"velocity": Stream.velocity(a), "object": Stream.OBJECT_VELOCITY}.get(f.input)
            if src is not None and src not in got and self.last_sent.get(src) is not None:
                extra.insert(0, (src, self.last_sent[src], k))
                self.held += 1
        return out + extra

    @property
    def last_k(self) -> int:
        return self.feed.last_k

    def _tick(self, k: int) -> None:
        self.feed.step(k, self._new_tick, lambda it: self._send(*it))

    def _new_tick(self, k: int) -> None:
        for c in self.changes_at.get(("sim", k), []):
            self._apply(c)
        vtr = self.changes_at.get(("vtr", k), [])
        if vtr:
            self._wait_stamp(self.vtr_stamp, [Stream.VTR], k)
            for c in vtr:
                self._apply(c)
        for svc in LOCKSTEP_PARTICIPANTS:
            if self._gated(svc):  # it computes tick k only after this input: its tick k-1 is done
                for c in self.changes_at.get((svc, k - self.dt_ns), []):
                    self._apply(c)
            else:  # it computes tick k by itself: wait for its command of tick k, then change it (from k + 1)
                cs = self.changes_at.get((svc, k), [])
                if cs:
                    self._wait_stamp(self.cmd_stamp, [CMD_STREAM[svc]], k)
                    for c in cs:
                        self._apply(c)
        for st, m in self.plan.estops.get(k, []):
            self._send(st, m)
        for st, m, stamp in self._next(k):
            self._send(st, m, stamp)

    def _next(self, k: int) -> list[tuple[str, Any, int | None]]:
        """The messages to send for a new tick k, as (stream, recorded message, new stamp or None), in order."""
        batch = self._batch(k, self.last_k)
        for st, m, _ in batch:
            self.last_sent[st] = m
        self.ticks += 1
        return self.feed.take(k, batch)

    def _gated(self, svc: str) -> bool:
        """The arm (both arms) and the base compute tick k only once the operator input of tick k is in."""
        return bool(self.plan.required)

    def _apply(self, c: Change) -> None:
        self._query(c.service, c.params)
        self.applied.append(c)
        self.say(f"params/{c.service}: applied {json.dumps(c.params)} at t={c.stamp_ns / 1e9:.3f} s")

    # ---- the whole run -------------------------------------------------------------------------------
    def run(self) -> Result:
        import zenoh

        from locoman.launch import LaunchError

        t_start = time.monotonic()
        fd, gpath = tempfile.mkstemp(prefix="locoman-resim-", suffix=".json")
        with open(fd, "wb") as f:
            f.write(msgspec.json.encode(self.cfg))
        try:
            self.graph = HeadlessGraph(gpath, None, out=self.log, supervise=False)
        except (ValueError, msgspec.ValidationError) as e:
            raise ResimError(f"the re-simulation's graph config is invalid: {e}") from e
        finally:
            Path(gpath).unlink(missing_ok=True)
        self.launcher = self.graph.launcher
        self.keys = self.graph.keys
        running = set(self.graph.services)
        self.changes, notes = params_changes(self.sess, self.sets, running)
        self.notes += notes
        for c in self.changes:
            if not c.before_start:
                self.changes_at.setdefault((c.service, c.stamp_ns), []).append(c)
        self.session = None
        token = None
        try:
            self.say(f"launching a fresh lockstep graph: {', '.join(self.launcher.names)}")
            # direct links to every service first, so this session's declarations and the sync below take the
            # same link, in order
            self.graph.start()
            self.session = s = self.graph.session

            def stamp_cb(store: dict[str, int]):
                def cb(smp: zenoh.Sample) -> None:
                    k = HEAD.decode(smp.payload.to_bytes()).stamp_ns
                    st = self.keys.stream(str(smp.key_expr))
                    with self.cv:
                        if k > store.get(st, -1):
                            store[st] = k
                        self.cv.notify_all()
                return cb

            self.feed.listen(s, self.keys.state_joints, keep_raw=True)
            subs = []
            if any(c.service == "vtr" for c in self.changes):
                subs.append(s.declare_subscriber(self.keys.vtr, stamp_cb(self.vtr_stamp)))
            if any(c.service in CMD_STREAM and not self._gated(c.service) for c in self.changes):
                subs.append(s.declare_subscriber(self.keys.cmd_all, stamp_cb(self.cmd_stamp)))
            for stream in {st for lst in self.plan.by_stamp.values() for st, _ in lst}:
                self._pub(stream)
            for a in self.plan.required:
                self._pub(Stream.force(a))
            for st in {st for lst in (*self.plan.estops.values(), self.plan.estops_before) for st, _ in lst}:
                self._pub(st)
            token = s.liveliness().declare_token(self.keys.alive(OPERATOR))
            try:  # every service has seen this session's declarations (same link, in order)
                self.graph.sync()
            except ParamsError as e:
                raise ResimError(str(e)) from e
            for c in self.changes:
                if c.before_start:
                    self._apply(c)
            for st, m in self.plan.estops_before:
                self._send(st, m)
            self.say(f"re-simulating {self.end_s:.3f} s of sim time")
            self._query("sim", {"paused": False})
            t_last = time.monotonic()
            sim = self.launcher.procs.get("sim")
            while self.last_k < self.end_ns:
                try:
                    k = self.feed.get(timeout=0.2)
                except queue.Empty:
                    # the sim exits once it has published its final state, which may still be on its way here
                    self._check_procs(allow_sim_exit=True)
                    if sim is not None and sim.popen is not None and sim.popen.poll() == 0 and \
                            time.monotonic() - t_last > min(5.0, self.stall_timeout_s):
                        raise ResimError(f"the sim ended at t={self.last_k / 1e9:.3f} s, before the "
                                         f"re-simulation's end at {self.end_s:.3f} s") from None
                    if time.monotonic() - t_last > self.stall_timeout_s:
                        raise ResimError(f"the re-simulation stalled at t={self.last_k / 1e9:.3f} s "
                                         f"(no new tick for {self.stall_timeout_s:.0f} s)") from None
                    continue
                t_last = time.monotonic()
                self._tick(k)
            # the sim ends by itself at its duration (after publishing the final state): wait for it
            deadline = time.monotonic() + self.stall_timeout_s
            while sim is not None and sim.popen is not None and sim.popen.poll() is None:
                self._check_procs(allow_sim_exit=True)
                try:
                    k = self.feed.get(timeout=0.1)
                    self._tick(k)
                except queue.Empty:
                    pass
                if time.monotonic() > deadline:
                    raise ResimError("the sim did not end at the re-simulation's duration")
            self._check_procs(allow_sim_exit=True)
        except LaunchError as e:
            raise ResimError(f"the graph did not start: {e}") from e
        except TimeoutError as e:
            raise ResimError(str(e)) from e
        finally:
            if token is not None:
                token.undeclare()
            self.graph.close()
        dec = msgspec.json.Decoder(JointState)
        new = [dec.decode(b) for b in list(self.feed.raw)]
        recorded = [m for m in self.sess.msgs(Stream.STATE_JOINTS) if m.stamp_ns <= self.end_ns]
        comp = compare(recorded, new)
        return Result(comp, new, self.out, self.ticks, self.held, self.filled, self.applied, self.notes,
                      time.monotonic() - t_start)


def resimulate(path: str | Path | list, sets: dict | None = None, out: str | Path | None = None,
               duration_s: float | None = None, log=None, say=None, stall_timeout_s: float = 60.0) -> Result:
    """Re-simulate a recorded session (see the module doc); returns the comparison and the new joints."""
    sess = read_session(path, READ)
    return Resim(sess, sets, Path(out) if out is not None else None, duration_s, log, stall_timeout_s,
                 say).run()


def run(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="locoman resim", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("file", help="a recorded session (MCAP)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a field of the recorded graph, e.g. --set vtr.thresholds.left.d=[0.2,0.2,0.2]")
    ap.add_argument("--out", default=None, metavar="NEW.mcap", help="record the re-simulation into NEW.mcap")
    ap.add_argument("--force", action="store_true", help="overwrite NEW.mcap if it exists")
    ap.add_argument("--duration", type=float, default=None, metavar="S",
                    help="re-simulate only the first S seconds of sim time [s]")
    ap.add_argument("--tol", type=float, default=None, metavar="DEV",
                    help="exit 1 if a joint [rad] or base [m, rad] deviation exceeds DEV")
    ap.add_argument("--json", default=None, metavar="FILE", help="write the comparison as JSON")
    ap.add_argument("--log", default=None, metavar="FILE", help="the services' log lines (default: shown on error)")
    ap.add_argument("--stall-timeout", type=float, default=60.0, metavar="S",
                    help="fail when no new tick comes for S seconds of wall time [s]")
    args = ap.parse_args(argv)

    from locoman.launch import parse_sets
    from locoman.sessions.reader import SessionError

    try:
        sets = parse_sets(args.set)
    except ValueError as e:
        print(f"locoman resim: {e}", file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else None
    if out is not None and out.exists():
        if not args.force:
            print(f"locoman resim: {out} exists; pass --force to overwrite it", file=sys.stderr)
            return 2
        out.unlink()
    if out is not None and Path(args.file).resolve() == out.resolve():
        print("locoman resim: --out must differ from FILE", file=sys.stderr)
        return 2
    log = open(args.log, "w") if args.log else io.StringIO()  # noqa: SIM115 - closed below

    def say(s: str) -> None:
        print(f"resim | {s}", flush=True)

    try:
        r = resimulate(args.file, sets, out, args.duration, log, say, args.stall_timeout)
    except (ResimError, SessionError, OSError) as e:
        print(f"locoman resim: {e}", file=sys.stderr)
        if isinstance(log, io.StringIO):
            tail = log.getvalue().splitlines()[-40:]
            if tail:
                print("the services' last log lines:\n" + "\n".join(tail), file=sys.stderr)
        return 2
    finally:
        if not isinstance(log, io.StringIO):
            log.close()
    for n in r.notes:
        say(f"note: {n}")
    say(f"{r.ticks} operator ticks sent in {r.wall_s:.1f} s"
        + (f"; {r.held} held and {r.filled} filled forces (no recorded input at that tick)"
           if r.held or r.filled else "")
        + (f"; {len(r.changes)} params changes applied" if r.changes else ""))
    if r.out is not None:
        say(f"recorded the re-simulation into {r.out}")
    print(format_comparison(r.comparison), flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps({"file": args.file, "sets": sets, "out": args.out,
                                               "ticks": r.ticks, "held": r.held, "filled": r.filled,
                                               "changes": [vars(c) for c in r.changes], "notes": r.notes,
                                               **r.comparison}, indent=1))
    if args.tol is not None and max_deviation(r.comparison) > args.tol:
        print(f"locoman resim: deviation {max_deviation(r.comparison):.3e} exceeds --tol {args.tol:g}",
              file=sys.stderr)
        return 1
    return 0
