"""Stopping a process on SIGINT/SIGTERM.

Python runs signal handlers on the main thread only, between two bytecodes. A process-directed signal is taken by
any one of the process's threads that does not block it (Zenoh's runtime threads, a writer thread), and that does
not wake a main thread blocked in a lock: an `Event.wait()` without a timeout on the main thread would then never
see the handler run, and the process would not stop (tests/test_recorder.py sends SIGTERM to a Zenoh thread).
So the main thread waits for its stop event in slices of POLL_S, and runs the pending handlers between them.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable

POLL_S = 0.2  # [s] the longest a stop signal taken by another thread waits for the main thread


def on_stop_signals(fn: Callable[[], None]) -> bool:
    """Call `fn` on SIGINT and on SIGTERM. Only the main thread can set handlers: elsewhere nothing is installed,
    and False is returned."""
    if threading.current_thread() is not threading.main_thread():
        return False
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: fn())
    return True


def wait_set(ev: threading.Event) -> None:
    """Wait until `ev` is set, waking every POLL_S so that the main thread runs the signal handlers due."""
    while not ev.wait(POLL_S):
        pass
