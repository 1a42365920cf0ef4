"""Rolling plot data (no Zenoh, no server): the last few seconds of beta, its thresholds and w per axis,
like the top rows of the paper's Fig. 7, sampled at the panel's render rate."""

from __future__ import annotations

from collections import deque

import numpy as np


class History:
    """Samples (t [s] sim time, beta_used (3,), w (3,), d (3,), delta (3,)) of one arm over `window_s` [s]."""

    def __init__(self, window_s: float) -> None:
        self.window_s = float(window_s)
        self._t: deque[float] = deque()
        self._x: deque[np.ndarray] = deque()  # (12,) beta, w, d, delta

    def __len__(self) -> int:
        return len(self._t)

    def add(self, t: float, beta, w, d, delta) -> None:
        """Append a sample; a time going backwards (sim restart) clears the history first."""
        if self._t and t < self._t[-1]:
            self.clear()
        self._t.append(float(t))
        self._x.append(np.concatenate([beta, w, d, delta]).astype(float))
        while self._t and self._t[0] < t - self.window_s:
            self._t.popleft()
            self._x.popleft()

    def clear(self) -> None:
        self._t.clear()
        self._x.clear()

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """(t (N,) [s] relative to the newest sample (<= 0), X (N, 12): beta, w, d, delta per axis)."""
        if not self._t:
            return np.zeros(0), np.zeros((0, 12))
        t = np.fromiter(self._t, dtype=float)
        return t - t[-1], np.stack(self._x)

    def beta_series(self, axis: int) -> tuple[np.ndarray, ...]:
        """uPlot data for one axis: (t, beta, d - Delta, d, d + Delta)."""
        t, X = self.arrays()
        b, d, dl = X[:, axis], X[:, 6 + axis], X[:, 9 + axis]
        return t, b, np.maximum(d - dl, 0.0), d, d + dl

    def w_series(self) -> tuple[np.ndarray, ...]:
        """uPlot data: (t, w_x, w_y, w_z)."""
        t, X = self.arrays()
        return (t, X[:, 3], X[:, 4], X[:, 5])
