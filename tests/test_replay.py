"""`locoman replay` as a real process on loopback: recorded timing kept at rate 1 (measured on a receiving
session), halved at rate 2, exact counts and bytes, time windows, pause/step; `--replace ingest` paces a
recorded operator by a live lockstep sim and the controllers use it; command keys are refused onto a
graph whose sim is alive."""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import msgspec
import numpy as np
from graphs import Graph, wait_for
from mcap.reader import make_reader

from locoman.recorder.writer import SessionWriter, session_info
from locoman.registry import SERVICES
from locoman.schemas.config import load_graph
from locoman.schemas.keys import Keys
from locoman.schemas.messages import ArmsCommand, BaseCommand, Diag, ModeState, OperatorForce, arm_views, encode

K = Keys()
MS = 1_000_000
T0 = 1_700_000_000_000_000_000  # [ns] log time of the first message


def write_file(path: Path, items: list[tuple[int, str, bytes]]) -> Path:
    """A recording in the recorder's format (log time offset [ns], stream, payload)."""
    meta, atts = session_info(load_graph(), 0)
    w = SessionWriter(path, prefix=K.prefix, meta=meta, attachments=atts)
    for t, stream, data in items:
        w.write(f"{K.prefix}/{stream}", data, T0 + t)
    w.close()
    return path


def diag(service: str, published: dict[str, int], t: int) -> bytes:
    return encode(Diag(service=service, t_pub_ns=t, seq=0, uptime_s=1.0, rates_hz={}, ages_ms={}, received={},
                       rejected={}, published=published, latency={}))


class Rx:
    """Every sample under the robot's prefix: (perf_counter_ns at receipt, stream, payload)."""

    def __init__(self, session) -> None:
        self.items: list[tuple[int, str, bytes]] = []
        self.lock = threading.Lock()
        p = len(K.prefix) + 1

        def cb(s) -> None:
            t = time.perf_counter_ns()
            with self.lock:
                self.items.append((t, str(s.key_expr)[p:], s.payload.to_bytes()))

        self.sub = session.declare_subscriber(K.all, cb)

    def take(self) -> list[tuple[int, str, bytes]]:
        with self.lock:
            out, self.items = self.items, []
        return out

    def __len__(self) -> int:
        with self.lock:
            return len(self.items)


class WakeProbe:
    """A thread sleeping 1.5-12 ms at a time, recording how late it wakes up: the scheduling floor under
    any pacing on this machine at this moment."""

    def __init__(self) -> None:
        self.late: list[float] = []
        self.stop = threading.Event()
        self.t = threading.Thread(target=self._run, daemon=True)
        self.t.start()

    def _run(self) -> None:
        rng = np.random.default_rng(1)
        while not self.stop.is_set():
            d = rng.uniform(0.0015, 0.012)
            t = time.perf_counter()
            if self.stop.wait(d):  # a timed wait is what is measured here (replay paces by one), not a sync
                break
            self.late.append(time.perf_counter() - t - d)

    def finish(self) -> float:
        """98th percentile of the wake-up lateness [ms]."""
        self.stop.set()
        self.t.join()
        return float(np.percentile(self.late, 98)) * 1e3


def replay(*args: str, connect: list[str], stdout=subprocess.PIPE) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "locoman.cli", "replay", *args, "--no-keys", "--set",
                             f"zenoh.connect={json.dumps(connect)}"], stdout=stdout, stderr=subprocess.STDOUT,
                            text=True)


def finish(p: subprocess.Popen, timeout: float = 60.0) -> str:
    out, _ = p.communicate(timeout=timeout)
    assert p.returncode == 0, out
    return out


ROUTER_ONLY = tuple(n for n in SERVICES if n != "router")


def test_replay_timing_rate_counts_window_and_stepping(tmp_path):
    rng = np.random.default_rng(7)
    items, t = [], 0
    for i in range(240):  # irregular intervals, 1.5 ... 12 ms: about 1.6 s
        t += int(rng.uniform(1.5, 12.0) * MS)
        items.append((t, "operator/left/force", encode(OperatorForce(stamp_ns=i * MS, seq=i, arm="left",
                                                                     f=[float(i % 7), 0.0, 1.0]))))
        if i % 4 == 0:
            items.append((t + 200_000, "cmd/base", encode(BaseCommand(stamp_ns=i * MS, seq=i // 4, v=[0.0] * 3))))
        if i % 60 == 0:
            items.append((t + 300_000, "diag/ingest", diag("ingest", {"operator/left/force": i}, t)))
    f = write_file(tmp_path / "rec.mcap", items)
    want = [(t, s, d) for t, s, d in items if not s.startswith("diag/")]  # diag is not replayed by default
    span = (want[-1][0] - want[0][0]) / 1e9

    with Graph(disable=ROUTER_ONLY) as g:
        rx = Rx(g.session)
        view = g.collect("@view/**", None)  # the view mirrors the panel shows: the replay publishes them too
        connect = g.graph.zenoh.connect
        # rate 1: the recorded intervals, measured where they arrive: within 2 ms. On a shared 2-core machine
        # the scheduler alone can wake any process later than that, so a probe thread measures, during the
        # same run, how late a sleeping thread wakes up here; an interval (two wake-ups) is allowed 2 ms or
        # twice the probe's 98th percentile, whichever is larger. Best of up to 3 runs; counts on every run.
        runs = []
        for _ in range(3):
            probe = WakeProbe()
            out = finish(replay(str(f), connect=connect))  # no sim alive: cmd/base is replayed too
            floor_ms = probe.finish()
            assert f"replayed {len(want)} messages on 2 streams" in out
            got = wait_for(lambda: len(rx) >= len(want) and rx.take(), 10, "every message")
            assert [(s, d) for _, s, d in got] == [(s, d) for _, s, d in want]  # exact: bytes, order, count
            err_ms = np.abs(np.diff([t for t, _, _ in got]) - np.diff([t for t, _, _ in want])) / 1e6
            allowed = max(2.0, 2 * floor_ms)
            runs.append((np.mean(err_ms <= allowed), err_ms, allowed))
            print(f"rate 1: interval error p50 {np.median(err_ms):.3f} ms, p95 {np.percentile(err_ms, 95):.3f} ms, "
                  f"max {err_ms.max():.3f} ms; {np.sum(err_ms > 2.0)} of {len(err_ms)} off by > 2 ms; "
                  f"this machine's wake-up lateness p98 {floor_ms:.3f} ms")
            if runs[-1][0] >= 0.98:
                break
        with view.lock:
            mirrored = list(zip(view.keys, view.items, strict=True))
        for st in ("operator/left/force", "cmd/base"):
            got_v = [b for k, b in mirrored if k == f"{K.prefix}/@view/{st}"]
            assert 0 < len(got_v) <= len(runs) * (60.0 * span + 1), f"@view/{st}: {len(got_v)} for {span:.2f} s"
            assert set(got_v) <= {d for _, s_, d in want if s_ == st}, f"@view/{st}: copies of {st} only"
        ok, err_ms, allowed = max(runs, key=lambda r: r[0])
        assert np.median(err_ms) < allowed / 4
        assert ok >= 0.98, f"{np.sum(err_ms > allowed)} of {len(err_ms)} intervals off by > {allowed:.2f} ms"

        # rate 2: half the wall time; --include diag/* brings diag back
        finish(replay(str(f), "--rate", "2", "--include", "*", connect=connect))
        got = wait_for(lambda: len(rx) >= len(items) and rx.take(), 10, "every message at rate 2")
        assert len(got) == len(items)
        wall = (got[-1][0] - got[0][0]) / 1e9
        full = (items[-1][0] - items[0][0]) / 1e9
        assert abs(wall - full / 2) < 0.05 * full + 0.02, (wall, full)
        assert abs(span - 2 * (got[-2][0] - got[0][0]) / 1e9) < 0.1 * span + 0.05

        # a window of the file (offsets from its first message), as fast as possible
        lo, hi = 0.4, 0.9
        sel = [x for x in items if lo * 1e9 <= x[0] - items[0][0] < hi * 1e9 and x[1] == "operator/left/force"]
        finish(replay(str(f), "--rate", "inf", "--start", str(lo), "--end", str(hi), "--include", "operator/*",
                      connect=connect))
        got = wait_for(lambda: len(rx) >= len(sel) and rx.take(), 10, "the window")
        assert [d for _, _, d in got] == [d for _, _, d in sel]

        # paused start: SIGUSR2 steps one message, SIGUSR1 resumes
        log = tmp_path / "paused.log"
        with open(log, "w") as lf:
            p = replay(str(f), "--paused", "--rate", "inf", "--include", "operator/*", connect=connect, stdout=lf)
            try:
                wait_for(lambda: "replaying" in log.read_text(), 30, "the replay to start (paused)")
                for n in (1, 2, 3):
                    p.send_signal(signal.SIGUSR2)
                    wait_for(lambda n=n: len(rx) >= n, 10, f"step {n}")
                assert len(rx) == 3 and p.poll() is None
                p.send_signal(signal.SIGUSR1)
                p.wait(30)
            finally:
                if p.poll() is None:
                    p.kill()
        assert p.returncode == 0, log.read_text()
        n_force = sum(1 for x in items if x[1] == "operator/left/force")
        got = wait_for(lambda: len(rx) >= n_force and rx.take(), 10, "the rest after resuming")
        forces = [d for _, s, d in items if s == "operator/left/force"]
        assert [d for _, _, d in got] == forces

        # --loop starts over at the end, until stopped (SIGINT: a clean exit)
        p = replay(str(f), "--loop", "--rate", "inf", "--include", "operator/*", connect=connect)
        try:
            wait_for(lambda: len(rx) >= 2 * n_force + 10, 30, "more than two passes")
            p.send_signal(signal.SIGINT)
            finish(p)
        finally:
            if p.poll() is None:
                p.kill()
        got = [d for _, _, d in rx.take()]
        assert got[:2 * n_force] == forces + forces


def test_replace_ingest_in_lockstep_and_command_refusal(tmp_path):
    n = 300  # ticks: 0.3 s of a recorded operator
    items = []
    f_left = {}
    for k in range(n):
        t = k * MS
        fl = [round(20.0 * math.sin(k / 40.0), 6), 5.0, -3.0]
        f_left[k * MS] = fl
        items.append((t, "operator/left/force", encode(OperatorForce(stamp_ns=k * MS, seq=k, arm="left", f=fl))))
        items.append((t + 1000, "operator/right/force", encode(OperatorForce(stamp_ns=k * MS, seq=k, arm="right",
                                                                             f=[0.0] * 3, tracking=False))))
        if k % 100 == 0:
            items.append((t + 2000, "mode", encode(ModeState(stamp_ns=k * MS, seq=k // 100, mode="shared",
                                                             control_point={"left": "ee", "right": "ee"},
                                                             switches=0))))
        items.append((t + 3000, "cmd/base", encode(BaseCommand(stamp_ns=k * MS, seq=k, v=[0.0] * 3))))
    items.append((n * MS, "diag/ingest", diag("ingest", {"operator/left/force": n, "operator/right/force": n,
                                                          "mode": 3}, 0)))
    items.append((n * MS + 1, "diag/sim", diag("sim", {"state/joints": n}, 0)))
    f = write_file(tmp_path / "operator.mcap", items)
    live = tmp_path / "live.mcap"
    # the file has operator input on every tick: so does the graph (no ingest.rate_hz decimation)
    g = Graph({"clock": "lockstep", "rate_hz": 1000.0, "recorder": {"out": str(live)},  # the file's 1 ms ticks
               "launch": {"ingest": {"enabled": False}}, "ingest": {"rate_hz": 0.0}},
              enable=("recorder",), disable=("panel",))
    connect = g.overrides["zenoh"]["connect"]
    # the replay first (it waits for the router), so it is the operator from the sim's first tick
    rp = replay(str(f), "--replace", "ingest", "--set", "clock=lockstep", connect=connect)
    try:
        with g:
            out = finish(rp, timeout=120)
            assert f"replayed {2 * n + 3} messages on 3 streams" in out, out
            assert "paced by the live sim" in out
            # the sim is alive: command streams are refused, with a clear error and a non-zero exit, and
            # nothing of the file is published first (a fresh session's one-off liveliness query can miss the
            # sim; the recording below would hold the extra messages); three times, as that was a race
            for _ in range(3):
                r = replay(str(f), connect=connect)
                err, _ = r.communicate(timeout=60)
                assert r.returncode == 2, err
                assert "refusing to publish command streams (cmd/base)" in err and "--allow-commands" in err
                assert "replaying" not in err, err  # refused before the first message, not stopped after
    finally:
        if rp.poll() is None:
            rp.kill()

    with open(live, "rb") as fh:
        msgs = list(make_reader(fh).iter_messages(log_time_order=True))
    by: dict[str, list] = {}
    for _, ch, m in msgs:
        by.setdefault(ch.metadata["stream"], []).append(m)
    # the replayed operator is on the wire byte for byte, and nothing of ingest's came from anywhere else; a tick
    # the sim re-published for a late participant (a nudge, after 2 s) has its batch sent again, so a slow
    # machine may record a copy per nudge, right after the original
    got = [m.data for m in by["operator/left/force"]]
    assert list(dict.fromkeys(got)) == [d for _, s, d in items if s == "operator/left/force"]
    ddec = msgspec.json.Decoder(Diag)
    nudges = max((ddec.decode(m.data).counters.get("lockstep_nudges", 0) for m in by["diag/sim"]), default=0)
    assert len(got) - n <= nudges, f"{len(got) - n} copies of replayed messages, {nudges} nudges"
    assert all(got[i] == got[i - 1] for i in range(1, len(got)) if got[i] in got[:i]), "copies follow originals"
    assert len(set(m.data for m in by["mode"])) == 3
    # the arm used the replayed force of each tick (lockstep: the same stamp), for every recorded tick
    dec = msgspec.json.Decoder(ArmsCommand)
    cmds = {c.stamp_ns: c for c in (arm_views(dec.decode(m.data))["left"] for m in by["cmd/arm"])
            if c.stamp_ns in f_left}
    assert sorted(cmds) == sorted(f_left)
    for k, c in cmds.items():
        assert c.input == "force" and c.f_in == f_left[k], (k, c.f_in, f_left[k])
    base = [m for m in by.get("cmd/base", []) if m.data in {d for _, s, d in items if s == "cmd/base"}]
    assert not base  # the recorded commands were never published


def test_command_refusal_onto_a_running_graph_publishes_nothing(tmp_path):
    """Replaying commands onto a graph whose sim runs: refused before the first message, every time. (A
    fresh session's one-off liveliness query could come back with the router's token only; the replay then
    published the whole file, its base commands included, onto the live sim.)"""
    items = []
    for k in range(50):
        items.append((k * MS, "operator/left/force", encode(OperatorForce(stamp_ns=k * MS, seq=k, arm="left",
                                                                          f=[1.0, 0.0, 0.0]))))
        items.append((k * MS + 1000, "cmd/base", encode(BaseCommand(stamp_ns=k * MS, seq=k, v=[0.3, 0.0, 0.0]))))
    f = write_file(tmp_path / "cmds.mcap", items)
    with Graph({"launch": {"ingest": {"enabled": False}}}) as g:
        forces = g.collect("operator/left/force", None)
        for _ in range(5):
            r = replay(str(f), connect=g.overrides["zenoh"]["connect"])
            out, _ = r.communicate(timeout=60)
            assert r.returncode == 2, out
            assert "refusing to publish command streams (cmd/base)" in out and "replaying" not in out, out
        # ("replaying" is printed after the pre-flight, before any publisher exists: nothing can have gone out)
        assert forces.snapshot() == [], "the refused replay published operator input"


def test_replacing_a_service_that_is_alive_is_refused(tmp_path):
    items = [(k * MS, "operator/left/force", encode(OperatorForce(stamp_ns=k * MS, seq=k, arm="left",
                                                                  f=[1.0, 0.0, 0.0]))) for k in range(20)]
    items.append((20 * MS, "diag/ingest", diag("ingest", {"operator/left/force": 20}, 0)))
    f = write_file(tmp_path / "op.mcap", items)
    with Graph({"ingest": {"source": "none"}}) as g:
        for _ in range(3):
            r = replay(str(f), "--replace", "ingest", connect=g.overrides["zenoh"]["connect"])
            out, _ = r.communicate(timeout=60)
            assert r.returncode == 2, out
            assert "ingest is alive in the graph" in out and "replaying" not in out, out
