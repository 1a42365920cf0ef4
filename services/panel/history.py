"""Rolling plot data (no Zenoh, no server): the last few seconds of beta, its thresholds and w per axis,
like the top rows of the paper's Fig. 7, sampled at the panel's render rate."""

from __future__ import annotations

import numpy as np


class History:
    """Samples (t [s] sim time, beta_used (3,), w (3,), d (3,), delta (3,)) of one arm over `window_s` [s],
    in one growing numpy buffer (the live part is moved to the front when it fills up)."""

    def __init__(self, window_s: float, capacity: int = 1024) -> None:
        self.window_s = float(window_s)
        self._T = np.empty(capacity)  # (C,) [s]
        self._X = np.empty((capacity, 12))  # (C, 12) beta, w, d, delta
        self._i0 = self._n = 0  # live samples are [i0, n)

    def __len__(self) -> int:
        return self._n - self._i0

    def add(self, t: float, beta, w, d, delta) -> None:
        """Append a sample; a time going backwards (sim restart) clears the history first."""
        if len(self) and t < self._T[self._n - 1]:
            self.clear()
        if self._n == len(self._T):
            live = len(self)
            if live > len(self._T) // 2:  # mostly live: grow
                self._T = np.concatenate([self._T, np.empty_like(self._T)])
                self._X = np.concatenate([self._X, np.empty_like(self._X)])
            self._T[:live] = self._T[self._i0: self._n]
            self._X[:live] = self._X[self._i0: self._n]
            self._i0, self._n = 0, live
        self._T[self._n] = t
        self._X[self._n, 0:3], self._X[self._n, 3:6], self._X[self._n, 6:9], self._X[self._n, 9:12] = beta, w, d, delta
        self._n += 1
        self._i0 += int(np.searchsorted(self._T[self._i0: self._n], t - self.window_s))

    def clear(self) -> None:
        self._i0 = self._n = 0

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """(t (N,) [s] relative to the newest sample (<= 0), X (N, 12): beta, w, d, delta per axis)."""
        T, X = self._T[self._i0: self._n], self._X[self._i0: self._n]
        return (T - T[-1] if len(T) else T.copy()), X.copy()

    def beta_series(self, axis: int) -> tuple[np.ndarray, ...]:
        """uPlot data for one axis: (t, beta, d - Delta, d, d + Delta)."""
        t, X = self.arrays()
        b, d, dl = X[:, axis], X[:, 6 + axis], X[:, 9 + axis]
        return t, b, np.maximum(d - dl, 0.0), d, d + dl

    def w_series(self) -> tuple[np.ndarray, ...]:
        """uPlot data: (t, w_x, w_y, w_z)."""
        t, X = self.arrays()
        return (t, X[:, 3], X[:, 4], X[:, 5])
