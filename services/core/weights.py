"""Arm/base weights from the VTR: paper Eq. 5 (w_i, per axis) and Eq. 6 (W = diag(w_x, w_y, w_z)).

Eq. 5 with per-axis thresholds ``d_i`` and half-width ``Delta_i`` [same unit as beta: m/rad, or -
for a normalised VTR]::

    w_i = 1                 if beta_i >= d_i + Delta_i
    w_i = xi_i(beta_i)      if d_i - Delta_i < beta_i < d_i + Delta_i
    w_i = 0                 if beta_i <= d_i - Delta_i

The paper does not give its sigmoid ``xi``. We use the cubic smoothstep on the normalised position
``t = (beta - (d - Delta)) / (2 Delta)`` in (0, 1)::

    xi(beta) = 3 t^2 - 2 t^3

It is exactly 0 at ``d - Delta`` and 1 at ``d + Delta``, monotonic in between, 1/2 at ``d``, and its first
derivative ``dxi/dbeta = 3 t (1 - t) / Delta`` vanishes at both ends, so w is C1 in beta (steepest slope
``0.75 / Delta`` at ``d``). Special cases that follow from Eq. 5 as written (the first branch wins):
``Delta_i = 0`` is a step, ``w_i = 1`` iff ``beta_i >= d_i``; ``d_i = Delta_i = 0`` gives ``w_i = 1``
for every ``beta_i >= 0``: that axis is always left to the arm and the base never moves along it (how
Sec. IV-B keeps the base from moving sideways).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from locoman.core.errors import InvalidParameter

__all__ = ["VtrThresholds", "smoothstep", "weights", "weight_matrix"]


def smoothstep(t: np.ndarray | float) -> np.ndarray | float:
    """The sigmoid xi of Eq. 5 on its normalised argument: ``3 t^2 - 2 t^3`` for t clipped to [0, 1] [-]."""
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _as3(name: str, x) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.shape == ():
        a = np.full(3, float(a))
    if a.shape != (3,):
        raise InvalidParameter(
            f"{name} must be a scalar or have shape (3,) for the x, y, z axes; got {a.shape}"
        )
    return a


@dataclass(frozen=True)
class VtrThresholds:
    """Per-axis thresholds of Eq. 5, validated at construction.

    Attributes:
        d: centre thresholds d_x, d_y, d_z (3,) [m/rad] (or [-] for a normalised VTR), finite, >= 0.
        delta: half-widths Delta_x, Delta_y, Delta_z (3,) [same unit], finite, 0 <= Delta_i <= d_i.
            A scalar is broadcast to the three axes.
    """

    d: np.ndarray
    delta: np.ndarray
    lo: np.ndarray = field(init=False, repr=False)  # d - Delta (3,): w = 0 at and below
    hi: np.ndarray = field(init=False, repr=False)  # d + Delta (3,): w = 1 at and above
    width: np.ndarray = field(init=False, repr=False)  # hi - lo = 2 Delta (3,), 0 for a step axis
    _lo_hi_width: tuple = field(init=False, repr=False, compare=False)  # python floats for the hot path

    def __post_init__(self) -> None:
        d = _as3("d", self.d)
        delta = _as3("delta", self.delta)
        problems = []
        for i, axis in enumerate("xyz"):
            di, dd = d[i], delta[i]
            if not (np.isfinite(di) and np.isfinite(dd)):
                problems.append(f"{axis}: d={di}, Delta={dd} must be finite")
            elif di < 0.0:
                problems.append(f"{axis}: d={di} must be >= 0")
            elif not 0.0 <= dd <= di:
                problems.append(f"{axis}: Delta={dd} must satisfy 0 <= Delta <= d={di}")
        if problems:
            raise InvalidParameter("invalid VTR thresholds (Eq. 5): " + "; ".join(problems))
        lo = d - delta
        hi = d + delta
        width = hi - lo  # (3,) > 0 iff the smooth branch of Eq. 5 is non-empty (even for subnormal Delta)
        for name, arr in (("d", d), ("delta", delta), ("lo", lo), ("hi", hi), ("width", width)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(
            self, "_lo_hi_width", tuple(zip(lo.tolist(), hi.tolist(), width.tolist(), strict=True))
        )

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, VtrThresholds):
            return NotImplemented
        return bool(np.array_equal(self.d, other.d) and np.array_equal(self.delta, other.delta))

    def __hash__(self) -> int:
        return hash((tuple(self.d.tolist()), tuple(self.delta.tolist())))


def weights(beta: np.ndarray, th: VtrThresholds, out: np.ndarray | None = None) -> np.ndarray:
    """Weights w_i in [0, 1] from the VTR (paper Eq. 5), vectorised over the x, y, z axes.

    Args:
        beta: VTR (3,) or (..., 3) [m/rad] (or [-] if the thresholds are for a normalised VTR), >= 0.
        th: validated thresholds.
        out: optional preallocated float array of beta's shape (allocation-free hot loop).

    Returns:
        w, same shape as beta [-]: 0 at and below d - Delta, 1 at and above d + Delta, smoothstep between.
        NaN in beta propagates (vtr_axes never returns NaN).
    """
    if out is None:
        out = np.empty(np.shape(beta))
    if out.shape == (3,):  # hot path: three scalar evaluations beat five numpy calls on 3 elements
        b = beta.tolist() if isinstance(beta, np.ndarray) else list(beta)
        for i, (lo, hi, width) in enumerate(th._lo_hi_width):
            bi = b[i]
            if bi >= hi:
                out[i] = 1.0
            elif bi <= lo:
                out[i] = 0.0
            elif bi == bi:  # strictly inside (lo, hi): width > 0 here
                t = (bi - lo) / width
                out[i] = t * t * (3.0 - 2.0 * t)
            else:
                out[i] = bi  # NaN
        return out
    beta = np.asarray(beta, dtype=float)
    with np.errstate(over="ignore", invalid="ignore"):  # far outside (lo, hi): t is clipped / not selected
        t = np.zeros(np.broadcast(beta, th.lo).shape)
        np.divide(beta - th.lo, th.width, out=t, where=th.width > 0.0)
        np.clip(t, 0.0, 1.0, out=t)
    smooth = t * t * (3.0 - 2.0 * t)
    out[...] = np.where(beta >= th.hi, 1.0, np.where(beta <= th.lo, 0.0, smooth))  # NaN falls through
    return out


def weight_matrix(w: np.ndarray) -> np.ndarray:
    """The diagonal weight matrix W (paper Eq. 6) from w (3,): ``diag(w_x, w_y, w_z)`` (3, 3) [-].

    The hot paths use the vector w directly (``W f == w * f``); this is for display and tests.
    """
    return np.diag(np.asarray(w, dtype=float))
