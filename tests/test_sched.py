"""The control path's scheduling: in a real-time graph every thread of the sim, vtr, arm, base and ingest runs
SCHED_FIFO at the graph's `rt_priority` (the recorder, the router and the displays stay at normal priority and take
what the loop leaves); lockstep never raises anything; without the privilege a service warns and runs normally."""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import textwrap

from graphs import Graph, wait_for

from locoman.schemas.config import GraphConfig
from locoman.schemas.graph import NODES
from locoman.schemas.messages import Diag
from locoman.shell.service import Service

PRIO = 7  # not the default (RT_PRIORITY), so what the threads run at comes from the graph file
CONTROL_PATH = sorted(n.name for n in NODES if n.realtime)


def _may_raise(prio: int) -> bool:
    """Whether this process may set SCHED_FIFO at `prio`: CAP_SYS_NICE (bit 23 of CapEff), or RLIMIT_RTPRIO."""
    with open("/proc/self/status") as f:
        cap = int(next(line.split()[1] for line in f if line.startswith("CapEff:")), 16)
    return bool(cap >> 23 & 1) or resource.getrlimit(resource.RLIMIT_RTPRIO)[0] >= prio


def _threads(pid: int) -> list[tuple[str, tuple[int, int]]]:
    """(name, (policy, priority)) of every thread of process `pid`."""
    out = []
    for t in os.listdir(f"/proc/{pid}/task"):
        try:
            name = open(f"/proc/{pid}/task/{t}/comm").read().strip()  # noqa: SIM115 - a one-line read
            out.append((name, (os.sched_getscheduler(int(t)), os.sched_getparam(int(t)).sched_priority)))
        except (ProcessLookupError, FileNotFoundError):  # a thread that just ended
            pass
    return out


def _policies(pid: int) -> list[tuple[int, int]]:
    """(policy, priority) of every thread of process `pid`."""
    return [pol for _, pol in _threads(pid)]


DROP = """
import ctypes, os, resource, sys
resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))
if os.geteuid() == 0:  # CAP_SYS_NICE out of the bounding set: root's exec below no longer gets it
    assert ctypes.CDLL(None, use_errno=True).prctl(24, 23, 0, 0, 0) == 0, os.strerror(ctypes.get_errno())
os.execv(sys.executable, [sys.executable, "-c", sys.argv[1]])
"""  # PR_CAPBSET_DROP = 24, CAP_SYS_NICE = 23 (linux/prctl.h, linux/capability.h)


def _run(code: str, unprivileged: bool = False) -> str:
    """Run `code` in a fresh Python; unprivileged: without CAP_SYS_NICE and with RLIMIT_RTPRIO 0."""
    code = textwrap.dedent(code)
    argv = [sys.executable, "-c", DROP, code] if unprivileged else [sys.executable, "-c", code]
    r = subprocess.run(argv, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    return r.stdout.strip()


RAISE = """
    import os, threading
    from locoman.shell.sched import raise_process
    ev = threading.Event()
    before = threading.Thread(target=ev.wait); before.start()  # a thread that exists already
    try:
        got = raise_process(7)
    except PermissionError:
        print("refused"); ev.set(); raise SystemExit(0)
    after = threading.Thread(target=ev.wait); after.start()  # and one started after
    tasks = os.listdir("/proc/self/task")  # (before the threads are let go: after, they may have ended)
    pol = {(os.sched_getscheduler(int(t)), os.sched_getparam(int(t)).sched_priority) for t in tasks}
    ev.set()
    print(len(tasks), sorted(pol), got["rt_priority"], got["rt_threads_normal"])
"""


def test_raise_process_puts_every_thread_on_sched_fifo_and_is_refused_without_the_privilege():
    out = _run(RAISE)
    if _may_raise(7):
        n, *rest = out.split(" ", 1)
        assert int(n) >= 3 and rest[0] == f"[({os.SCHED_FIFO}, 7)] 7.0 0.0", out  # all of them, itself included
    else:
        assert out == "refused"
    assert _run(RAISE, unprivileged=True) == "refused"


def test_a_service_raises_itself_only_on_the_control_path_of_a_real_time_graph():
    """`Service.rt_priority`: the graph's priority for a `realtime` node in real time; 0 in lockstep, for the recorder
    and the displays, and for a tool's own service (no node)."""
    def prio(name: str, **graph) -> int:
        s = Service.__new__(Service)
        s.graph, s.node = GraphConfig(**graph), next((n for n in NODES if n.name == name), None)
        return s.rt_priority()

    assert [prio(n, rt_priority=PRIO) for n in CONTROL_PATH] == [PRIO] * 5
    assert {prio(n, rt_priority=PRIO, clock="lockstep") for n in CONTROL_PATH} == {0}
    assert prio("recorder", rt_priority=PRIO) == prio("panel") == prio("router") == prio("record-1") == 0
    assert {prio(n, rt_priority=0) for n in CONTROL_PATH} == {0}


REFUSED = """
    import logging, sys
    logging.basicConfig(stream=sys.stdout, level=logging.WARNING, format="%(levelname)s %(message)s")
    from locoman.schemas.config import GraphConfig
    from locoman.schemas.graph import BY_NAME
    from locoman.shell.service import Service
    s = Service.__new__(Service)
    s.graph, s.node, s.counters = GraphConfig(rt_priority=7), BY_NAME["vtr"], {}
    s._raise(first=True)
    s._raise(first=False)  # once up: not tried again
    print("counters", s.counters)
"""


def test_a_service_that_may_not_raise_itself_warns_and_runs_at_normal_priority():
    out = _run(REFUSED, unprivileged=True).splitlines()
    assert len(out) == 2 and out[0].startswith("WARNING rt_priority=7 refused"), out
    assert "normal priority" in out[0] and out[1] == "counters {'rt_priority': 0.0}"


def test_the_control_path_runs_sched_fifo_the_recorder_receives_just_below_it_and_the_router_does_not(tmp_path):
    """A real-time graph: every thread of every control-path service (a restarted one too) at the graph's priority,
    as the services' diag says; the recorder's threads one below it (its receive keeps up with the streams, which
    publish with DROP in real time: at normal priority it lost 3-6 % of them at 1 kHz), but its writer at normal
    priority (it takes what the loop leaves; its queue holds what it has not written); the router at normal
    priority."""
    ov = {"rt_priority": PRIO, "ingest": {"source": "none"}, "recorder": {"out": str(tmp_path / "rec")},
          "launch": {"vtr": {"restart": "on-failure", "max_restarts": 1}}}
    with Graph(ov, enable=("recorder",)) as g:
        diag = g.collect("diag/*", Diag)
        last = lambda: {d.service: d for d in diag.snapshot()}  # noqa: E731
        # (and the recorder's second: it starts last and slowest, a CI run on a busy host checked before its first)
        wait_for(lambda: set(CONTROL_PATH) <= set(last()) and last()["vtr"].seq >= 3
                 and "recorder" in last() and last()["recorder"].seq >= 1, 30,
                 "diags from every control-path service and the recorder")
        if not _may_raise(PRIO):  # no CAP_SYS_NICE here: each says so, and runs at normal priority
            assert all(last()[n].counters["rt_priority"] == 0 for n in CONTROL_PATH)
            assert g.logs().count(f"rt_priority={PRIO} refused") == len(CONTROL_PATH)
            return
        for n in CONTROL_PATH:
            assert set(_policies(g.proc(n).pid)) == {(os.SCHED_FIFO, PRIO)}, n
            assert (last()[n].counters["rt_priority"], last()[n].counters["rt_threads_normal"]) == (PRIO, 0), n
        assert {p for p, _ in _policies(g.proc("router").pid)} == {os.SCHED_OTHER}
        rec = _threads(g.proc("recorder").pid)
        assert {pol for name, pol in rec if name != "recorder-writer"} == {(os.SCHED_FIFO, PRIO - 1)}, rec
        assert [pol for name, pol in rec if name == "recorder-writer"] == [(os.SCHED_OTHER, 0)], rec
        assert (last()["recorder"].counters["rt_priority"], last()["recorder"].counters["rt_threads_normal"]) == (
            PRIO - 1, 1)
        old, old_seq = g.proc("vtr").pid, last()["vtr"].seq
        os.kill(old, 9)
        # the new vtr's second diag (its seq starts at 0 again), a second after it was up
        wait_for(lambda: 1 <= last()["vtr"].seq < old_seq, 60, "a diag from the restarted vtr")
        assert g.proc("vtr").pid != old and set(_policies(g.proc("vtr").pid)) == {(os.SCHED_FIFO, PRIO)}
        assert last()["vtr"].counters["rt_threads_normal"] == 0
