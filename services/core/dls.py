"""Damped least squares for the Cartesian-velocity mode (paper Eq. 12), with singularity-aware damping.

Eq. 12 splits a desired end-effector (or object, Eq. 13) velocity ``xdot*`` into the arm part
``xdot = W xdot*`` and the base part ``nu = (I - W) xdot*``. The arm part is turned into joint
velocities by damped least squares::

    qdot = J^T (J J^T + lambda^2 I)^-1 xdot                       [rad/s]

with a damping that is zero away from singularities and rises smoothly as the smallest singular value
s_min of J (3 x N) [m/rad] falls below a threshold eps (Nakamura & Hanafusa 1986; Maciejewski & Klein
1988)::

    lambda^2 = 0                                    if s_min >= eps
    lambda^2 = lambda_max^2 (1 - (s_min / eps)^2)   otherwise   (lambda_max^2 at s_min = 0)

so it equals the pseudo-inverse solution ``J^+ xdot`` for s_min >= eps and stays bounded at a
singularity: each singular direction is scaled by ``s / (s^2 + lambda^2) <= 1 / (2 lambda)``, hence
``|qdot| <= |xdot| / (2 lambda_max)`` at s_min = 0 (and ``<= |xdot| / s_min`` otherwise). Computed from
the SVD ``J = U S V^T`` as ``qdot = V diag(s / (s^2 + lambda^2)) U^T xdot`` (no explicit inverse); a
singular value that is exactly 0 contributes nothing, even with lambda_max = 0 (pseudo-inverse
convention). For N < 3 (fewer joints than Cartesian directions) s_min = 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from locoman.core.admittance import LimitedStep, limit_and_integrate
from locoman.core.allocation import split_velocity
from locoman.core.errors import InvalidParameter
from locoman.core.vtr import check_jacobian

__all__ = ["DlsParams", "DlsResult", "dls_damping", "dls_velocity", "CartesianStep", "cartesian_mode_step",
           "held_rotation_rate"]


@dataclass(frozen=True)
class DlsParams:
    """Damping schedule of the DLS, validated at construction.

    Attributes:
        lambda_max: damping at a singularity [m/rad], finite, >= 0.
        eps: singular-value threshold below which damping starts [m/rad], finite, > 0.
    """

    lambda_max: float = 0.05
    eps: float = 0.05

    def __post_init__(self) -> None:
        lm, ep = float(self.lambda_max), float(self.eps)
        if not (math.isfinite(lm) and lm >= 0.0):
            raise InvalidParameter(f"lambda_max must be finite and >= 0 [m/rad]; got {self.lambda_max!r}")
        if not (math.isfinite(ep) and ep > 0.0):
            raise InvalidParameter(f"eps must be finite and > 0 [m/rad]; got {self.eps!r}")
        object.__setattr__(self, "lambda_max", lm)
        object.__setattr__(self, "eps", ep)


class DlsResult(NamedTuple):
    qdot: np.ndarray  # (N,) [rad/s]
    lambda_sq: float  # damping used [m^2/rad^2]
    s_min: float  # smallest singular value of J [m/rad] (0 if N < 3)


def dls_damping(s_min: float, p: DlsParams) -> float:
    """``lambda^2`` [m^2/rad^2] for the smallest singular value s_min [m/rad] (module docstring)."""
    if s_min >= p.eps:
        return 0.0
    r = s_min / p.eps
    return p.lambda_max * p.lambda_max * (1.0 - r * r)


def dls_velocity(J: np.ndarray, xdot: np.ndarray, p: DlsParams) -> DlsResult:
    """Joint velocities for a Cartesian linear velocity by damped least squares (used with Eq. 12).

    ``qdot = J^T (J J^T + lambda^2 I)^-1 xdot`` with lambda from :func:`dls_damping`.

    Args:
        J: linear Jacobian (3, N) [m/rad].
        xdot: linear end-effector velocity (3,) [m/s], in J's frame (the arm part ``W xdot*`` of Eq. 12).
        p: damping schedule.

    Returns:
        :class:`DlsResult` (qdot (N,) [rad/s], lambda^2, s_min). Finite for every finite J.

    Raises:
        InvalidParameter: J is not (3, N) or non-finite.
    """
    return _dls(check_jacobian(J), np.asarray(xdot, dtype=float).reshape(3), p)


def _dls(J: np.ndarray, v: np.ndarray, p: DlsParams) -> DlsResult:
    """The DLS of a task of m rows, J (m, N), v (m,): as dls_velocity, with s_min the m-th singular value."""
    U, s, Vt = np.linalg.svd(J, full_matrices=False)  # U (m, r), s (r,), Vt (r, N), r = min(m, N)
    s_min = float(s[-1]) if s.shape[0] == J.shape[0] else 0.0
    lam2 = dls_damping(s_min, p)
    den = s * s + lam2  # (r,)
    gain = np.divide(s, den, out=np.zeros_like(s), where=den > 0.0)  # (r,) [rad/m]
    return DlsResult(Vt.T @ (gain * (U.T @ v)), lam2, s_min)


HOLD_LEVER_M = 0.1  # [m] the angular row of a hold, times this, weighs in the DLS as a hand point 0.1 m out


def held_rotation_rate(R: np.ndarray, R_hold: np.ndarray, gain: float) -> np.ndarray:
    """The hand's angular velocity that turns it back to where its hold began: ``-gain theta`` [rad/s], with theta
    [rad] the rotation vector of ``R R_hold^T`` (both in one frame, e.g. torso_2). Not the paper's: its Cartesian
    mode moves the hand's position only (Eq. 12), and two ball hands squeezing a box turn it with them about the
    line between them (torsional friction) as the wrists pitch, and let it go as they roll (the ball centres move
    apart).

    Args: R, R_hold (3, 3) rotations; gain >= 0 [1/s]. Returns omega (3,) [rad/s]."""
    return -gain * pin.log3(np.asarray(R, dtype=float) @ np.asarray(R_hold, dtype=float).T)


class CartesianStep(NamedTuple):
    """One step of the Cartesian mode: the arm's command after clipping, and the Eq. 12 split."""

    joints: LimitedStep  # commanded q_ref, qd_ref and the limit masks
    xdot: np.ndarray  # (3,) [m/s] arm part W xdot* (before joint limits)
    nu: np.ndarray  # (3,) [m/s] base part (I - W) xdot*
    lambda_sq: float  # DLS damping used [m^2/rad^2]


def cartesian_mode_step(
    J: np.ndarray,
    w: np.ndarray,
    xdot_star: np.ndarray,
    q_ref: np.ndarray,
    dt: float,
    lower: np.ndarray,
    upper: np.ndarray,
    vmax: np.ndarray,
    p: DlsParams,
    hold: tuple[np.ndarray, np.ndarray] | None = None,
) -> CartesianStep:
    """Cartesian-velocity mode of one arm (paper Eq. 12): split, DLS, integrate with joint limits.

    ``xdot = W xdot*``, ``nu = (I - W) xdot*`` (Eq. 12); ``qdot = DLS(J, xdot)``; then
    ``q_ref += dt qdot`` with the velocity clipped to +-vmax and the position into [lower, upper]
    (:func:`locoman.core.admittance.limit_and_integrate`).

    Args:
        J: linear Jacobian (3, N) [m/rad] at q_ref, frame of w and xdot_star.
        w: weights (3,) [-] (Eq. 5; for a bimanual object, the per-axis minimum over the arms).
        xdot_star: desired linear velocity (3,) [m/s] (for an object, Eq. 13).
        q_ref: previous joint reference (N,) [rad].
        dt: period [s].
        lower, upper: joint limits (N,) [rad]; vmax: velocity limits (N,) [rad/s].
        p: DLS damping schedule.
        hold: None, or (J_w (3, N) [rad/rad], omega (3,) [rad/s]): three more task rows, the hand's angular
            velocity held at omega (`held_rotation_rate`), stacked under the linear rows and weighed by
            HOLD_LEVER_M (not the paper's: two hands holding an object).

    Returns:
        :class:`CartesianStep`.
    """
    xdot, nu = split_velocity(w, xdot_star)
    if hold is None:
        res = dls_velocity(J, xdot, p)
    else:
        jw, omega = hold
        n = check_jacobian(J).shape[1]
        Jt = np.vstack([J, HOLD_LEVER_M * np.asarray(jw, dtype=float).reshape(3, n)])
        res = _dls(Jt, np.append(xdot, HOLD_LEVER_M * np.asarray(omega, dtype=float).reshape(3)), p)
    joints = limit_and_integrate(q_ref, res.qdot, dt, lower, upper, vmax)
    return CartesianStep(joints, xdot, nu, res.lambda_sq)
