"""Operator input filter s(.) and virtual force of paper Eq. 9: ``f = k_cam s(r)``.

``r`` (3,) [m] is the displacement of the operator's arm from the tracking device. ``s`` is
(the paper only says "a simple filter to smooth out the behaviour")::

    s(r) = dead_zone( lowpass(r), r0 )

1. ``lowpass``: a second-order, unit-DC-gain low-pass per axis,
   ``H(s) = omega_n^2 / (s^2 + 2 zeta omega_n s + omega_n^2)`` with ``omega_n = 2 pi bandwidth_hz``,
   defaults ``zeta = 0.8`` and ``bandwidth_hz = 3`` (as the authors' public TPO force filter). For
   zeta = 0.8 the -3 dB frequency is 0.871 * bandwidth_hz and the step overshoot 1.5 %.
2. ``dead_zone``: radial on the 3-vector, ``0`` if ``|x| <= r0`` else ``x (|x| - r0) / |x|``: continuous,
   direction-preserving, and exactly 0 at rest. It is applied *after* the low-pass so that tracking noise
   is attenuated before it reaches the dead zone and the output (hence the force and the base velocity)
   is exactly 0 while the operator keeps still, instead of decaying asymptotically.

Discretisation (exact, zero-order hold). With state ``x = (y, ydot)``, ``xdot = A x + B u``,
``A = [[0, 1], [-omega_n^2, -2 zeta omega_n]]``, ``B = (0, omega_n^2)``, the input held constant over each
period h gives exactly ``x(k+1) = Ad x(k) + Bd u(k)`` with

    Ad = e^(A h) = e^(sigma h) [ C I + S (A - sigma I) ],   sigma = -zeta omega_n,
        C = cos(omega_d h), S = sin(omega_d h) / omega_d,  omega_d = omega_n sqrt(1 - zeta^2)  (zeta < 1)
        C = cosh(mu h),     S = sinh(mu h) / mu,           mu = omega_n sqrt(zeta^2 - 1)       (zeta > 1)
        C = 1,              S = h                                                              (zeta = 1)
    Bd = A^-1 (Ad - I) B = (I - Ad) (1, 0)^T      (since -A^-1 B = (1, 0)^T: unit DC gain)

(the 2 x 2 closed form of the matrix exponential via Cayley-Hamilton; no scipy). So a step input is
reproduced *exactly* at the sample times, and the filter is stable for every h > 0.
"""

from __future__ import annotations

import math

import numpy as np

from locoman.core.errors import InvalidParameter
from locoman.schemas.config import FilterConfig

__all__ = ["zoh_second_order", "dead_zone", "SecondOrderLowPass", "OperatorFilter", "ForceFilter"]
_DEFAULT = FilterConfig()  # the defaults (damping, bandwidth, dead zone) live in the config, nowhere else


def _positive(name: str, x, unit: str, allow_zero: bool = False) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError):
        raise InvalidParameter(f"{name} must be a number {unit}; got {x!r}") from None
    if not math.isfinite(v) or v < 0.0 or (v == 0.0 and not allow_zero):
        rel = ">= 0" if allow_zero else "> 0"
        raise InvalidParameter(f"{name} must be finite and {rel} {unit}; got {x!r}")
    return v


def zoh_second_order(omega_n: float, zeta: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH discretisation of ``omega_n^2 / (s^2 + 2 zeta omega_n s + omega_n^2)`` (module docstring).

    Args:
        omega_n: natural frequency [rad/s], > 0.
        zeta: damping ratio [-], > 0.
        dt: period [s], > 0.

    Returns:
        (Ad (2, 2), Bd (2,)) for the state (y, ydot) [unit of u, unit of u / s].
    """
    w = _positive("omega_n", omega_n, "[rad/s]")
    z = _positive("zeta", zeta, "[-]")
    h = _positive("dt", dt, "[s]")
    sigma = -z * w  # [1/s]
    disc = z * z - 1.0
    if disc < 0.0:
        wd = w * math.sqrt(-disc)
        e = math.exp(sigma * h)
        c, s = e * math.cos(wd * h), e * math.sin(wd * h) / wd  # e^(sigma h) C, e^(sigma h) S
    elif disc > 0.0:
        mu = w * math.sqrt(disc)
        if mu * h < 20.0:
            e = math.exp(sigma * h)
            c, s = e * math.cosh(mu * h), e * math.sinh(mu * h) / mu
        else:  # avoid overflow of cosh: combine exponents, both (sigma +- mu) h <= 0
            e1, e2 = math.exp((sigma + mu) * h), math.exp((sigma - mu) * h)
            c, s = 0.5 * (e1 + e2), 0.5 * (e1 - e2) / mu
    else:
        e = math.exp(sigma * h)
        c, s = e, e * h
    # Ad = c I + s (A - sigma I), A - sigma I = [[-sigma, 1], [-w^2, -2 z w - sigma]] = [[zw, 1], [-w^2, -zw]]
    Ad = np.array([[c + s * z * w, s], [-s * w * w, c - s * z * w]])  # (2, 2)
    Bd = np.array([1.0 - Ad[0, 0], -Ad[1, 0]])  # (2,) = (I - Ad) (1, 0)^T
    return Ad, Bd


def dead_zone(x: np.ndarray, r0: float) -> np.ndarray:
    """Radial dead zone on a vector: 0 if ``|x| <= r0``, else ``x (|x| - r0) / |x|`` (same unit as x).

    Continuous in x (the output norm is ``max(|x| - r0, 0)``) and direction-preserving. ``r0 = 0`` is the
    identity.

    Args:
        x: vector (3,) (any length) [m].
        r0: dead-zone radius [m], >= 0.

    Returns:
        new array, same shape as x.
    """
    n = math.sqrt(float(x.dot(x)))
    if n <= r0:
        return np.zeros_like(x, dtype=float)
    return x * ((n - r0) / n)


class SecondOrderLowPass:
    """Per-axis second-order low-pass, exactly ZOH-discretised (module docstring), with state.

    Args:
        dt: sample period [s], > 0.
        bandwidth_hz: natural frequency omega_n / (2 pi) [Hz], > 0 (default: FilterConfig's, 3).
        damping: damping ratio zeta [-], > 0 (default: FilterConfig's, 0.8).
        dim: number of independent channels (3 for a Cartesian vector).
    """

    def __init__(self, dt: float, bandwidth_hz: float = _DEFAULT.bandwidth_hz, damping: float = _DEFAULT.damping,
                 dim: int = 3) -> None:
        self.dt = _positive("dt", dt, "[s]")
        self.bandwidth_hz = _positive("bandwidth_hz", bandwidth_hz, "[Hz]")
        self.damping = _positive("damping", damping, "[-]")
        if int(dim) != dim or dim < 1:
            raise InvalidParameter(f"dim must be a positive integer; got {dim!r}")
        self.dim = int(dim)
        Ad, Bd = zoh_second_order(2.0 * math.pi * self.bandwidth_hz, self.damping, self.dt)
        self.Ad, self.Bd = Ad, Bd
        (self._a11, self._a12), (self._a21, self._a22) = Ad.tolist()
        self._b1, self._b2 = Bd.tolist()
        self.y = np.zeros(self.dim)  # (dim,) filtered value [unit of u]
        self.ydot = np.zeros(self.dim)  # (dim,) its rate [unit of u / s]

    def reset(self, value: np.ndarray | None = None) -> None:
        """Restart at rest at ``value`` (dim,) (default 0): no transient if the input resumes there."""
        self.y[:] = 0.0 if value is None else value
        self.ydot[:] = 0.0

    def step(self, u: np.ndarray) -> np.ndarray:
        """Advance one period with ``u`` (dim,) held over it; return y at the end of the period (a view of
        the state: copy it to keep it)."""
        y, yd = self.y, self.ydot
        y_new = self._a11 * y + self._a12 * yd + self._b1 * u  # (dim,)
        yd *= self._a22
        yd += self._a21 * y + self._b2 * u
        y[:] = y_new
        return y


class OperatorFilter:
    """The operator filter s(.) of Eq. 9: second-order low-pass then radial dead zone (module docstring).

    Args:
        dt: sample period of the operator stream [s].
        cfg: `bandwidth_hz` (low-pass natural frequency [Hz]), `damping` (its damping ratio [-]) and
            `dead_zone_m` (dead-zone radius r0 [m], >= 0; 0: none); default: `FilterConfig()`.
    """

    def __init__(self, dt: float, cfg: FilterConfig = _DEFAULT) -> None:
        self.lowpass = SecondOrderLowPass(dt, cfg.bandwidth_hz, cfg.damping, dim=3)
        self.dead_zone_m = _positive("dead_zone_m", cfg.dead_zone_m, "[m]", allow_zero=True)

    def reset(self, r: np.ndarray | None = None) -> None:
        """Forget the history (e.g. after a tracking loss); restart at rest at r (3,) [m] (default 0)."""
        self.lowpass.reset(r)

    def step(self, r: np.ndarray) -> np.ndarray:
        """s(r) for the new sample r (3,) [m] -> (3,) [m] (a new array)."""
        return dead_zone(self.lowpass.step(r), self.dead_zone_m)


class ForceFilter:
    """The filter that turns the operator's displacement into the virtual force of paper Eq. 9,
    ``f = k_cam s(r)``, with s the :class:`OperatorFilter` (the message it feeds is
    `locoman.schemas.messages.OperatorForce`).

    Args:
        k_cam: gain [N/m], > 0 (`IngestConfig.k_cam`).
        dt, cfg: as :class:`OperatorFilter` (`IngestConfig.filter`).
    """

    def __init__(self, k_cam: float, dt: float, cfg: FilterConfig = _DEFAULT) -> None:
        self.k_cam = _positive("k_cam", k_cam, "[N/m]")
        self.filter = OperatorFilter(dt, cfg)

    def reset(self, r: np.ndarray | None = None) -> None:
        """Forget the history; restart at rest at r (3,) [m] (default 0)."""
        self.filter.reset(r)

    def step(self, r: np.ndarray) -> np.ndarray:
        """f (3,) [N] for the displacement sample r (3,) [m]."""
        s = self.filter.step(r)
        s *= self.k_cam
        return s
