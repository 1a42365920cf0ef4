"""A process's place beside the control loop (Linux): the control path's services raised to SCHED_FIFO (needs
CAP_SYS_NICE), the panel's threads and session group, and the bench's stand-ins for remote browsers, lowered
(lowering needs no privilege)."""

from __future__ import annotations

import contextlib
import os

AUTOGROUP_NICE_IDLE = 19  # the session group of an idle process (weight 15 against 1024 for each service)


def sched_idle(tid: int = 0) -> None:
    """Thread `tid` (0: this one; the threads it starts inherit it) SCHED_IDLE: it runs only on CPU no other
    thread wants, and a thread that wakes preempts it at once. A nice value is ignored under SCHED_IDLE."""
    os.sched_setscheduler(tid, os.SCHED_IDLE, os.sched_param(0))


def threads() -> list[int]:
    """The thread ids of this process, now."""
    return [int(t) for t in os.listdir("/proc/self/task")]


def name_thread(name: str) -> None:
    """This thread's name as the OS shows it (`top -H`, /proc/<pid>/task/<tid>/comm; 15 bytes at most)."""
    import ctypes

    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(15, name.encode()[:15], 0, 0, 0)  # PR_SET_NAME


def normal_thread() -> None:
    """This thread back to normal scheduling (SCHED_OTHER; lowering needs no privilege), whatever it inherited."""
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def raise_process(priority: int, keep: frozenset[int] = frozenset()) -> dict[str, float]:
    """Every thread of this process SCHED_FIFO at `priority` (1-99): it runs as soon as it wakes, before any
    normal thread of the machine, until it blocks. The threads it starts later inherit that (a library's own pools
    too, when started from one of them: Zenoh's runtime; a caller repeats this once its threads are up, for those
    started from elsewhere). PermissionError without CAP_SYS_NICE. Returns diag counters: `rt_priority` (that of
    this thread) and `rt_threads_normal` (threads of this process that are not SCHED_FIFO, 0 when all are).
    keep: thread ids left as they are (a thread that put itself at normal priority: `normal_thread`)."""
    param = os.sched_param(priority)
    os.sched_setscheduler(0, os.SCHED_FIFO, param)  # this thread first: refused here, refused for all
    for tid in threads():
        if tid in keep:
            continue
        with contextlib.suppress(ProcessLookupError):  # a thread that just ended
            os.sched_setscheduler(tid, os.SCHED_FIFO, param)
    return {"rt_priority": float(os.sched_getparam(0).sched_priority), "rt_threads_normal": float(normal_threads())}


def normal_threads() -> int:
    """How many threads of this process do not run SCHED_FIFO."""
    n = 0
    for tid in threads():
        with contextlib.suppress(ProcessLookupError):
            n += os.sched_getscheduler(tid) != os.SCHED_FIFO
    return n


def lower_process(nice: int, idle: bool, group: bool = True) -> dict[str, float]:
    """Every thread of this process to `nice`, or SCHED_IDLE: on Linux a nice value and a scheduling policy
    belong to a thread, not to the process. The threads a lowered thread starts inherit it, but not always
    those of a library's own pools (a Zenoh runtime thread `acc-1` was seen at normal priority, 1 run in 3),
    so a caller repeats this now and then (group=False: the threads only). Returns what was set (diag
    counters); nothing with nice <= 0 and not idle.

    With autogroup scheduling (/proc/sys/kernel/sched_autogroup_enabled, Linux's default on many systems), CFS
    shares the CPU first between sessions' groups and only then between the threads of a group; the launcher
    starts each service in a session of its own, so a thread's nice value or SCHED_IDLE alone weighs only
    against the process's own threads, and its group still competes with each controller's as an equal. So
    the group is lowered too (/proc/self/autogroup: `nice`, or AUTOGROUP_NICE_IDLE with idle), but only when
    this process leads its session (as under the launcher): run from a terminal, that group is the
    terminal's."""
    if nice <= 0 and not idle:
        return {}
    for tid in threads():
        with contextlib.suppress(OSError):  # a thread that just ended
            if idle:
                sched_idle(tid)
            else:
                os.setpriority(os.PRIO_PROCESS, tid, nice)
    out = {"nice": float(os.getpriority(os.PRIO_PROCESS, 0)),
           "sched_idle": float(os.sched_getscheduler(0) == os.SCHED_IDLE)}
    level = AUTOGROUP_NICE_IDLE if idle else nice
    if group and os.getsid(0) == os.getpid():
        # no autogroup support (kernel option): the thread settings are what there is
        with contextlib.suppress(OSError), open("/proc/self/autogroup", "w") as f:
            f.write(str(level))
            out["autogroup_nice"] = float(level)
    return out
