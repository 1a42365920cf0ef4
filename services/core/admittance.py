"""TPO joint-space admittance (paper Eq. 7), discretised, with joint position and velocity limits.

Eq. 7, per step k with period h = dt [s] and diagonal M [Nm s^2/rad], K [Nm/rad], D [Nm s/rad]::

    qdd_ref(k) = M^-1 ( K (q_eq - q(k)) - D qd_ref(k-1) + tau(k) )       [rad/s^2]
    qd_ref(k)  = qd_ref(k-1) + h qdd_ref(k)                               [rad/s]   (semi-implicit /
    q_ref(k)   = q_ref(k-1)  + h qd_ref(k)                                [rad]      symplectic Euler)

``q`` is the *measured* joint position as in the paper; pass ``q = q_ref`` for a purely kinematic
(perfect-tracking) model. ``tau = J^T W f`` (Eq. 10) [Nm].

Stability of the integrator (derivation, one joint, q = q_ref, tau = 0). With kappa = k/m [1/s^2],
delta = d/m [1/s] and e = q_ref - q_eq, the step maps (e, v) to::

    v+ = -h kappa e + (1 - h delta) v
    e+ = (1 - h^2 kappa) e + h (1 - h delta) v

i.e. x+ = Phi x with trace(Phi) = 2 - h delta - h^2 kappa and det(Phi) = 1 - h delta, so the
characteristic polynomial is ``p(z) = z^2 - (2 - h delta - h^2 kappa) z + (1 - h delta)``. The Jury
(Schur-Cohn) conditions for both roots strictly inside the unit circle are

    p(1)  = h^2 kappa > 0                       <=>  kappa > 0
    p(-1) = 4 - 2 h delta - h^2 kappa > 0
    |p(0)| = |1 - h delta| < 1                  <=>  0 < h delta < 2  (implied by p(-1) > 0 if delta > 0)

hence, for m > 0, d > 0, k >= 0::

    h < h_max = 4 / (delta + sqrt(delta^2 + 4 kappa))        (the positive root of p(-1) = 0)

which reduces to the classic ``h < 2 / omega_n`` (omega_n = sqrt(k/m)) without damping and to
``h < 2 m / d`` without stiffness. At h = h_max a pole sits at z = -1 (an undamped period-2
oscillation); above it |z| > 1 and q_ref diverges. k = 0 is accepted (a pole at z = 1: the joint is free,
velocities decay but nothing pulls it back to q_eq); d = 0 is rejected (a pole on the unit circle, the
joint oscillates forever). With the measured q (paper) the robot's position loop and delay add dynamics
to this loop: the condition above is then necessary, not sufficient; keep a margin (``safety < 1``).

Limits (inside the step; the returned command is what is actually sent, after clipping):
the velocity is clipped to +-vmax, the position integrated from it and clipped into [lower, upper], and
the velocity component pushing into a hit limit is zeroed (so it does not wind up against it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from locoman.core.errors import InvalidParameter

__all__ = [
    "max_stable_dt",
    "check_stable",
    "AdmittanceParams",
    "LimitedStep",
    "limit_and_integrate",
    "admittance_step",
    "bound_lead",
    "hold_lead",
    "lead_window",
    "lead_window_floats",
    "admittance_floats",
    "admittance_rate",
    "hold_lead_floats",
    "limit_and_integrate_floats",
]


def _diag(name: str, x, n: int | None = None) -> np.ndarray:
    """A diagonal gain given as (N,), scalar (needs n) or diagonal (N, N) -> float (N,)."""
    a = np.asarray(x, dtype=float)
    if a.ndim == 2:
        if a.shape[0] != a.shape[1] or np.any(a - np.diag(np.diag(a)) != 0.0):
            raise InvalidParameter(f"{name} must be a diagonal square matrix (paper Eq. 7); got {a.tolist()}")
        a = np.diag(a).copy()
    elif a.ndim == 0:
        if n is None:
            raise InvalidParameter(f"{name} is a scalar but the joint count is unknown; pass a (N,) vector")
        a = np.full(n, float(a))
    if a.ndim != 1 or (n is not None and a.shape[0] != n):
        raise InvalidParameter(f"{name} must have shape ({n if n is not None else 'N'},); got {a.shape}")
    return a


def max_stable_dt(M, K, D) -> np.ndarray:
    """Per-joint largest stable period of the discretised Eq. 7 (see module docstring) [s].

    ``h_max = 4 / (delta + sqrt(delta^2 + 4 kappa))`` with kappa = k/m, delta = d/m; the step is
    asymptotically stable iff ``dt < h_max`` (and k > 0; k = 0 is marginal, a free joint).

    Args:
        M, K, D: diagonals (N,) or diagonal matrices (N, N) of mass [Nm s^2/rad], stiffness [Nm/rad],
            damping [Nm s/rad].

    Returns:
        h_max (N,) [s]; inf where the joint is stable at any dt (never, for d > 0).
    """
    m = _diag("M", M)
    n = m.shape[0]
    k = _diag("K", K, n)
    d = _diag("D", D, n)
    kappa = k / m  # [1/s^2]
    delta = d / m  # [1/s]
    with np.errstate(divide="ignore"):
        return 4.0 / (delta + np.sqrt(delta * delta + 4.0 * kappa))


def check_stable(M, K, D, dt: float, safety: float = 1.0) -> None:
    """Raise unless the discretised admittance (Eq. 7, symplectic Euler) is stable at ``dt``.

    Requires m > 0, k >= 0, d > 0 (finite) and ``dt < safety * h_max`` for every joint, with h_max from
    :func:`max_stable_dt` (derived in the module docstring from the Jury conditions).

    Args:
        M, K, D: diagonals (N,) or diagonal (N, N) [Nm s^2/rad], [Nm/rad], [Nm s/rad].
        dt: integration period [s], > 0.
        safety: required fraction of h_max in (0, 1] [-] (keep < 1 with the measured q in the loop).

    Raises:
        InvalidParameter: listing each offending joint with its m, k, d and h_max.
    """
    m = _diag("M", M)
    n = m.shape[0]
    k = _diag("K", K, n)
    d = _diag("D", D, n)
    try:
        dt = float(dt)
    except (TypeError, ValueError):
        raise InvalidParameter(f"dt must be a finite positive number [s]; got {dt!r}") from None
    if not (math.isfinite(dt) and dt > 0.0):
        raise InvalidParameter(f"dt must be a finite positive number [s]; got {dt!r}")
    if not (0.0 < safety <= 1.0):
        raise InvalidParameter(f"safety must be in (0, 1]; got {safety!r}")
    bad = [
        f"joint {j}: m={m[j]}, k={k[j]}, d={d[j]}"
        for j in range(n)
        if not (np.isfinite([m[j], k[j], d[j]]).all() and m[j] > 0.0 and k[j] >= 0.0 and d[j] > 0.0)
    ]
    if bad:
        raise InvalidParameter("admittance gains need finite m > 0, k >= 0, d > 0 (Eq. 7): " + "; ".join(bad))
    h_max = max_stable_dt(m, k, d)
    unstable = np.flatnonzero(~(dt < safety * h_max))
    if unstable.size:
        detail = "; ".join(
            f"joint {j}: m={m[j]}, k={k[j]}, d={d[j]} -> h_max={h_max[j]:.6g} s" for j in unstable.tolist()
        )
        raise InvalidParameter(
            f"dt={dt} s is not below {safety} * h_max = 4 m / (d + sqrt(d^2 + 4 k m)) for the "
            f"symplectic-Euler admittance (Eq. 7): {detail}"
        )


@dataclass(frozen=True, eq=False)
class AdmittanceParams:
    """Validated parameters of the discretised Eq. 7 for one arm (N joints).

    Attributes:
        m: joint "mass" diagonal (N,) [Nm s^2/rad] (or a diagonal (N, N)), > 0.
        k: stiffness diagonal (N,) [Nm/rad], >= 0.
        d: damping diagonal (N,) [Nm s/rad], > 0.
        dt: integration period [s]; must satisfy :func:`check_stable` (with ``safety``).
        lower, upper: joint position limits (N,) [rad], lower <= upper (+-inf allowed).
        vmax: joint velocity limits (N,) [rad/s], > 0 (inf allowed).
        safety: stability margin used at construction, fraction of h_max in (0, 1] [-].
    """

    m: np.ndarray
    k: np.ndarray
    d: np.ndarray
    dt: float
    lower: np.ndarray
    upper: np.ndarray
    vmax: np.ndarray
    safety: float = 1.0

    def __post_init__(self) -> None:
        m = _diag("m", self.m)
        n = m.shape[0]
        k = _diag("k", self.k, n)
        d = _diag("d", self.d, n)
        check_stable(m, k, d, self.dt, self.safety)
        lower = _diag("lower", self.lower, n)
        upper = _diag("upper", self.upper, n)
        vmax = _diag("vmax", self.vmax, n)
        if np.isnan(lower).any() or np.isnan(upper).any() or not (lower <= upper).all():
            raise InvalidParameter(
                f"joint limits need lower <= upper [rad]; got lower={lower.tolist()}, upper={upper.tolist()}"
            )
        if np.isnan(vmax).any() or not (vmax > 0.0).all():
            raise InvalidParameter(f"velocity limits must be > 0 [rad/s]; got vmax={vmax.tolist()}")
        for name, arr in (("m", m), ("k", k), ("d", d), ("lower", lower), ("upper", upper), ("vmax", vmax)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "dt", float(self.dt))
        inv_m = 1.0 / m  # (N,) [rad/(Nm s^2)]
        inv_m.setflags(write=False)
        object.__setattr__(self, "inv_m", inv_m)
        for name in ("k", "d", "inv_m", "lower", "upper", "vmax"):  # as tuples of floats: the per-joint steps'
            object.__setattr__(self, name + "_f", tuple(getattr(self, name).tolist()))

    @property
    def n(self) -> int:
        """Number of joints."""
        return self.m.shape[0]


class LimitedStep(NamedTuple):
    """What was actually commanded after clipping, and which limits were hit (per joint)."""

    q_ref: np.ndarray  # (N,) [rad], inside [lower, upper]
    qd_ref: np.ndarray  # (N,) [rad/s], inside [-vmax, vmax], 0 where pushing into a hit limit
    at_lower: np.ndarray  # (N,) bool: q_ref clipped to (or landed on) the lower limit
    at_upper: np.ndarray  # (N,) bool: q_ref clipped to (or landed on) the upper limit
    vel_limited: np.ndarray  # (N,) bool: |qd| exceeded vmax and was clipped

    @property
    def limited(self) -> bool:
        """True if any limit was hit this step."""
        return bool(self.at_lower.any() or self.at_upper.any() or self.vel_limited.any())


def _floats(x) -> list[float]:
    return np.asarray(x, dtype=float).tolist()


def lead_window_floats(prev, q, lead_max: float) -> tuple[list[float], list[float]]:
    """Where a joint reference may go this step [rad] (lower, upper; lists (N,)): no further than lead_max [rad]
    from the measured q (N,) [rad], or, where the previous reference prev (N,) [rad] is already further (the world
    pushed the joint away from it), no further than prev: the bound stops the reference running ahead of a joint
    held back, and does not drag it after a joint pushed away. One joint at a time on floats, as numpy's minimum
    and maximum: NaN where either side is (`x if (x <= y or x != x) else y` is numpy.minimum of two floats)."""
    lo, hi = [], []
    for x, p in zip(q, prev, strict=True):
        a, b = x - lead_max, x + lead_max
        lo.append(a if (a <= p or a != a) else p)
        hi.append(b if (b >= p or b != b) else p)
    return lo, hi


def lead_window(prev: np.ndarray, q: np.ndarray, lead_max: float) -> tuple[np.ndarray, np.ndarray]:
    """`lead_window_floats` over arrays: (lower, upper) (N,) each [rad]."""
    lo, hi = lead_window_floats(_floats(prev), _floats(q), lead_max)
    return np.array(lo), np.array(hi)


def hold_lead_floats(q_ref: list[float], qd_ref: list[float], prev, q, lead_max: float) -> list[bool] | None:
    """`hold_lead` on lists of floats (one joint at a time: on the 6-14 joints of a tick, a dozen numpy calls cost
    far more than the arithmetic), in place, NaN propagated as numpy's clip does: q_ref (N,) [rad] into
    `lead_window_floats` of prev and q (N,) [rad], qd_ref's (N,) [rad/s] component that would carry it further
    zeroed. Returns the joints held back, or None where none was."""
    lo, hi = lead_window_floats(prev, q, lead_max)
    held = [r > b or r < a for r, a, b in zip(q_ref, lo, hi, strict=True)]
    if not any(held):
        return None
    for j, (r, v, a, b) in enumerate(zip(q_ref, qd_ref, lo, hi, strict=True)):
        c = r if (r >= a or r != r) else a  # numpy's clip, on every joint: NaN where any of the three is
        q_ref[j] = c if (c <= b or c != c) else b
        if (r > b and v > 0.0) or (r < a and v < 0.0):
            qd_ref[j] = 0.0
    return held


def hold_lead(q_ref: np.ndarray, qd_ref: np.ndarray, prev: np.ndarray, q: np.ndarray,
              lead_max: float) -> np.ndarray | None:
    """In place: q_ref (N,) [rad] into `lead_window` of the previous reference prev and the measured q (N,) [rad],
    and qd_ref's (N,) [rad/s] component that would carry it further zeroed (`hold_lead_floats`). Returns the joints
    it held back ((N,) bool), or None where it did not have to (the arm controller's `bound_lead` and the robot's
    drives, `locoman.sim.drives.ArmDrive.track`)."""
    r, v = q_ref.tolist(), qd_ref.tolist()
    held = hold_lead_floats(r, v, _floats(prev), _floats(q), lead_max)
    if held is None:
        return None
    q_ref[:], qd_ref[:] = r, v
    return np.array(held)


def bound_lead(step: LimitedStep, prev: np.ndarray, q: np.ndarray, lead_max: float) -> tuple[LimitedStep, bool]:
    """Anti-windup of the integrated reference (a difference from the paper, whose Eq. 7 integrates q_ref freely):
    step's q_ref [rad] stays in `lead_window` of the previous reference prev and the measured q (N,) [rad], and
    qd_ref's component that would carry it further is zeroed; and whether the bound held it. In free motion the
    reference leads q by far less (the servos track it: under 0.05 rad in the reaching task); a hand held back by a
    contact (a push into a wall) would otherwise wind q_ref up without bound (1 rad in 0.4 s at a button of the
    reaching task), the servos press with their full torque, and swing the arm on when the contact ends."""
    q_ref, qd = step.q_ref.copy(), step.qd_ref.copy()
    if hold_lead(q_ref, qd, prev, q, lead_max) is None:
        return step, False
    return step._replace(q_ref=q_ref, qd_ref=qd), True


def limit_and_integrate_floats(q_prev, qd, dt: float, lower, upper, vmax) -> tuple[list, list, list, list, list]:
    """`limit_and_integrate` on sequences of floats, one joint at a time (as `hold_lead_floats`, and for the same
    reason): (q_ref, qd_ref, at_lower, at_upper, vel_limited) as lists. The bounds are never NaN
    (`AdmittanceParams`); a NaN velocity or reference stays NaN, as in numpy."""
    q_out, qd_out, at_lo, at_hi, vel = [], [], [], [], []
    for qp, x, lo, hi, vm in zip(q_prev, qd, lower, upper, vmax, strict=True):
        vel.append(abs(x) > vm)
        if x > vm:
            x = vm
        elif x < -vm:
            x = -vm
        q = x * dt + qp  # [rad]
        a, b = q <= lo, q >= hi
        if q < lo:
            q = lo
        if q > hi:
            q = hi
        if (a and x < 0.0) or (b and x > 0.0):  # velocity pushing into a hit limit
            x = 0.0
        q_out.append(q)
        qd_out.append(x)
        at_lo.append(a)
        at_hi.append(b)
    return q_out, qd_out, at_lo, at_hi, vel


def limit_and_integrate(
    q_prev: np.ndarray,
    qd: np.ndarray,
    dt: float,
    lower: np.ndarray,
    upper: np.ndarray,
    vmax: np.ndarray,
) -> LimitedStep:
    """Clip a joint velocity, integrate it one step and enforce the position limits.

    ``qd_c = clip(qd, -vmax, vmax)``; ``q = clip(q_prev + dt qd_c, lower, upper)``; the component of
    ``qd_c`` pushing into a hit limit is set to 0. Shared by the admittance (Eq. 7) and the Cartesian
    mode (Eq. 12, :mod:`locoman.core.dls`); computed by `limit_and_integrate_floats`.

    Args:
        q_prev: previous joint reference (N,) [rad].
        qd: unclipped joint velocity (N,) [rad/s].
        dt: period [s].
        lower, upper: position limits (N,) [rad] (not NaN); vmax: velocity limits (N,) [rad/s] (not NaN).

    Returns:
        :class:`LimitedStep` with new arrays.
    """
    out = limit_and_integrate_floats(_floats(q_prev), _floats(qd), dt, _floats(lower), _floats(upper), _floats(vmax))
    return LimitedStep(*(np.array(x) for x in out))


def admittance_rate(p: AdmittanceParams, qd_ref, q, q_eq, tau) -> list[float]:
    """Eq. 7's unclipped reference velocity [rad/s] (N,), on sequences of floats, one joint at a time:
    ``qd_ref(k-1) + dt M^-1 (K (q_eq - q) - D qd_ref(k-1) + tau)``, in numpy's order of operations (so the same
    float results as that formula over arrays)."""
    dt = p.dt
    return [((k * (e - x) - d * v + t) * im) * dt + v
            for k, d, im, v, x, e, t in zip(p.k_f, p.d_f, p.inv_m_f, qd_ref, q, q_eq, tau, strict=True)]


def admittance_step(
    p: AdmittanceParams,
    q_ref: np.ndarray,
    qd_ref: np.ndarray,
    q: np.ndarray,
    q_eq: np.ndarray,
    tau: np.ndarray,
) -> LimitedStep:
    """One step of the TPO joint admittance (paper Eq. 7) integrated to q_ref, with limits.

    ``qdd = M^-1 (K (q_eq - q) - D qd_ref_prev + tau)``; ``qd_ref = qd_ref_prev + dt qdd``;
    ``q_ref = q_ref_prev + dt qd_ref``, then :func:`limit_and_integrate`'s clipping (`admittance_floats`).

    Args:
        p: validated parameters (stable dt guaranteed at construction).
        q_ref: previous joint reference q_ref(k-1) (N,) [rad].
        qd_ref: previous reference velocity qd_ref(k-1) (N,) [rad/s].
        q: measured joint position q(k) (N,) [rad] (pass q_ref for a kinematic model).
        q_eq: equilibrium posture (N,) [rad].
        tau: joint torque (N,) [Nm], e.g. ``J^T W f`` (Eq. 10).

    Returns:
        :class:`LimitedStep`: the commanded q_ref(k), qd_ref(k) after clipping, and the limit masks.
    """
    out = admittance_floats(p, _floats(q_ref), _floats(qd_ref), _floats(q), _floats(q_eq), _floats(tau))
    return LimitedStep(*(np.array(x) for x in out))


def admittance_floats(p: AdmittanceParams, q_ref, qd_ref, q, q_eq, tau) -> tuple[list, list, list, list, list]:
    """`admittance_step` (Eq. 7 with limits) on sequences of floats (N,): (q_ref, qd_ref, at_lower, at_upper,
    vel_limited) as lists. The arm controller's step: one pass of float arithmetic per joint, where the same
    over arrays took about 20 numpy calls, each costing more than a joint's arithmetic here."""
    return limit_and_integrate_floats(q_ref, admittance_rate(p, qd_ref, q, q_eq, tau), p.dt, p.lower_f, p.upper_f,
                                      p.vmax_f)
