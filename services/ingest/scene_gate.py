"""Which `state/scene` a lockstep tick's operator model sees; no Zenoh.

The sim publishes a tick's `state/scene` (every `GraphConfig.scene_every` ticks) right after its `state/joints`,
on a stream of its own. Which of the two a subscriber handles first depends on the machine's timing. An operator
model that took the newest scene it had would see, on a scene tick, either that tick's scene or the one before
it, and a lockstep run would not repeat itself: two runs of one scenario and seed parted at 8.12 s by 1e-16 m/s
of a hand velocity, and a contact-rich task (the box transport) then failed on one run and passed on the other.
In lockstep the gate holds a state until the scene it should see (the newest at or before its tick) is in; in
real time it holds nothing (the newest scene is what the operator sees)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any


class SceneGate:
    def __init__(self, scene_tick_ns: Callable[[int], int], lockstep: bool) -> None:
        self.scene_tick_ns = scene_tick_ns  # tick stamp -> the stamp of the newest scene at or before it
        self.lockstep = lockstep
        self.scene: Any = None  # the newest scene
        self.pending: Any = None  # a state waiting for its scene

    def _ready(self, stamp_ns: int) -> bool:
        return self.scene is not None and self.scene.stamp_ns >= self.scene_tick_ns(stamp_ns)

    def on_state(self, m) -> Any:
        """The state to handle now (with `scene`), or None: it waits for its scene (the newest waiting one)."""
        if not self.lockstep or self._ready(m.stamp_ns):
            self.pending = None
            return m
        self.pending = m
        return None

    def on_scene(self, s) -> Any:
        """Take a scene; the waiting state it releases, or None."""
        self.scene = s
        p = self.pending
        if p is not None and self._ready(p.stamp_ns):
            self.pending = None
            return p
        return None

    def new_clock(self, stamp_ns: int) -> None:
        """The sim's clock started over at `stamp_ns`: a scene from beyond it is the old clock's."""
        if self.scene is not None and self.scene.stamp_ns > stamp_ns:
            self.scene = None
        self.pending = None
