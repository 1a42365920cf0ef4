"""`locoman bench ends`: how many Zenoh message ends the graph pays per control tick, counted, not timed.

One Zenoh-Python message costs about the same CPU at each end whatever its size (it is bound by wake-ups, not
bytes), so the number of ends per tick is what a rate costs. This runs the graph in lockstep (every tick
answered, nothing skipped: the design's count, independent of the machine's load) with the recorder on, pauses
the sim after `--ticks` ticks (it starts once every service is up) and reads every service's cumulative
counters from its diag: publications per stream (its `published`) and deliveries per stream and subscriber
(its `received` + `rejected`; the recorder's as they arrive). diag, params, e-stop and liveliness
are left out (1 Hz or rarer). The view mirrors (`@view/...`, at most `view_rate_hz` each, wall clock) are
not per tick and not counted.

    locoman bench ends [--ticks N] [--no-recorder] [--graph FILE] [--set KEY=VALUE ...]
"""

from __future__ import annotations

import argparse
import io
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import msgspec
import zenoh

from locoman.graph_client import HeadlessGraph
from locoman.launch import parse_sets
from locoman.schemas.keys import DIAG
from locoman.schemas.messages import Diag
from locoman.shell.session import free_port

SKIP = ("diag/", "params/", "@", "estop")


def counted(stream: str) -> bool:
    """Whether a stream is a per-tick data stream (not diag, params, e-stop or liveliness)."""
    return not stream.startswith(SKIP)


@dataclass
class Ends:
    """Message ends of one run: per stream, publications and deliveries per subscriber, over `ticks` ticks."""

    ticks: int
    pubs: dict[str, dict[str, int]] = field(default_factory=dict)  # stream -> publisher -> count
    subs: dict[str, dict[str, int]] = field(default_factory=dict)  # stream -> subscriber -> count

    def per_tick(self, n: int) -> float:
        return n / max(self.ticks, 1)

    @property
    def publications(self) -> float:
        return self.per_tick(sum(n for p in self.pubs.values() for n in p.values()))

    @property
    def deliveries(self) -> float:
        return self.per_tick(sum(n for s in self.subs.values() for n in s.values()))

    @property
    def total(self) -> float:
        return self.publications + self.deliveries

    def lines(self) -> list[str]:
        out = [f"  {'stream':<26} {'pub/tick':>8}  deliveries/tick per subscriber"]
        for s in sorted(set(self.pubs) | set(self.subs)):
            p = self.per_tick(sum(self.pubs.get(s, {}).values()))
            d = ", ".join(f"{k} {self.per_tick(n):.2f}" for k, n in sorted(self.subs.get(s, {}).items()))
            out.append(f"  {s:<26} {p:8.2f}  {d}")
        out.append(f"  total: {self.publications:.2f} publications + {self.deliveries:.2f} deliveries = "
                   f"{self.total:.2f} message ends per tick ({self.ticks} ticks)")
        return out


def ends_from_diags(last: dict[str, Diag]) -> Ends:
    """The counts in each service's newest diag (cumulative), per tick of the sim's `ticks` counter."""
    sim = last.get("sim")
    if sim is None or "ticks" not in sim.counters:
        raise RuntimeError("no diag from the sim")
    e = Ends(int(sim.counters["ticks"]))
    for svc, d in last.items():
        for s, n in d.published.items():
            if counted(s) and n:
                e.pubs.setdefault(s, {})[svc] = n
        for s, n in d.received.items():
            n += d.rejected.get(s, 0)
            if counted(s) and n:
                e.subs.setdefault(s, {})[svc] = n
    return e


class _Newest:
    """The newest two diags of each service and when they arrived, from a Zenoh callback."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.last: dict[str, list[tuple[float, Diag]]] = {}
        self.dec = msgspec.json.Decoder(Diag)

    def on_sample(self, smp: zenoh.Sample) -> None:
        d = self.dec.decode(smp.payload.to_bytes())
        with self.lock:
            self.last[d.service] = [*self.last.get(d.service, [])[-1:], (time.monotonic(), d)]

    def snapshot(self) -> dict[str, Diag]:
        with self.lock:
            return {n: v[-1][1] for n, v in self.last.items()}

    def sim_ticks(self) -> float:
        d = self.snapshot().get("sim")
        return d.counters.get("ticks", 0) if d else 0

    def frozen_since(self, t0: float) -> dict[str, Diag] | None:
        """Every service's newest diag once each has sent two after `t0` with the same counts (the recorder's
        flushes may lag: not compared), else None."""
        with self.lock:
            last = dict(self.last)
        if any(len(v) < 2 or v[0][0] < t0 for v in last.values()):
            return None
        if any((v[0][1].received, v[0][1].published) != (v[1][1].received, v[1][1].published)
               for n, v in last.items() if n != "recorder"):
            return None
        return {n: v[-1][1] for n, v in last.items()}


def _until(what: str, cond, timeout_s: float):
    deadline = time.monotonic() + timeout_s
    while (got := cond()) is None or got is False:
        if time.monotonic() > deadline:
            raise RuntimeError(f"{what} within {timeout_s:.0f} s")
        time.sleep(0.05)
    return got


def count_ends(graph: str | None = None, overrides: dict | None = None, ticks: int = 2000,
               recorder: bool = True, timeout_s: float = 300.0) -> Ends:
    """Run the graph in lockstep for about `ticks` ticks (then paused) and count its message ends."""
    from locoman.schemas.config import merge
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    tmp = tempfile.mkdtemp(prefix="locoman-ends-")
    ov = merge({"router": {"listen": [ep]}, "zenoh": {"connect": [ep]}, "clock": "lockstep",
                "sim": {"paused": True}, "recorder": {"out": str(Path(tmp) / "ends.mcap")}, "ingest": {"udp_port": 0},
                "launch": {"recorder": {"enabled": recorder}, "panel": {"enabled": False}}}, overrides or {})
    newest = _Newest()
    with HeadlessGraph(graph, ov, out=io.StringIO(), supervise=False) as hg:
        sub = hg.session.declare_subscriber(hg.keys.key(DIAG), newest.on_sample)
        # every service is up and met (the launcher waited for each one's token) before the first tick: all
        # count from 0
        hg.go()
        _until(f"the sim did not reach {ticks} ticks", lambda: newest.sim_ticks() >= ticks, timeout_s)
        hg.client.pause()
        t_pause = time.monotonic()
        # every service's counters frozen: two diags of each after the pause that agree with each other
        final = _until("the counters did not stop after the pause", lambda: newest.frozen_since(t_pause), 30.0)
        sub.undeclare()
        return ends_from_diags(final)


def run(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="locoman bench ends", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ticks", type=int, default=2000, help="lockstep ticks to count over")
    ap.add_argument("--no-recorder", action="store_true", help="without the recorder")
    ap.add_argument("--graph", default=None)
    ap.add_argument("--set", action="append", default=[])
    a = ap.parse_args(argv)
    e = count_ends(a.graph, parse_sets(a.set), a.ticks, recorder=not a.no_recorder)
    print(f"locoman bench ends: message ends per tick, lockstep, recorder {'off' if a.no_recorder else 'on'}")
    for line in e.lines():
        print(line)
    return 0
