"""A thread-safe wake-up for viser's message buffers.

viser 1.1's `AsyncMessageBuffer.push` sets the buffer's `asyncio.Event` directly from the thread that queues
a message (the panel's render thread), besides handing it to the event loop with `call_soon_threadsafe`.
`asyncio.Event` is not thread-safe: `set()` iterates its waiters (one per connected browser waiting for
messages) while the event loop adds and removes them, and with three viewers connected the render thread died
of "RuntimeError: deque mutated during iteration" (`locoman bench graph --panel --viewers 3`, the panel
SCHED_IDLE). `install()` gives every buffer made from then on a `LoopEvent`, whose `set()` from another thread
goes to the loop instead; viser reads the event only in the loop (`wait()`, `clear()`), so nothing waits on
the direct set.
"""

from __future__ import annotations

import asyncio
import functools
from asyncio import events

from viser.infra import _async_message_buffer as amb


class LoopEvent(asyncio.Event):
    """An asyncio.Event of `loop` whose `set()` may be called from any thread."""

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        super().__init__()
        self._home = loop
        self._pending = False  # a set() handed to the loop and not run yet: more of them add nothing

    def _set_here(self) -> None:
        self._pending = False
        asyncio.Event.set(self)

    def set(self) -> None:
        if events._get_running_loop() is self._home:
            asyncio.Event.set(self)
            return
        if self._pending:  # (a race here only schedules one more, harmless)
            return
        self._pending = True
        try:
            self._home.call_soon_threadsafe(self._set_here)
        except RuntimeError:  # the loop is closed (server stopped): nobody is left to wake
            self._pending = False


def install() -> None:
    """Every AsyncMessageBuffer created after this call wakes its consumers through a LoopEvent (idempotent)."""
    cls = amb.AsyncMessageBuffer
    if getattr(cls, "_locoman_loop_event", False):
        return
    init = cls.__init__

    @functools.wraps(init)
    def __init__(self, *a, **kw) -> None:
        init(self, *a, **kw)
        self.message_event = LoopEvent(self.event_loop)

    cls.__init__ = __init__
    cls._locoman_loop_event = True
