"""`locoman bench record`: how fast the recorder takes messages off Zenoh with zero gaps, beside the raw
mcap writer on the same messages, and how fast a recording reads back and replays.

In one run, on one machine:

1. ``raw mcap Writer``: `mcap.writer.Writer` (zstd, 1 MiB chunks) writing the pre-encoded messages, and the
   recorder's `McapWriter` (the same file format, a lean message path) on the same messages;
2. ``recorder core``: `SessionWriter` (decode + validate + seq gap count + write) on the same messages;
3. ``recorder ingest``: a real `locoman record` process records a synthetic publisher process that sends
   ``--messages`` JointState-like messages (``--joints`` joints) on `state/joints` with BLOCK congestion
   control, as fast as it can (or at ``--rate`` msg/s). Ingest rate = messages / (last - first log time);
   the recorder's own gap count (from the file) must be 0 and every message must be in the file;
4. ``replay read``: the recording read back (log-time order), and replayed onto Zenoh with no pacing.

Each row: the wall-clock rate, the CPU time per message of the process doing the work (the recorder's
own process, all its threads, for the ingest row), the rate one core would sustain at that cost, and that
rate over the raw writer's. The CPU columns hold still on a shared machine where the wall rates swing with
the other processes' load. Exit code 1 if a message was lost. Target: >= 30 000 msg/s recorder ingest with
zero gaps (`--batch`: the publisher lets Zenoh batch, so it can send faster than with express).
"""

from __future__ import annotations

import argparse
import io
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import msgspec

from locoman.schemas.keys import Stream
from locoman.shell.session import free_port

TARGET = 30_000.0  # [msg/s] recorder ingest with zero gaps
ROBOT = "bench"


def _payload(seq: int, names: list[str]) -> bytes:
    from locoman.schemas.messages import JointState, encode

    n = len(names)
    x = (seq % 1000) * 1e-3
    return encode(JointState(stamp_ns=seq * 1_000_000, seq=seq, t_pub_ns=time.monotonic_ns(), names=names,
                             q=[x + 0.01 * i for i in range(n)], dq=[0.1 * x] * n, pelvis_pos=[x, 0.0, 0.9],
                             pelvis_quat=[1.0, 0.0, 0.0, 0.0], pelvis_lin_vel=[0.0] * 3, pelvis_ang_vel=[0.0] * 3,
                             applied_arm_seq={"left": seq, "right": seq}, applied_base_seq=seq))


def _names(n: int) -> list[str]:
    return [f"j_bench_{i}" for i in range(n)]


# ---- 1-2: in-process writers ----------------------------------------------------------------------------
class Rate:
    """A measured rate: messages, wall time [s], CPU time [s] of the process doing the work."""

    def __init__(self, n: int, wall: float, cpu: float) -> None:
        self.n, self.wall, self.cpu = n, wall, cpu

    @property
    def per_s(self) -> float:
        return self.n / self.wall if self.wall > 0 else math.nan

    @property
    def cpu_us(self) -> float:
        return self.cpu / self.n * 1e6 if self.n else math.nan

    @property
    def per_core(self) -> float:
        """msg/s one core would do at this CPU cost (robust to other processes on the machine)."""
        return 1e6 / self.cpu_us if self.cpu > 0 else math.nan


def _timed(fn, n: int) -> Rate:
    w, c = time.perf_counter(), time.process_time()
    fn()
    return Rate(n, time.perf_counter() - w, time.process_time() - c)


def bench_writers(msgs: list[bytes], n: int) -> tuple[Rate, Rate, Rate]:
    """The raw mcap Writer, the recorder's lean McapWriter and the recorder core on `n` messages."""
    from mcap.writer import CompressionType, Writer

    from locoman.recorder.mcap_out import McapWriter
    from locoman.recorder.writer import SessionWriter

    m = len(msgs)

    def raw() -> None:
        w = Writer(io.BytesIO(), compression=CompressionType.ZSTD)
        w.start()
        cid = w.register_channel("locoman/bench/state/joints", "json", 0)
        for i in range(n):
            w.add_message(cid, i, msgs[i % m], i, i)
        w.finish()

    def lean() -> None:
        w = McapWriter(io.BytesIO())
        w.start()
        cid = w.register_channel("locoman/bench/state/joints", "json", 0)
        for i in range(n):
            w.add_message(cid, i, msgs[i % m], i, i)
        w.finish()

    with tempfile.TemporaryDirectory() as d:
        def core() -> None:
            sw = SessionWriter(Path(d) / "core.mcap", prefix=f"locoman/{ROBOT}")
            key = f"locoman/{ROBOT}/state/joints"
            t0 = time.time_ns()
            for i in range(n):
                sw.write(key, msgs[i % m], t0 + i * 20_000)  # 50 kHz of log time: flushes every 0.5 s of it
            sw.close()

        return _timed(raw, n), _timed(lean, n), _timed(core, n)


def _cpu_s(pid: int) -> float:
    """CPU time (user + system, all threads) of a live process [s], from /proc."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


# ---- 3: the publisher process ----------------------------------------------------------------------------
def publish(connect: str, n: int, joints: int, rate: float, express: bool) -> int:
    """The synthetic publisher (a child process): waits for a subscriber, sends `n` messages, prints JSON."""
    import zenoh

    from locoman.schemas.config import ZenohConfig
    from locoman.shell.session import open_session

    s = open_session(ZenohConfig(connect=[connect]))
    pub = s.declare_publisher(f"locoman/{ROBOT}/state/joints", encoding=zenoh.Encoding.APPLICATION_JSON,
                              congestion_control=zenoh.CongestionControl.BLOCK, priority=zenoh.Priority.REAL_TIME,
                              express=express)
    deadline = time.monotonic() + 20
    # the recorder subscribed, and the direct link to it is up (not only the path through the router)
    while not (pub.matching_status.matching and len(list(s.info.peers_zid())) >= 2):
        if time.monotonic() > deadline:
            print(json.dumps({"error": "no subscriber"}), flush=True)
            return 1
        time.sleep(0.01)
    # Valid JointState JSON, built cheaply so that the publisher is not the bottleneck: the head (stamp_ns,
    # seq, t_pub_ns: msgspec encodes fields in order) formatted per message, the rest from 100 encoded ones.
    names = _names(joints)
    tails = []
    for i in range(100):
        b = _payload(i, names)
        tails.append(b[b.index(b',"names":'):])
    put, mono = pub.put, time.monotonic_ns
    t0 = time.perf_counter()
    for i in range(n):
        if rate > 0:
            due = t0 + i / rate
            while time.perf_counter() < due:
                pass
        put(b'{"stamp_ns":%d,"seq":%d,"t_pub_ns":%d' % (i * 1_000_000, i, mono()) + tails[i % 100])
    dt = time.perf_counter() - t0
    print(json.dumps({"sent": n, "seconds": dt}), flush=True)
    pub.undeclare()
    s.close()
    return 0


def _router(port: int):
    import zenoh

    from locoman.schemas.config import RouterConfig
    from locoman.shell.session import router_config

    zenoh.init_log_from_env_or("error")
    return zenoh.open(router_config(RouterConfig(listen=[f"tcp/127.0.0.1:{port}"])))


def bench_ingest(n: int, joints: int, rate: float, express: bool, out: Path) -> dict:
    """A recorder process recording a publisher process through Zenoh; the numbers from the file."""
    from mcap.reader import make_reader

    from locoman.recorder.writer import read_recording_meta
    from locoman.schemas.config import ZenohConfig
    from locoman.schemas.keys import Keys
    from locoman.schemas.messages import Diag
    from locoman.shell.session import open_session

    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    router = _router(port)
    mon = open_session(ZenohConfig(connect=[ep]))
    keys = Keys(ROBOT)
    py = sys.executable
    rec = subprocess.Popen([py, "-m", "locoman.cli", "record", str(out), "--force", "--set", f"robot={ROBOT}",
                            "--set", f"zenoh.connect={json.dumps([ep])}"], stdout=subprocess.PIPE,
                           stderr=subprocess.STDOUT, text=True)
    received = {"n": 0}
    dec = msgspec.json.Decoder(Diag)

    def on_diag(smp) -> None:
        d = dec.decode(smp.payload.to_bytes())
        received["n"] = d.received.get(Stream.STATE_JOINTS, 0)

    sub = mon.declare_subscriber(keys.diag(f"record-{rec.pid}"), on_diag)
    try:
        deadline = time.monotonic() + 60
        while not any(r.ok for r in mon.liveliness().get(keys.alive(f"record-{rec.pid}"), timeout=1.0)):
            if rec.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError("the recorder did not come up:\n" + (rec.stdout.read() if rec.stdout else ""))
        cpu0, t_pub = _cpu_s(rec.pid), time.perf_counter()
        pub = subprocess.run([py, "-m", "locoman.bench.record_bench", "--publish", ep, "--messages", str(n),
                              "--joints", str(joints), "--rate", str(rate)] + ([] if express else ["--batch"]),
                             capture_output=True, text=True, timeout=600)
        sent = json.loads(pub.stdout.strip().splitlines()[-1])
        if "error" in sent:
            raise RuntimeError(f"publisher: {sent['error']}")
        deadline = time.monotonic() + 120
        while received["n"] < n and time.monotonic() < deadline and rec.poll() is None:
            time.sleep(0.05)  # the recorder's diag (1 Hz) says how many it has taken so far
        cpu = _cpu_s(rec.pid) - cpu0  # (includes up to 1 s of idling until the diag said so)
        wall = time.perf_counter() - t_pub
        rec.send_signal(signal.SIGINT)
        rec_out, _ = rec.communicate(timeout=120)
    finally:
        sub.undeclare()
        if rec.poll() is None:
            rec.kill()
        mon.close()
        router.close()
    with open(out, "rb") as f:
        r = make_reader(f)
        times = [m.log_time for _, ch, m in r.iter_messages(topics=[keys.state_joints])]
        meta = read_recording_meta(r)
    recorded = len(times)
    span = (times[-1] - times[0]) / 1e9 if recorded > 1 else math.nan
    return {"sent": sent["sent"], "pub_rate": sent["sent"] / sent["seconds"], "recorded": recorded,
            "ingest": Rate(recorded - 1, span, cpu * (recorded - 1) / n) if recorded > 1 else Rate(0, 0.0, 0.0),
            "gaps": meta.gaps.get(Stream.STATE_JOINTS, -1), "wall": wall,
            "recorder_log": rec_out.strip().splitlines()[-1] if rec_out.strip() else ""}


# ---- 4: read back and replay -----------------------------------------------------------------------------
def bench_replay(path: Path) -> tuple[Rate, Rate]:
    """Reading the recording back in log-time order, and replaying it onto Zenoh with no pacing."""
    from locoman.schemas.config import ZenohConfig
    from locoman.schemas.keys import Keys
    from locoman.sessions.replay import Pacer, Progress, Recording, Replayer
    from locoman.shell.session import open_session

    rec = Recording(path)
    t0, t1 = rec.window(0.0, None)
    n = rec.counts.get(Stream.STATE_JOINTS, 0)
    read = _timed(lambda: sum(1 for _ in rec.items([Stream.STATE_JOINTS], t0, t1)), n)
    port = free_port()
    router = _router(port)
    s = open_session(ZenohConfig(connect=[f"tcp/127.0.0.1:{port}"]))
    try:
        pacer = Pacer(math.inf)
        rp = Replayer(rec, s, Keys(ROBOT), [Stream.STATE_JOINTS], t0, t1, pacer, Progress(t0, t1, pacer, False))
        play = _timed(lambda: rp.by_time(loop=False), n)
        rp.close()
    finally:
        s.close()
        router.close()
        rec.close()
    return read, play


def _row(name: str, r: Rate, raw: Rate | None, note: str = "") -> str:
    ratio = r.per_core / raw.per_core if raw is not None else 1.0
    return f"  {name:<46}{r.per_s:>11,.0f}{r.cpu_us:>12.1f}{r.per_core:>12,.0f}{ratio:>8.2f}   {note}"


def run(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="locoman bench record", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--messages", type=int, default=100_000, help="messages the publisher sends")
    ap.add_argument("--joints", type=int, default=37, help="joints per JointState (CENTAURO: 37)")
    ap.add_argument("--rate", type=float, default=0.0, help="publisher rate [msg/s]; 0: as fast as it can")
    ap.add_argument("--batch", action="store_true", help="publisher with express=False (Zenoh batching)")
    ap.add_argument("--keep", default="", help="keep the recording at this path")
    ap.add_argument("--publish", default="", help=argparse.SUPPRESS)  # the child publisher process
    args = ap.parse_args(argv)
    if args.publish:
        return publish(args.publish, args.messages, args.joints, args.rate, not args.batch)

    names = _names(args.joints)
    msgs = [_payload(i, names) for i in range(min(args.messages, 20_000))]
    size = sum(map(len, msgs)) / len(msgs)
    print(f"record bench: {args.messages} JointState messages of {size:.0f} B ({args.joints} joints), "
          f"publisher {'BLOCK, express' if not args.batch else 'BLOCK, batched'}, "
          f"{'as fast as it can' if args.rate <= 0 else f'{args.rate:g} msg/s'}; cpus {os.cpu_count()}", flush=True)
    raw, lean, core = bench_writers(msgs, min(args.messages, 100_000))
    print(f"  {'':<46}{'wall msg/s':>11}{'CPU us/msg':>12}{'msg/s/core':>12}{'x raw':>8}   (per core: 1e6 / CPU us)")
    print(_row("raw mcap Writer (zstd, 1 MiB chunks)", raw, None), flush=True)
    print(_row("recorder's McapWriter (same file, lean path)", lean, raw))
    print(_row("recorder core (decode, validate, gaps, write)", core, raw), flush=True)
    with tempfile.TemporaryDirectory() as d:
        out = Path(args.keep) if args.keep else Path(d) / "bench.mcap"
        r = bench_ingest(args.messages, args.joints, args.rate, not args.batch, out)
        ok = r["gaps"] == 0 and r["recorded"] == r["sent"]
        ing: Rate = r["ingest"]
        print(_row("recorder ingest (its own process, over Zenoh)", ing, raw,
                   f"recorded {r['recorded']}/{r['sent']}, gaps {r['gaps']}" + ("" if ok else "  <-- LOST MESSAGES")))
        print(f"  {'(publisher process sent)':<46}{r['pub_rate']:>11,.0f}", flush=True)
        read, play = bench_replay(out)
        print(_row("replay read (log-time order)", read, raw))
        print(_row("replay publish, no pacing", play, raw), flush=True)
    load = os.getloadavg()[0]
    verdict = "meets" if ok and ing.per_s >= TARGET else "below"
    print(f"  target >= {TARGET:,.0f} msg/s with zero gaps: wall {verdict} ({ing.per_s / TARGET:.2f} x); "
          f"CPU capacity {ing.per_core / TARGET:.2f} x (load average {load:.1f} on {os.cpu_count()} cpus)",
          flush=True)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(run(sys.argv[1:]))
