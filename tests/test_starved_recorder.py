"""A recorder left too little CPU (a fault of its own, issue 12; what a loaded machine does to it, issue 16): a
real-time graph at 250 Hz with the recorder held to 2 % of a core (a Linux cgroup CPU quota on its process,
every thread of it) for 12 s, then let go. The control loop never waits on it: the sim's states keep coming at
their rate. What the recorder could not take is lost, and counted exactly: every `state/joints` the sim sent
over the run is in the recording or in its gaps (by seq); the launcher warns of a loss (and only of one). With
BLOCK congestion on the services' streams (as before `GraphConfig.blocks`) the recorder's full Zenoh queue
stalled the sim for 4.0-4.4 s.

Real processes, real Zenoh on loopback, the real MuJoCo model; the cgroup is the kernel's (as root: v1's `cpu`
controller or v2's `cpu.max`)."""

from __future__ import annotations

import json
import re
import threading
import time
from pathlib import Path

import msgspec
import zenoh
from graphs import Graph, wait_for
from mcap.reader import make_reader

from locoman.recorder.writer import META_RECORDING
from locoman.schemas.messages import Diag

RATE_HZ = 250.0
STARVE_S = 12.0  # [s] of wall time the recorder is held (BLOCK stalled the sim after about 7.5 s of it)
QUOTA = 0.02  # of one core
PERIOD_US = 100_000
GAP_S = 1.0  # [s] the longest wall time between two states the observer may see while the recorder is held
# the states the sim sent over the hold (by seq), of RATE_HZ: a real-time graph at 250 Hz sends them all (1.00);
# with BLOCK it sent 0.66-0.70 (it waited in `put`), and in a bench run it stalled for 4.4 s
MIN_PACE = 0.85


class Head(msgspec.Struct):
    stamp_ns: int
    seq: int


class CpuCap:
    """Hold process `pid` (every thread) to `quota` of one core in a cgroup of its own, until `release`."""

    def __init__(self, pid: int, quota: float, name: str = "locoman-test-starve") -> None:
        v1 = Path("/sys/fs/cgroup/cpu")
        if (v1 / "cpu.cfs_quota_us").exists():
            self.group, self.root = v1 / name, v1
            self.group.mkdir(exist_ok=True)
            (self.group / "cpu.cfs_period_us").write_text(str(PERIOD_US))
            (self.group / "cpu.cfs_quota_us").write_text(str(int(quota * PERIOD_US)))
        elif (Path("/sys/fs/cgroup") / "cgroup.controllers").exists():
            self.root = Path("/sys/fs/cgroup")
            self.group = self.root / name
            self.group.mkdir(exist_ok=True)
            (self.group / "cpu.max").write_text(f"{int(quota * PERIOD_US)} {PERIOD_US}")
        else:
            raise AssertionError("no cgroup CPU controller here (neither /sys/fs/cgroup/cpu nor cgroup v2): this "
                                 "test starves the recorder through one, as root")
        self.pid = pid
        (self.group / "cgroup.procs").write_text(str(pid))

    def release(self) -> None:
        """Back to the root group (no quota; a write of the pid moves every thread), and the group removed."""
        try:
            (self.root / "cgroup.procs").write_text(str(self.pid))
        except ProcessLookupError:
            pass  # (the process ended meanwhile)
        self.group.rmdir()


def test_a_recorder_short_of_cpu_never_stalls_the_loop_and_what_it_lost_is_counted(tmp_path):
    out = tmp_path / "rec.mcap"
    # rt_priority 1: the control path SCHED_FIFO 1, the recorder at normal priority (one below: none), where a CFS
    # quota holds it (a SCHED_FIFO thread is not held by one: its receive, one below the control path by default,
    # takes what it needs; this is a recorder that cannot, as on a machine without CAP_SYS_NICE)
    ov = {"rate_hz": RATE_HZ, "rt_priority": 1, "sim": {"duration_s": 3600.0}, "recorder": {"out": str(out)}}
    arrivals: list[tuple[float, bytes]] = []
    lock = threading.Lock()

    def on_state(s: zenoh.Sample) -> None:
        with lock:
            arrivals.append((time.monotonic(), s.payload.to_bytes()))

    with Graph(ov, enable=("recorder",)) as g:
        diag = g.collect("diag/recorder", Diag)
        threading.Thread(target=g.launcher.watch, kwargs={"status": False}, daemon=True).start()  # (its warnings)
        sub = g.session.declare_subscriber(f"{g.keys.prefix}/state/joints", on_state)
        recorded = lambda: max((d.counters.get("recorded", 0) for d in diag.snapshot()), default=0)  # noqa: E731
        wait_for(lambda: recorded() > RATE_HZ, 60, "the recorder writing")
        t0 = time.monotonic()
        cap = CpuCap(g.proc("recorder").pid, QUOTA)
        try:
            wait_for(lambda: time.monotonic() > t0 + STARVE_S, STARVE_S + 5, "the end of the hold", poll=0.1)
        finally:
            cap.release()
        t1 = time.monotonic()
        n1 = recorded()
        wait_for(lambda: recorded() > n1 + 2 * RATE_HZ, 60, "the recorder writing again after it was let go")
        # (and through what it had queued: stopping the graph then closes its file in the launcher's time)
        wait_for(lambda: (d := diag.last()) is not None and d.t_pub_ns > t1 * 1e9
                 and d.counters.get("queue", 0) < RATE_HZ, 60, "the recorder through its queue")
        sub.undeclare()
    with lock:
        seen = list(arrivals)
    # the states seen from the hold on, to the first one after it (a stall that lasts to the release ends there)
    i0 = next(i for i, (t, _) in enumerate(seen) if t >= t0)
    i1 = next((i for i, (t, _) in enumerate(seen) if t > t1), len(seen) - 1)
    held = [t for t, _ in seen[i0:i1 + 1]]
    assert len(held) > 2, f"the observer saw {len(held)} states while the recorder was held"
    gap = max(b - a for a, b in zip([t0, *held[:-1]], held, strict=True))
    seqs_held = [msgspec.json.decode(b, type=Head).seq for _, b in seen[i0:i1 + 1]]
    pace = (seqs_held[-1] - seqs_held[0]) / (held[-1] - held[0]) / RATE_HZ  # states sent over the hold, of the rate
    print(f"\nrecorder held to {QUOTA:.0%} of a core for {t1 - t0:.1f} s: {len(held)} states seen meanwhile "
          f"({len(held) / (t1 - t0):.0f} a second), the longest wait between two {1e3 * gap:.0f} ms; the sim sent "
          f"{pace:.0%} of its rate")
    assert gap < GAP_S, f"the sim stalled {gap:.2f} s while the recorder was held (the loop waited on it)"
    assert pace > MIN_PACE, f"the sim sent {pace:.0%} of its rate while the recorder was held (it waited on it)"
    # every state the sim sent is recorded or counted lost (the recording's gaps, by seq)
    with open(out, "rb") as f:
        r = make_reader(f)
        seqs = sorted(msgspec.json.decode(m.data, type=Head).seq
                      for _, ch, m in r.iter_messages(topics=[f"{g.keys.prefix}/state/joints"]))
        meta = next((m.metadata for m in r.iter_metadata() if m.name == META_RECORDING), None)
    assert meta is not None, f"the recording has no {META_RECORDING} metadata (not closed?):\n{g.logs()[-3000:]}"
    all_gaps = json.loads(meta["gaps"])
    gaps = all_gaps["state/joints"]
    gap_at = json.loads(meta["gap_at"]).get("state/joints", [])
    span = seqs[-1] - seqs[0] + 1
    print(f"recorded {len(seqs)} of the {span} states sent from the first recorded on; counted lost {gaps} "
          f"(runs at {gap_at[:5]})")
    assert len(set(seqs)) == len(seqs), "a state recorded twice"
    assert len(seqs) + gaps == span, f"{span - len(seqs)} states missing from the recording, {gaps} counted lost"
    missing, prev = [], seqs[0]
    for s in seqs[1:]:
        if s > prev + 1:
            missing.append([prev, s - prev - 1])
        prev = s
    assert missing[:len(gap_at)] == gap_at, f"the gaps counted {gap_at} are not those missing {missing[:20]}"
    # the launcher warns of a loss in any stream (which one the recorder could not take varies: a CI run lost 657 of
    # vtr and none of state/joints), at most once per RECORDER_LOSS_S: its last count "in all" is one the recording's
    # gaps reached
    told = [line for line in g.logs().splitlines() if "WARNING: the recorder lost" in line]
    print("\n".join(told), f"\nthe recording's gaps: {all_gaps}")
    lost = sum(all_gaps.values())
    assert bool(told) == bool(lost), f"{lost} lost ({all_gaps}), and the launcher said: {told}"
    if told:
        said = int(re.search(r"\((\d+) in all", told[-1]).group(1))
        assert 0 < said <= lost, f"the launcher said {said} lost in all, the recording counts {lost}: {told[-1]}"
