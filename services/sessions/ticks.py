"""The one engine that feeds recorded input into a live lockstep graph by its clock (`locoman replay --replace`
into a lockstep graph, `locoman resim`): the live sim's `state/joints` of stamp k arrives, and the input of tick
k is sent once; the sim publishing tick k again (a participant still waits for it) gets the same input again; an
older stamp (a state still on its way) is ignored."""

from __future__ import annotations

import queue
from collections.abc import Callable
from typing import Any

import msgspec

from locoman.schemas.messages import HEAD


class TickFeed:
    """The live sim's ticks (a queue of stamps), and what was sent for the newest one."""

    def __init__(self) -> None:
        self.last_k = -1  # [ns] the newest tick input was sent for
        self.batch: list = []  # what was sent for it
        self.ticks: queue.SimpleQueue = queue.SimpleQueue()
        self.raw: list[bytes] = []  # the states as received (keep_raw)
        self._sub = None

    def listen(self, session, state_key: str, keep_raw: bool = False) -> None:
        """Subscribe to the live sim's state (`state_key`); each stamp goes into the queue (`get`)."""

        def on_state(s) -> None:
            b = s.payload.to_bytes()
            try:
                k = HEAD.decode(b).stamp_ns
            except msgspec.DecodeError:
                return
            if k is None:
                return
            if keep_raw:
                self.raw.append(b)
            self.ticks.put(k)

        self._sub = session.declare_subscriber(state_key, on_state)

    def get(self, timeout: float) -> int:
        """The next stamp received (queue.Empty after `timeout` s)."""
        return self.ticks.get(timeout=timeout)

    def take(self, k: int, batch: list) -> list:
        """Tick k's input, `batch`, was sent: it is the newest."""
        self.last_k, self.batch = k, batch
        return batch

    def step(self, k: int, new: Callable[[int], Any], again: Callable[[Any], None]) -> bool:
        """Tick k arrived: a new tick -> `new(k)` sends its input (and `take`s it); the newest one again -> `again`
        for each item sent for it; an older one -> nothing. True for a new tick."""
        if k == self.last_k:
            for it in self.batch:
                again(it)
            return False
        if k < self.last_k:
            return False
        new(k)
        return True

    def close(self) -> None:
        if self._sub is not None:
            self._sub.undeclare()
            self._sub = None
