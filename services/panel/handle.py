"""The drag handle at each hand: viser transform controls used as the operator's input device (no Zenoh).

While the operator drags it, the displacement of Eq. 9's input is r = handle_gain * (handle - hand) [m]
(world), clipped to |r| <= handle_r_max; the panel publishes it as `operator/<arm>/raw` at a bounded rate.
On release it reports tracking lost (zero force) and the handle snaps back to the hand; when nobody drags
it, it follows the hand.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

import numpy as np
import viser

from locoman.schemas.config import PanelConfig


def displacement(handle_pos, hand_pos, gain: float, r_max: float) -> np.ndarray:
    """r = gain * (handle - hand) [m] (world), its norm clipped to r_max [m] (direction kept)."""
    r = gain * (np.asarray(handle_pos, dtype=float) - np.asarray(hand_pos, dtype=float))  # (3,)
    n = float(np.linalg.norm(r))
    return r * (r_max / n) if n > r_max else r


class DragHandle:
    def __init__(self, server: viser.ViserServer, arm: str, cfg: PanelConfig,
                 on_release: Callable[[str], None], on_start: Callable[[str], None]) -> None:
        self.arm = arm
        self.ctrl = server.scene.add_transform_controls(
            f"/handle/{arm}", scale=cfg.handle_scale, disable_rotations=True, depth_test=False, line_width=3.0,
            visible=False)
        self.lock = threading.Lock()
        self.dragging = False
        self.client_id: int | None = None
        self.pos = np.zeros(3)  # [m] world, last pose from the dragging client
        self.updates = 0  # drag updates received
        self._hand: np.ndarray | None = None
        self._on_release = on_release
        self._on_start = on_start
        self.ctrl.on_update(self._on_event)

    def _on_event(self, ev: viser.TransformControlsEvent) -> None:
        pos = np.asarray(ev.target.position, dtype=float).copy()
        with self.lock:
            if ev.phase == "start":
                self.dragging, self.client_id = True, ev.client_id
            self.pos = pos
            self.updates += 1
            end = ev.phase == "end" and self.dragging
            if end:
                self.dragging, self.client_id = False, None
        if ev.phase == "start":
            self._on_start(self.arm)
        if end:
            self._on_release(self.arm)
            self.snap()

    def release_client(self, client_id: int) -> bool:
        """The client dragging this handle went away: end the drag. True if it was dragging."""
        with self.lock:
            if not (self.dragging and self.client_id == client_id):
                return False
            self.dragging, self.client_id = False, None
        self._on_release(self.arm)
        self.snap()
        return True

    def follow(self, hand: np.ndarray) -> None:
        """Render thread: remember the hand position [m] (world); the handle sits on it unless dragged."""
        self._hand = np.asarray(hand, dtype=float).copy()
        if not self.dragging:
            self.snap()
        if not self.ctrl.visible:
            self.ctrl.visible = True

    def snap(self) -> None:
        h = self._hand
        if h is not None and np.max(np.abs(np.asarray(self.ctrl.position) - h)) > 1e-4:
            self.ctrl.position = h

    def sample(self, gain: float, r_max: float) -> np.ndarray | None:
        """The displacement r [m] (world) now, or None when not dragging (or the hand is not known yet)."""
        with self.lock:
            if not self.dragging or self._hand is None:
                return None
            return displacement(self.pos, self._hand, gain, r_max)
