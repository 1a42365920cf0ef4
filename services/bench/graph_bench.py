"""`locoman bench graph`: the whole graph in real-time mode at 1 kHz, measured while it runs.

It reports each criterion of a held rate (`locoman.shell.rate`: late ticks < 0.5 %, every command stream reaching
the sim on >= 99 % of ticks, e2e p99 <= 2 periods + 2 ms, the operator's input never stale at the arm or base) and
the verdict, held or not held. `--find-rate` runs the graph at several rates (a fresh graph each) and prints the
highest that holds.

Prints the achieved state rate, the share of late ticks (started > 1 ms past schedule), the end-to-end
latency from an operator force publish to the command applied in the sim (p50, p99, max of all the window's
samples, from the diags' histograms: `merge_latency`; and the worst second's p99), the latency of each edge
(publish -> callback, CLOCK_MONOTONIC, same host), and, in the same run, just after the window with the graph
still running (`--bare-beside`: during it), the latency of one bare Zenoh hop between two plain Python
processes, with the ratio.

Watching the panel: `--panel --viewers N` connects N remote viewers (websocket clients that take the panel's
whole stream as a browser on the operator's machine does, drawing nothing: what the graph's machine pays for
remote browsers); `--panel --browsers N` opens N headless Chromium pages on this machine (Debian's
/usr/bin/chromium through Playwright, a dev dependency; software WebGL, SCHED_IDLE by default). `--compare`
measures unwatched and watched windows in turn in one graph run and prints them side by side, each change
beside the noise (the spread among like windows). `--foxglove-clients N` runs the `foxglove` service and
connects N Foxglove WebSocket clients to it (subscribed to its scene topics, taking every message), with
`--compare` likewise.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from typing import NamedTuple

import msgspec
import numpy as np
import zenoh

from locoman.graph_client import HeadlessGraph
from locoman.launch import parse_sets
from locoman.schemas.config import IngestConfig
from locoman.schemas.graph import LOCKSTEP_PARTICIPANTS, tick_edges
from locoman.schemas.messages import Diag, merge_latency
from locoman.shell.rate import (
    CATCHUP_PERIODS,
    CMD_PCT_MIN,
    LATE_PCT_MAX,
    RateWindow,
    about,
    late_pct,
    rate_text,
    rate_window,
    runnable,
)
from locoman.shell.sched import sched_idle
from locoman.shell.session import free_port

# The control loop's edges (schemas/graph.py) of the arm the default operator drives: (service, input stream, label)
EDGES = [(e.dst, e.stream, e.label) for e in tick_edges(arms=tuple(IngestConfig().arms))]
BARE_AFTER_S = 10.0  # [s] the bare pair's run after the measured window, beside the graph still running

BARE = r'''
import sys, time, zenoh, json
role, ep, n, size, prio = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5])
if prio:  # the graph's control path's scheduling (before the session, whose threads inherit it); refused: normal
    import os
    try: os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
    except PermissionError: pass
c = zenoh.Config(); c.insert_json5("scouting/multicast/enabled", "false")
c.insert_json5("listen/endpoints" if role == "sub" else "connect/endpoints", json.dumps([ep]))
s = zenoh.open(c)
if role == "sub":
    lat = []
    def cb(smp):
        lat.append(time.monotonic_ns() - int.from_bytes(smp.payload.to_bytes()[:8], "little"))
    sub = s.declare_subscriber("bare/hop", cb)
    print("ready", flush=True)
    c0 = time.process_time()
    sys.stdin.readline()
    print(json.dumps({"lat": lat, "cpu_s": time.process_time() - c0}), flush=True)
    import os; os._exit(0)
else:
    p = s.declare_publisher("bare/hop", congestion_control=zenoh.CongestionControl.BLOCK, express=True,
                            priority=zenoh.Priority.REAL_TIME)
    time.sleep(1.0)
    from locoman.shell.rate import pace  # the sim's real-time schedule: its late ticks, counted as the sim does
    pad = b"x" * (size - 8); t = time.perf_counter(); c0 = time.process_time(); late = missed = 0
    for i in range(n):
        pc = pace(t, time.perf_counter(), 0.001)
        late += pc.late; missed += pc.missed; t = pc.t_next
        p.put(time.monotonic_ns().to_bytes(8, "little") + pad)
        d = t - time.perf_counter()
        if d > 0: time.sleep(d)
    print(json.dumps({"cpu_s": time.process_time() - c0, "late": late, "missed": missed}), flush=True)
    import os; os._exit(0)
'''


class BareHop(NamedTuple):
    """The bare Zenoh pair's figures (`bare_hop`)."""

    lat_us: np.ndarray  # one-way latency per message [us]
    pub_us: float  # CPU per message of the publisher, its 1 kHz loop included [us]
    sub_us: float  # CPU per message of the subscriber [us]
    late_pct: float  # the publisher's 1 kHz loop: its late ticks by the sim's schedule and definition [%]


def bare_hop(n: int, size: int = 1200, rt_priority: int = 0) -> BareHop:
    """One bare Zenoh hop between two plain Python processes at 1 kHz. The publisher keeps the real-time sim's
    schedule (`pace`) and counts its late ticks as the sim does: the share of a loop with nothing in it that this
    machine started late in the same run, beside the graph's. rt_priority: both processes SCHED_FIFO at it (the
    graph's control path's, so the pair competes for the cores as the graph's hops do)."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    argv = [str(n), str(size), str(rt_priority)]
    sub = subprocess.Popen([sys.executable, "-c", BARE, "sub", ep, *argv], stdin=subprocess.PIPE,
                           stdout=subprocess.PIPE, text=True)
    assert sub.stdout.readline().strip() == "ready"
    pub = subprocess.run([sys.executable, "-c", BARE, "pub", ep, *argv], check=True,
                         capture_output=True, text=True)
    out, _ = sub.communicate("done\n", timeout=30)
    r = msgspec.json.decode(out.strip().splitlines()[-1])
    lat = np.array(r["lat"], dtype=float) / 1e3
    pr = msgspec.json.decode(pub.stdout.strip().splitlines()[-1])
    sub_us = r["cpu_s"] * 1e6 / max(len(lat), 1)
    return BareHop(lat[100:] if len(lat) > 200 else lat, pr["cpu_s"] * 1e6 / n, sub_us,
                   late_pct(n, pr["late"], pr["missed"]))


CHROMIUM = "/usr/bin/chromium"  # Debian's (deploy/setup.sh installs it); the panel's browser tests use it too
CHROMIUM_ARGS = ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
BROWSER_SCHED = ("idle", "normal")


def _proc_table() -> tuple[dict[int, list[str]], dict[int, list[int]]]:
    """Linux /proc now: pid -> the fields of /proc/<pid>/stat after the command name, and pid -> its children."""
    stat: dict[int, list[str]] = {}
    kids: dict[int, list[int]] = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as f:
                    st = f.read().rsplit(")", 1)[1].split()
            except (OSError, IndexError):
                continue
            stat[int(d)] = st
            kids.setdefault(int(st[1]), []).append(int(d))
    return stat, kids


def _children(pid: int) -> list[int]:
    return _proc_table()[1].get(pid, [])


def _proc_cpu_s(pids: list[int]) -> float:
    """CPU time [s] (user + system) used so far by these processes and all their descendants (Linux /proc)."""
    tck = os.sysconf("SC_CLK_TCK")
    stat, kids = _proc_table()
    tot, todo, seen = 0.0, list(pids), set()
    while todo:
        p = todo.pop()
        if p in seen or p not in stat:
            continue
        seen.add(p)
        tot += (int(stat[p][11]) + int(stat[p][12])) / tck  # utime, stime
        todo += kids.get(p, [])
    return tot


class Browsers:
    """N headless Chromium pages on the panel URL, each in its own browser process (Playwright's sync API in
    a thread of its own); `cpu_s()` is what the browsers and Playwright's driver have used so far."""

    def __init__(self, url: str, n: int, timeout_s: float = 180.0, sched: str = "normal") -> None:
        if sched not in BROWSER_SCHED:
            raise ValueError(f"sched {sched!r}: one of {', '.join(BROWSER_SCHED)}")
        self.url, self.n, self.timeout_s, self.sched = url, n, timeout_s, sched
        self.ready = threading.Event()
        self.done = threading.Event()
        self.error: BaseException | None = None
        self.pids: list[int] = []
        self._th = threading.Thread(target=self._run, name="bench-browsers", daemon=True)

    def __enter__(self) -> Browsers:
        self._th.start()
        if not self.ready.wait(self.timeout_s + 30) or self.error is not None:
            raise RuntimeError(f"the browsers did not load {self.url}: {self.error}")
        return self

    def __exit__(self, *exc) -> None:
        self.done.set()
        self._th.join(30)

    def _run(self) -> None:
        from playwright.sync_api import sync_playwright
        me = os.getpid()
        before = set(_children(me))  # the graph's services
        if self.sched == "idle":  # Playwright's driver and the browsers started from this thread inherit it
            sched_idle()  # not a nice value: Chromium sets its own (-8 for its GPU and renderer threads)
        try:
            with sync_playwright() as pw:
                bs = [pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
                      for _ in range(self.n)]
                # Playwright's driver (node) is a new child of this process; the browsers are its children
                self.pids = [p for p in _children(me) if p not in before]
                pages = []
                for b in bs:
                    pg = b.new_page(viewport={"width": 960, "height": 600})
                    pg.set_default_timeout(self.timeout_s * 1000)
                    pg.goto(self.url)
                    pages.append(pg)
                for pg in pages:  # the GUI is up: the page has its websocket and the scene
                    pg.get_by_role("button", name="E-STOP", exact=True).wait_for()
                self.ready.set()
                self.done.wait()
                for b in bs:
                    b.close()
        except BaseException as e:  # reported by __enter__
            self.error = e
            self.ready.set()

    def cpu_s(self) -> float:
        return _proc_cpu_s(self.pids)


class Viewers:
    """N remote viewers of the panel: websocket clients that take the panel's whole stream as a browser does
    (viser's protocol, `viser-v<version>`) but draw nothing, so the graph's machine pays what it pays for
    browsers on the operator's machine. In one asyncio thread of this process, SCHED_IDLE unless `idle` is
    False (they stand for another machine); `received()` is (messages, bytes) per viewer, `cpu_s()` the
    thread's CPU time."""

    def __init__(self, url: str, n: int, timeout_s: float = 60.0, idle: bool = True) -> None:
        self.url = url.replace("http://", "ws://", 1)
        self.n, self.timeout_s, self.idle = n, timeout_s, idle
        self.ready = threading.Event()
        self.error: BaseException | None = None
        self._rx = [[0, 0] for _ in range(n)]
        self._loop = None
        self._stop = None
        self._clock: int | None = None
        self._th = threading.Thread(target=self._run, name="bench-viewers", daemon=True)

    def __enter__(self) -> Viewers:
        self._th.start()
        if not self.ready.wait(self.timeout_s) or self.error is not None:
            raise RuntimeError(f"the viewers did not connect to {self.url}: {self.error}")
        return self

    def __exit__(self, *exc) -> None:
        if self._loop is not None:
            self._loop.call_soon_threadsafe(self._stop.set)
        self._th.join(30)

    def _run(self) -> None:
        import asyncio
        if self.idle:
            sched_idle()
        self._clock = time.pthread_getcpuclockid(threading.get_ident())
        try:
            asyncio.run(self._main())
        except BaseException as e:  # reported by __enter__
            self.error = e
            self.ready.set()

    async def _main(self) -> None:
        import asyncio

        import viser
        import websockets
        from viser import _messages
        self._loop, self._stop = asyncio.get_running_loop(), asyncio.Event()
        conns = [await websockets.connect(self.url, subprotocols=[f"viser-v{viser.__version__}"], max_size=None)
                 for _ in range(self.n)]
        # A browser counts as connected (and is streamed the scene) once it has sent its camera.
        cam = _messages.ViewerCameraMessage(wxyz=(1.0, 0.0, 0.0, 0.0), position=(0.0, -2.0, 1.5), fov=1.0,
                                            near=0.01, far=100.0, image_height=600, image_width=960,
                                            look_at=(0.5, 0.0, 1.0), up_direction=(0.0, 0.0, 1.0))
        for ws in conns:
            await ws.send(msgspec.msgpack.encode(cam.as_serializable_dict([])))
        first = [asyncio.Event() for _ in conns]

        async def drain(i: int, ws) -> None:
            async for m in ws:
                self._rx[i][0] += 1
                self._rx[i][1] += len(m)
                first[i].set()

        tasks = [asyncio.create_task(drain(i, ws)) for i, ws in enumerate(conns)]
        await asyncio.wait_for(asyncio.gather(*(f.wait() for f in first)), self.timeout_s)
        self.ready.set()
        await self._stop.wait()
        for ws in conns:
            await ws.close()
        await asyncio.gather(*tasks, return_exceptions=True)

    def received(self) -> list[tuple[int, int]]:
        return [(m, b) for m, b in self._rx]

    def cpu_s(self) -> float:
        return time.clock_gettime(self._clock) if self._clock is not None else 0.0


class FoxgloveClients:
    """N Foxglove apps connected to the `foxglove` service: WebSocket clients (`locoman.foxglove_view.ws_client`)
    subscribed to its scene topics, taking every message and decoding none. One thread each, SCHED_IDLE (they
    stand for the operator's machine); `received()` and `cpu_s()` as `Viewers`."""

    def __init__(self, url: str, n: int, timeout_s: float = 60.0) -> None:
        from locoman.foxglove_view.entities import SCHEMA_OF
        self.url, self.n, self.timeout_s, self.topics = url, n, timeout_s, tuple(SCHEMA_OF)
        self._rx = [[0, 0] for _ in range(n)]
        self._clocks: list[int] = []
        self._stop = threading.Event()
        self._ready = threading.Semaphore(0)
        self.error: BaseException | None = None
        self._th = [threading.Thread(target=self._run, args=(i,), name=f"bench-foxglove-{i}", daemon=True)
                    for i in range(n)]

    def __enter__(self) -> FoxgloveClients:
        for t in self._th:
            t.start()
        deadline = time.monotonic() + self.timeout_s
        for _ in self._th:
            if not self._ready.acquire(timeout=max(deadline - time.monotonic(), 0.0)) or self.error is not None:
                raise RuntimeError(f"the Foxglove clients did not connect to {self.url}: {self.error}")
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        for t in self._th:
            t.join(30)

    def _run(self, i: int) -> None:
        from locoman.foxglove_view.ws_client import FoxgloveClient
        sched_idle()
        self._clocks.append(time.pthread_getcpuclockid(threading.get_ident()))
        try:
            c = FoxgloveClient(self.url, self.timeout_s)
            c.wait_channels(self.topics, self.timeout_s)
            c.subscribe(self.topics)
            first = True
            while not self._stop.is_set():
                for _, _, data, _ in c.messages(0.5):
                    self._rx[i][0] += 1
                    self._rx[i][1] += len(data)
                    if first:
                        first = False
                        self._ready.release()
                    if self._stop.is_set():
                        break
            c.close()
        except BaseException as e:  # reported by __enter__
            self.error = e
            self._ready.release()

    def received(self) -> list[tuple[int, int]]:
        return [(m, b) for m, b in self._rx]

    def cpu_s(self) -> float:
        return sum(time.clock_gettime(c) for c in self._clocks)


def _pct(a) -> str:
    a = np.asarray(a, dtype=float)
    if a.size == 0:
        return "n/a"
    return f"p50 {np.percentile(a, 50):8.0f}  p99 {np.percentile(a, 99):8.0f}  max {a.max():8.0f} us"


def _window(diags: dict[str, list[Diag]], rate_hz: float = 0.0) -> RateWindow | None:
    """The sim's figures over the measured window (`rate_window` of its first and last diag), None without two sim
    diags or across a sim restart (the counters went back; or diags of another graph on its keys)."""
    sim = diags.get("sim", [])
    return rate_window(sim[0], sim[-1], rate_hz) if len(sim) >= 2 else None


class Latency(NamedTuple):
    """One latency over the measured window [us]: p50 and p99 of all its samples together (`merge_latency`), the
    largest, and the worst 1 s window's own p99 (the figure before session 20, a stricter one than the window's)."""

    p50: float
    p99: float
    max: float
    p99_worst_1s: float


def _latency(diags: dict[str, list[Diag]], service: str, stream: str) -> Latency | None:
    """The `Latency` of one latency a service reports, over its diags' windows (the bench's own graph: each window
    has its histogram)."""
    ws = [d.latency[stream] for d in diags.get(service, []) if stream in d.latency]
    if not ws:
        return None
    return Latency(merge_latency(ws, 0.50), merge_latency(ws, 0.99), float(max(w.max_us for w in ws)),
                   float(max(w.p99_us for w in ws)))


def _cpu(diags: dict[str, list[Diag]]) -> dict[str, float]:
    """Per service, its CPU [% of one core] (the median of its diags' cpu_pct)."""
    return {svc: float(np.median([d.counters.get("cpu_pct", np.nan) for d in ds])) for svc, ds in diags.items()}


def _figures(diags: dict[str, list[Diag]]) -> dict[str, float]:
    """The control-loop figures of one measured window: state rate [Hz], late ticks [%], e2e p50/p99 [ms], the
    controllers' input rate [Hz] (the arm's vtr, median), the panel's and the graph's CPU [% of a core]."""
    w = _window(diags)
    if w is None:
        return {}
    e2e = _latency(diags, "sim", "e2e")
    arm = [d.rates_hz.get("vtr", 0.0) for d in diags.get("arm", [])]
    cpu = _cpu(diags)
    nan = float("nan")
    return {"rate_hz": w.tick_hz, "late_pct": w.late_pct,
            "e2e_p50_ms": e2e.p50 / 1e3 if e2e else nan, "e2e_p99_ms": e2e.p99 / 1e3 if e2e else nan,
            "arm_hz": float(np.median(arm)) if arm else nan, "panel_cpu": cpu.get("panel", nan),
            "graph_cpu": sum(v for k, v in cpu.items() if k != "panel")}


FIGURES = (("rate_hz", "state rate [Hz]", "7.1f"), ("late_pct", "late ticks [%]", "7.2f"),
           ("e2e_p50_ms", "e2e p50 [ms]", "7.2f"), ("e2e_p99_ms", "e2e p99 [ms]", "7.1f"),
           ("arm_hz", "arm input [Hz]", "7.0f"), ("graph_cpu", "graph CPU [%]", "7.1f"),
           ("panel_cpu", "panel CPU [%]", "7.1f"))


def compare_table(windows: list[tuple[bool, dict[str, float]]]) -> list[str]:
    """Lines of the side-by-side comparison: one column per window (watched or not, in the order run), then per
    figure the change watched - unwatched (means) beside the noise, the spread between the unwatched windows
    and between the watched ones (the larger); `within noise` when the change is not larger than that."""
    head = "  ".join(f"{'watched' if w else 'unwatched':>9}" for w, _ in windows)
    lines = [f"    {'':<22}{head}   change    noise   verdict"]
    for key, label, fmt in FIGURES:
        vals = [f.get(key, float("nan")) for _, f in windows]
        on = [v for (w, _), v in zip(windows, vals, strict=True) if w]
        off = [v for (w, _), v in zip(windows, vals, strict=True) if not w]
        change = float(np.mean(on) - np.mean(off)) if on and off else float("nan")
        noise = max((max(g) - min(g) for g in (on, off) if len(g) > 1), default=float("nan"))
        verdict = ("" if key == "panel_cpu" or np.isnan(noise) else
                   "within noise" if abs(change) <= noise else "CHANGED")
        cells = "  ".join(f"{v:>9{fmt[1:]}}" for v in vals)
        lines.append(f"    {label:<22}{cells}  {change:+7.2f}  {noise:7.2f}   {verdict}")
    return lines


def run(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="locoman bench graph", description=__doc__)
    ap.add_argument("--duration", type=float, default=60.0, help="measured wall time [s] (per window with --compare)")
    ap.add_argument("--warmup", type=float, default=3.0, help="discarded wall time after start [s]")
    ap.add_argument("--graph", default=None)
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--recorder", action="store_true", help="also run the recorder")
    ap.add_argument("--panel", action="store_true", help="also run the panel")
    ap.add_argument("--viewers", type=int, default=0, metavar="N",
                    help="with --panel: N remote viewers (websocket clients taking the panel's whole stream, as "
                         "browsers on the operator's machine would) watch for the measured window")
    ap.add_argument("--foxglove-clients", type=int, default=0, metavar="N",
                    help="also run the foxglove service, and N Foxglove WebSocket clients (subscribed to its scene "
                         "topics, as Foxglove apps on the operator's machine would) watch for the measured window")
    ap.add_argument("--browsers", type=int, default=0, metavar="N",
                    help="with --panel: N headless Chromium pages on this machine watch for the measured window")
    ap.add_argument("--browser-sched", choices=BROWSER_SCHED, default="idle",
                    help="scheduling of the browsers: they stand for the remote operator's machine, so by default "
                         "they run SCHED_IDLE and take only CPU the graph leaves; normal makes them compete with it")
    ap.add_argument("--compare", action="store_true",
                    help="with --viewers or --browsers: windows of --duration in one graph run, unwatched and "
                         "watched in turn (--pairs), and a side-by-side table with each change beside the noise")
    ap.add_argument("--pairs", type=int, default=2, metavar="N",
                    help="with --compare: N pairs of windows (unwatched, watched); the noise is the spread among "
                         "like windows, so more pairs estimate it better")
    ap.add_argument("--find-rate", action="store_true",
                    help="find the highest control rate that holds (each criterion), one fresh graph per rate tried")
    ap.add_argument("--find-runs", type=int, default=5, metavar="N", help="with --find-rate: at most N runs")
    ap.add_argument("--bare-beside", action="store_true",
                    help="run the bare Zenoh pair during the measured window, as before session 20 (its two 1 kHz "
                         "processes at the control path's priority then load the graph measured, by about a sixth of "
                         "a core); by default it runs just after the window, the graph still running")
    args = ap.parse_args(argv)
    if args.pairs < 2:
        ap.error("--pairs must be >= 2 (the noise is the spread between like windows)")
    if args.browsers < 0 or args.viewers < 0 or args.foxglove_clients < 0:
        ap.error("--browsers, --viewers and --foxglove-clients must be >= 0")
    if (args.browsers or args.viewers) and not args.panel:
        ap.error("--browsers and --viewers need --panel")
    if args.compare and not (args.browsers or args.viewers or args.foxglove_clients):
        ap.error("--compare needs --viewers, --browsers or --foxglove-clients")
    if args.browsers:
        try:
            import playwright.sync_api  # noqa: F401
        except ImportError:
            print("locoman bench graph --browsers needs Playwright (a dev dependency): pip install -e '.[dev]' "
                  "(the browser is Debian's chromium at /usr/bin/chromium, no download)", file=sys.stderr)
            return 2
        if not os.access(CHROMIUM, os.X_OK):
            print(f"locoman bench graph --browsers needs Chromium at {CHROMIUM} (apt-get install chromium)",
                  file=sys.stderr)
            return 2
    if args.find_rate:
        return find_rate(args)
    return _once(args, parse_sets(args.set))[0]


def find_rate(args) -> int:
    """The highest control rate that holds: a run at the asked rate (`--set rate_hz`, else the graph's); while
    nothing holds, at the rate the failed run says this machine holds (at least 20 % lower); while everything
    holds, 1.5 times higher; then halfway between the highest held and the lowest failed, while runs are left
    (`--find-runs`). Every rate tried after the first is one the sim can run (`shell/rate.py` runnable: a period
    of whole model timesteps). Each run is a fresh graph, beside a bare Zenoh pair measured in the same run."""
    sets = parse_sets(args.set)
    from locoman.schemas.config import load_graph
    r = float(sets.get("rate_hz", load_graph(args.graph, sets).rate_hz))
    held: float | None = None
    failed: float | None = None
    tried: list[tuple[float, bool]] = []
    ts = 0.0  # the model's timestep [s], from the sim's diag

    def snap(hz: float) -> float:  # at or below hz, one the sim can run
        return runnable(hz, ts) if ts else float(about(hz))

    for _ in range(args.find_runs):
        print(f"--- locoman bench graph --find-rate: trying {rate_text(r)} Hz")
        rc, crit, got = _once(args, {**parse_sets(args.set), "rate_hz": r})
        holds, ts = got if got is not None else (None, ts)
        ok = rc == 0 and crit is not None and all(c.ok for c in crit)
        tried.append((r, ok))
        if ok:
            held = r if held is None else max(held, r)
        else:
            failed = r if failed is None else min(failed, r)
        if held is not None and failed is not None:
            nxt = snap((held + failed) / 2)
            if failed - held <= max(0.05 * held, 10) or nxt in (held, failed):
                break
        elif held is not None:  # everything tried holds: higher (the next one the sim can run, at least)
            nxt = min(snap(r * 1.5), 10000.0)
            if nxt <= r and ts:
                nxt = 1.0 / (max(round(1.0 / (r * ts)) - 1, 1) * ts)
            if nxt <= r:
                break
        else:  # nothing held yet: go to what the machine said it holds (and at least 20 % lower)
            nxt = snap(min(holds or r * 0.5, r * 0.8))
        r = nxt
    print("locoman bench graph --find-rate: " + ", ".join(f"{rate_text(x)} Hz {'held' if ok else 'not held'}"
                                                           for x, ok in tried))
    if held is None:
        print(f"  no rate tried holds (the lowest tried: {rate_text(min(x for x, _ in tried))} Hz)")
        return 1
    print(f"  the highest rate that holds: {rate_text(held)} Hz"
          + (f" (not held: {rate_text(failed)} Hz)" if failed is not None else ""))
    return 0


@dataclass(frozen=True)
class Criterion:
    name: str
    ok: bool
    figure: str


def criteria(diags: dict[str, list[Diag]], rate_hz: float) -> list[Criterion]:
    """The issue's criteria of a held rate over the measured window: late ticks < 0.5 %, every command stream on
    >= 99 % of ticks at the sim, e2e p99 <= 2 periods + 2 ms, and the operator's input never stale at the arm or
    the base (their `operator_stale` counters do not move)."""
    w = _window(diags, rate_hz)
    out = []
    if w is None:
        return [Criterion("the sim's window", False, "no usable sim diag")]
    out.append(Criterion(f"late ticks < {LATE_PCT_MAX} %", w.late_pct < LATE_PCT_MAX, f"{w.late_pct:.2f} %"))
    pct = w.cmd_pct
    out.append(Criterion(f"every command stream on >= {CMD_PCT_MIN:.0f} % of ticks",
                         bool(pct) and min(pct.values()) >= CMD_PCT_MIN,
                         ", ".join(f"{s} {v:.1f} %" for s, v in sorted(pct.items())) or "no commands"))
    e2e = _latency(diags, "sim", "e2e")
    lim = 2e3 / rate_hz + 2.0
    out.append(Criterion(f"e2e p99 <= 2 periods + 2 ms ({lim:.1f} ms)", e2e is not None and e2e.p99 / 1e3 <= lim,
                         f"{e2e.p99 / 1e3:.1f} ms (worst 1 s: {e2e.p99_worst_1s / 1e3:.1f})" if e2e
                         else "no e2e samples"))
    stale = {svc: ds[-1].counters.get("operator_stale", 0) - ds[0].counters.get("operator_stale", 0)
             for svc, ds in diags.items() if svc in LOCKSTEP_PARTICIPANTS and ds}
    out.append(Criterion("operator input never stale", bool(stale) and not any(stale.values()),
                         ", ".join(f"{s} {v:.0f} stale ticks" for s, v in sorted(stale.items())) or "no arm/base"))
    return out


def _sched_text(diags: dict[str, list[Diag]]) -> str:
    """Each service's scheduling by its last diag (`Service.rt_priority`): SCHED_FIFO and its priority, or normal."""
    def one(name: str, d: Diag) -> str:
        prio, normal = d.counters.get("rt_priority", 0), d.counters.get("rt_threads_normal", 0)
        return f"{name} FIFO {prio:.0f}" + (f" ({normal:.0f} threads not)" if normal else "") if prio else \
            f"{name} normal"
    return ", ".join(one(n, ds[-1]) for n, ds in sorted(diags.items()) if ds)


def _once(args, ov: dict) -> tuple[int, list[Criterion] | None, tuple[float, float] | None]:
    """One graph run as the arguments say: prints its figures and the criteria; (exit code, the criteria, and (the
    rate this machine holds by the sim's figures [Hz], the model's timestep [s]) or None)."""
    ov.setdefault("launch", {})
    ov["launch"].setdefault("recorder", {"enabled": args.recorder})
    ov["launch"].setdefault("panel", {"enabled": args.panel})
    ov.setdefault("panel", {}).setdefault("port", free_port())  # not 8080: a bench must not need it free
    if args.foxglove_clients:
        ov["launch"].setdefault("foxglove", {"enabled": True})
        ov.setdefault("foxglove", {}).setdefault("port", free_port())  # not 8765, likewise
    ov["clock"] = "realtime"
    import io
    log = io.StringIO()
    hg = HeadlessGraph(args.graph, ov, out=log, supervise=False)
    la, keys = hg.launcher, hg.keys
    diags: dict[str, list[Diag]] = {}
    lock = threading.Lock()
    frozen = threading.Event()
    dec = msgspec.json.Decoder(Diag)
    windows: list[tuple[bool, dict[str, float]]] = []
    br_pct = vw_pct = fx_pct = 0.0
    vw_rx = fx_rx = ""
    try:
        s = hg.start().session

        def on_diag(smp: zenoh.Sample) -> None:
            d = dec.decode(smp.payload.to_bytes())
            if frozen.is_set():
                return
            with lock:
                diags.setdefault(d.service, []).append(d)

        sub = s.declare_subscriber(f"{keys.prefix}/diag/*", on_diag)
        url = f"http://127.0.0.1:{la.graph.panel.port}/"
        plan = ([False, True] * args.pairs if args.compare else
                [bool(args.browsers or args.viewers or args.foxglove_clients)])
        # the bare hop runs beside the graph after its last window (the one reported in full), or during it
        hop: list[tuple] = []
        prio = la.graph.rt_priority if la.graph.clock == "realtime" else 0  # the control path's (Service.rt_priority)
        n_hop = int(min(args.duration, 20 if args.bare_beside else BARE_AFTER_S) * 1000)
        th = threading.Thread(target=lambda: hop.append(bare_hop(n_hop, rt_priority=prio)), daemon=True)
        for k, watched in enumerate(plan):
            last = k == len(plan) - 1
            with contextlib.ExitStack() as stack:
                br = vw = fx = None
                if watched and args.browsers:
                    br = stack.enter_context(Browsers(url, args.browsers, sched=args.browser_sched))
                if watched and args.viewers:
                    vw = stack.enter_context(Viewers(url, args.viewers))
                if watched and args.foxglove_clients:
                    fx = stack.enter_context(FoxgloveClients(f"ws://127.0.0.1:{la.graph.foxglove.port}",
                                                             args.foxglove_clients))
                time.sleep(args.warmup)
                with lock:
                    diags.clear()
                frozen.clear()
                t0 = time.monotonic()
                br_c0 = br.cpu_s() if br else 0.0
                vw_c0 = vw.cpu_s() if vw else 0.0
                vw_n0 = vw.received() if vw else []
                fx_c0, fx_n0 = (fx.cpu_s(), fx.received()) if fx else (0.0, [])
                if last and args.bare_beside:
                    th.start()
                time.sleep(args.duration)
                wall = time.monotonic() - t0
                frozen.set()  # the measured window only: not the diags sent while the watchers leave
                if last and not args.bare_beside:
                    th.start()
                if br:
                    br_pct = 100 * (br.cpu_s() - br_c0) / wall
                if vw:
                    vw_pct = 100 * (vw.cpu_s() - vw_c0) / wall
                    vw_rx = ", ".join(f"{(b1 - b0) / wall / 1e3:.0f} kB/s in {(m1 - m0) / wall:.0f} msg/s"
                                      for (m0, b0), (m1, b1) in zip(vw_n0, vw.received(), strict=True))
                if fx:
                    fx_pct = 100 * (fx.cpu_s() - fx_c0) / wall
                    fx_rx = ", ".join(f"{(b1 - b0) / wall / 1e3:.0f} kB/s in {(m1 - m0) / wall:.0f} msg/s"
                                      for (m0, b0), (m1, b1) in zip(fx_n0, fx.received(), strict=True))
                if last:
                    th.join(60)
            with lock:
                windows.append((watched, _figures(diags)))
        sub.undeclare()
    except BaseException:
        print(log.getvalue(), file=sys.stderr)  # what the launcher said: which service failed, and why
        raise
    finally:
        hg.close()
    rw = _window(diags, la.graph.rate_hz)
    if rw is None:
        print(log.getvalue())
        print("no usable diag from the sim in the window: the graph did not run, or its sim restarted")
        return 1, None, None
    print(f"locoman bench graph: {args.duration:.0f} s real time at {la.graph.rate_hz:.0f} Hz "
          f"(recorder {'on' if args.recorder else 'off'}, panel {'on' if args.panel else 'off'}, "
          f"viewers {args.viewers}, browsers {args.browsers}, foxglove clients {args.foxglove_clients}), "
          f"wall {wall:.1f} s"
          f"{' (the last of the compared windows)' if args.compare else ''}")
    print(f"  state rate        {rw.tick_hz:8.1f} Hz   (target {la.graph.rate_hz:.0f})")
    print(f"  scheduling        {_sched_text(diags)}")
    print(f"  late ticks        {rw.late_pct:8.2f} %    ({rw.late + rw.missed:.0f} of {rw.ticks + rw.missed:.0f}; "
          f"late = > 1 ms past schedule, or one of the {rw.missed:.0f} a stall left out)")
    print(f"  stalls            {rw.stalls:8.0f}      (the schedule started over, more than {CATCHUP_PERIODS} periods "
          f"behind; the furthest since start {diags['sim'][-1].counters.get('stall_max_ms', 0):.0f} ms)")
    e2e = _latency(diags, "sim", "e2e")
    if e2e:
        print(f"  end-to-end        p50 {e2e.p50:8.0f}  p99 {e2e.p99:8.0f}  max {e2e.max:8.0f} us   "
              f"(operator force publish -> command applied in the sim; over the window, its worst 1 s p99 "
              f"{e2e.p99_worst_1s:.0f} us)")
    crit = criteria(diags, la.graph.rate_hz)
    verdict = "held" if all(c.ok for c in crit) else "NOT held"
    print(f"  the rate {la.graph.rate_hz:g} Hz is {verdict}"
          + f" (this machine holds about {rw.holds_hz:.4g} Hz by the sim's figures):")
    for c in crit:
        print(f"    [{'ok' if c.ok else 'NO'}] {c.name:<46} {c.figure}")
    nan = float("nan")
    hop_a, pub_us, sub_us, hop_late = hop[0] if hop else BareHop(np.array([]), nan, nan, nan)
    hop50 = float(np.percentile(hop_a, 50)) if hop_a.size else nan
    print(f"  bare zenoh hop    {_pct(hop_a)}   (two plain Python processes, 1 kHz, same run, "
          f"{f'SCHED_FIFO {prio}' if prio else 'normal scheduling'} as the control path, "
          f"{'during the window' if args.bare_beside else 'just after the window, beside the graph'})")
    print(f"  bare hop CPU      {pub_us:8.0f} us per message sent (1 kHz loop included), {sub_us:.0f} us per "
          "message received")
    print(f"  bare 1 kHz loop   {hop_late:8.2f} %    late ticks of the bare pair's publisher (a loop with next to "
          "nothing in it, on the sim's schedule and priority, beside the graph: what this machine gave a trivial "
          "loop in the same run)")
    print("  edges (publish -> subscriber callback; p50, p99 and max over the window, p99 of its worst 1 s):")
    for svc, stream, label in EDGES:
        a = _latency(diags, svc, stream)
        if a:
            print(f"    {label:<42} p50 {a.p50:7.0f}  p99 {a.p99:8.0f}  max {a.max:8.0f}  worst 1 s p99 "
                  f"{a.p99_worst_1s:8.0f} us   p50/bare {a.p50 / hop50:5.2f}x")
    print("  service rates (Hz, median over windows) and rejects:")
    for svc, ds in sorted(diags.items()):
        rates = {k: float(np.median([d.rates_hz.get(k, 0) for d in ds])) for k in ds[-1].rates_hz}
        rej = sum(ds[-1].rejected.values())
        busy = {k: round(v) for k, v in rates.items() if v > 0.5}
        print(f"    {svc:<10} {busy}  rejected={rej}")
    # where the time goes: each service's CPU (diag cpu_pct, median) beside what its messages alone cost at
    # the bare hop's price (its publications and deliveries per second)
    cpu = _cpu(diags)
    pubs = {svc: sum(ds[-1].published.values()) - sum(ds[0].published.get(k, 0) for k in ds[-1].published)
            for svc, ds in diags.items()}
    pubs = {svc: n / max((diags[svc][-1].t_pub_ns - diags[svc][0].t_pub_ns) / 1e9, 1e-9) for svc, n in pubs.items()}
    subs = {svc: sum(float(np.median([d.rates_hz.get(k, 0) for d in ds])) for k in ds[-1].rates_hz)
            for svc, ds in diags.items()}
    print(f"  CPU per service (% of one core; machine has {os.cpu_count()} cores), and the share its messages "
          "would take at the bare hop's CPU price:")
    for svc in sorted(cpu, key=lambda x: -cpu[x]):
        msg = (pubs[svc] * pub_us + subs[svc] * sub_us) / 1e4
        print(f"    {svc:<10} {cpu[svc]:6.1f} %   messages {pubs[svc]:6.0f}/s out, {subs[svc]:6.0f}/s in "
              f"~ {msg:5.1f} %")
    tot, tot_msg = sum(cpu.values()), sum((pubs[x] * pub_us + subs[x] * sub_us) / 1e4 for x in cpu)
    print(f"    {'total':<10} {tot:6.1f} %   messages ~ {tot_msg:5.1f} %   ({tot / os.cpu_count():.0f} % of the "
          "machine)")
    if args.recorder:
        rd = diags.get("recorder", [])
        if rd:
            c0, c = rd[0].counters, rd[-1].counters
            print(f"  recorder          {c.get('recorded', 0) - c0.get('recorded', 0):.0f} messages written in the "
                  f"window, {c.get('gaps', 0) - c0.get('gaps', 0):.0f} lost (gaps by seq); its queue "
                  f"{c.get('queue', 0):.0f} at the end, peak {c.get('queue_peak', 0):.0f} (received, not yet "
                  "written: behind the graph by that many)")
        else:
            print("  recorder          no diag from the recorder")
    if args.panel:
        pd = diags.get("panel", [])
        if pd:
            c = pd[-1].counters
            print(f"  panel             {cpu.get('panel', float('nan')):6.1f} % CPU, {c.get('clients', 0):.0f} "
                  f"client(s), render p50 {c.get('render_ms_p50', float('nan')):.2f} ms "
                  f"(max {c.get('render_ms_max', float('nan')):.1f} ms), pose updates {c.get('pose_updates', 0):.0f}")
        else:
            print("  panel             no diag from the panel")
    if args.viewers:
        print(f"  viewers           {vw_pct:6.1f} % CPU (of one core, not in the total above) for {args.viewers} "
              f"websocket client(s); each received {vw_rx}")
    if args.foxglove_clients:
        fd = diags.get("foxglove", [])
        frames = fd[-1].counters.get("frames", float("nan")) if fd else float("nan")
        print(f"  foxglove          {cpu.get('foxglove', float('nan')):6.1f} % CPU (service), {frames:.0f} frames "
              f"sent; clients {fx_pct:.1f} % CPU (of one core, not in the total above) for "
              f"{args.foxglove_clients} client(s); each received {fx_rx}")
    if args.browsers:
        print(f"  browsers          {br_pct:6.1f} % CPU (of one core) for {args.browsers} headless Chromium "
              f"page(s) and Playwright's driver ({args.browser_sched} scheduling), not in the total above "
              f"(load {os.getloadavg()[0]:.1f})")
    if args.compare:
        who = " and ".join(x for x in (f"{args.viewers} viewer(s)" if args.viewers else "",
                                       f"{args.browsers} browser(s)" if args.browsers else "",
                                       f"{args.foxglove_clients} Foxglove client(s)" if args.foxglove_clients
                                       else "") if x)
        print(f"  side by side, one graph run, {len(windows)} windows of {args.duration:.0f} s (watched = {who}):")
        for line in compare_table(windows):
            print(line)
    return 0, crit, (rw.holds_hz, rw.timestep_s) if rw else None
