"""Velocity Transmission Ratio (VTR) of an arm's linear Jacobian: paper Eq. 1-4 and Sec. II normalisation.

The manipulability ellipsoid (Eq. 1) of a linear Jacobian ``J`` (3 x N) [m/rad] is
``{u : u^T (J J^T)^-1 u <= 1}``; the VTR along a direction ``u`` is the distance from the origin to its
surface along ``u`` (Eq. 2), ``beta = (u^T (J J^T)^-1 u)^(-1/2)`` [m/rad], i.e. the end-effector speed
[m/s] obtained per unit of joint speed [rad/s] when moving along ``u``. Along the principal axes of the
frame ``J`` is expressed in (Eq. 3-4): ``beta_i = ((J J^T)^-1)_ii^(-1/2)``. The result is in whatever frame
``J`` is expressed; the services use ``torso_2``, as the paper (Fig. 3).

Computation (fast path, a few microseconds). With ``A = J J^T`` (3 x 3, symmetric positive semi-definite)
and ``adj(A) = det(A) A^-1`` its adjugate (the cofactor matrix), Cramer's rule gives, without inverting::

    beta(u)^2 = det(A) / (u^T adj(A) u)        beta_i^2 = det(A) / C_ii

with ``C_ii`` the principal 2 x 2 cofactor of ``A`` (the determinant of ``A`` with row and column ``i``
removed). It is evaluated in scalar floating point on the nine entries of ``A``, which beats any numpy
call for a 3 x 3 matrix. Its rounding error grows like ``eps * trace(A)^3 / det(A)``, so it is used only
when ``det(A) >= 1e-6 * trace(A)^3`` with ``trace(A)^3`` in (1e-280, inf) (then the smallest singular
value of ``J`` is at least 1e-3 of the largest, nothing under- or overflows, and the relative error is
below ~1e-8).

Fallback (near and at singularities, rank deficiency, overflow, ~10 us): the SVD ``J/c = U S V^T`` of
``J`` scaled by ``c = max|J|`` (which makes it scale-free from 1e-300 to 1e300) gives
``u^T (J J^T)^-1 u = sum_k (U_k^T u)^2 / s_k^2``. Singular values below ``1e-10 * s_max`` are floored at
that value (so rounding noise in ``U`` along a lost direction cannot fake a transmission) and a VTR below
``1e-8 * s_max`` (a transmission 10^8 times smaller than the arm's best) is reported as exactly 0: a
direction with no transmission has VTR 0. Put differently, the fallback returns the exact VTR of a
Jacobian within ``1e-10 * |J|_2`` of ``J`` (its singular values floored), zeroed below ``1e-8 * |J|_2``,
which keeps the answer continuous in J. (Near a singularity the VTR itself is ill-conditioned: relative
accuracy ~ ``eps * s_max / s_min``; at an exact singularity the true value along ``u`` is 0 as soon as
``u`` has any component along the lost direction, however small.) The result is never NaN, inf or an
exception for any finite ``J`` (all zeros gives zeros; above ~1e150 numpy warns that ``J J^T``
overflows, which only routes the call to the scaled fallback).

Invalid input: a ``J`` that is not 3 x N, or holds NaN/inf, raises :class:`InvalidParameter` (a
non-finite Jacobian is a bug upstream, not a singularity; the check costs nothing on the fast path because
a non-finite entry makes ``trace(A)`` non-finite, which routes the call to the checked fallback).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from locoman.core.errors import InvalidParameter

__all__ = [
    "check_jacobian",
    "vtr_axes",
    "vtr_along",
    "normalised_vtr",
    "estimate_beta_max",
    "limit_weighted_vtr",
    "commanded_sign",
    "reach_weighted_vtr",
    "FAST_DET_RTOL",
    "SV_FLOOR_RTOL",
    "ZERO_RTOL",
]

FAST_DET_RTOL = 1e-6  # closed form used iff det(A) >= FAST_DET_RTOL * trace(A)^3  [-]
SV_FLOOR_RTOL = 1e-10  # singular values floored at SV_FLOOR_RTOL * s_max in the fallback  [-]
ZERO_RTOL = 1e-8  # a VTR below ZERO_RTOL * s_max is reported as exactly 0  [-]

_INF = math.inf
_TR3_MIN = 1e-280  # below, det(A) could be subnormal (lost precision): fallback  [m^6/rad^6]
_EYE3 = np.eye(3)
_EYE3.setflags(write=False)


def check_jacobian(J: np.ndarray) -> np.ndarray:
    """Validate a linear Jacobian at an API boundary: shape (3, N), finite. -> float array (3, N) [m/rad].

    Raises:
        InvalidParameter: with the shape or the first non-finite entry as evidence.
    """
    J = np.asarray(J, dtype=float)
    if J.ndim != 2 or J.shape[0] != 3:
        raise InvalidParameter(f"linear Jacobian must have shape (3, N); got shape {J.shape}")
    if not np.isfinite(J).all():
        bad = np.argwhere(~np.isfinite(J))
        raise InvalidParameter(
            f"linear Jacobian must be finite; {len(bad)} non-finite entries, first at (row, col) "
            f"{tuple(int(i) for i in bad[0])} = {J[tuple(bad[0])]}"
        )
    return J


def _vtr_svd(J: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """Robust VTR along the columns of ``dirs`` (3, k) (unit vectors), via the SVD of J.  -> (k,) [m/rad]."""
    J = check_jacobian(J)
    scale = float(np.abs(J).max()) if J.size else 0.0  # [m/rad]
    if scale == 0.0:
        return np.zeros(dirs.shape[1])
    U, s, _ = np.linalg.svd(J / scale, full_matrices=True)  # U (3, 3), s (min(3, N),)
    s3 = np.zeros(3)
    s3[: s.shape[0]] = s  # missing singular values (N < 3) are 0
    s_max = s3[0]
    s_eff = np.maximum(s3, SV_FLOOR_RTOL * s_max)  # (3,)
    P = (U.T @ dirs) / s_eff[:, None]  # (3, k): components on the ellipsoid axes over their radii
    beta = 1.0 / np.sqrt(np.einsum("ik,ik->k", P, P))  # (k,) scaled units
    beta[beta < ZERO_RTOL * s_max] = 0.0
    return beta * scale


def vtr_axes(J: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """VTR along the principal axes x, y, z of J's frame (paper Eq. 3-4).

    ``beta_i = ((J J^T)^-1)_ii^(-1/2) = sqrt(det(J J^T) / C_ii)`` [m/rad], with ``C_ii`` the principal
    2 x 2 cofactor of ``J J^T``; see the module docstring for the fast path, the SVD fallback near
    singularities and the zero convention.

    Args:
        J: linear Jacobian of the end-effector, shape (3, N) [m/rad], expressed in the frame whose axes
            are wanted (torso_2 in the services).
        out: optional preallocated float array (3,) to write into (allocation-free hot loop).

    Returns:
        beta (3,) [m/rad], finite and >= 0; 0 along a direction with no transmission.

    Raises:
        InvalidParameter: J is not (3, N) or holds NaN/inf.
    """
    if not isinstance(J, np.ndarray):
        J = np.asarray(J, dtype=float)
    if J.ndim != 2 or J.shape[0] != 3:
        raise InvalidParameter(f"linear Jacobian must have shape (3, N); got shape {J.shape}")
    (a00, a01, a02), (_, a11, a12), (_, _, a22) = J.dot(J.T).tolist()  # A = J J^T (3, 3) [m^2/rad^2]
    c00 = a11 * a22 - a12 * a12  # principal cofactors C_ii
    c11 = a00 * a22 - a02 * a02
    c22 = a00 * a11 - a01 * a01
    det = a00 * c00 + a01 * (a02 * a12 - a01 * a22) + a02 * (a01 * a12 - a02 * a11)
    tr = a00 + a11 + a22
    tr3 = tr * tr * tr
    if out is None:
        out = np.empty(3)
    if _TR3_MIN < tr3 < _INF and det >= FAST_DET_RTOL * tr3:
        out[0] = math.sqrt(det / c00)
        out[1] = math.sqrt(det / c11)
        out[2] = math.sqrt(det / c22)
    else:
        out[:] = _vtr_svd(J, _EYE3)
    return out


def vtr_along(J: np.ndarray, u: np.ndarray) -> float:
    """VTR along an arbitrary direction ``u`` (paper Eq. 2): ``beta = (u^T (J J^T)^-1 u)^(-1/2)`` [m/rad].

    ``u`` is normalised here (Eq. 2 assumes a unit vector), so only its direction matters. Fast path:
    ``beta^2 = det(A) / (u^T adj(A) u)`` with ``A = J J^T``; SVD fallback as in :func:`vtr_axes`.

    Args:
        J: linear Jacobian, shape (3, N) [m/rad].
        u: direction, shape (3,) [-], in the frame of J, non-zero and finite.

    Returns:
        beta [m/rad], finite and >= 0.

    Raises:
        InvalidParameter: bad shape, non-finite J or u, or u = 0.
    """
    u = np.asarray(u, dtype=float)
    if u.shape != (3,):
        raise InvalidParameter(f"direction u must have shape (3,); got shape {u.shape}")
    n = float(np.sqrt(u @ u))
    if not (0.0 < n < _INF):
        raise InvalidParameter(f"direction u must be finite and non-zero; got {u.tolist()}")
    u0, u1, u2 = (u / n).tolist()
    if not isinstance(J, np.ndarray):
        J = np.asarray(J, dtype=float)
    if J.ndim != 2 or J.shape[0] != 3:
        raise InvalidParameter(f"linear Jacobian must have shape (3, N); got shape {J.shape}")
    (a00, a01, a02), (_, a11, a12), (_, _, a22) = J.dot(J.T).tolist()
    c00 = a11 * a22 - a12 * a12  # adjugate of A (symmetric)
    c11 = a00 * a22 - a02 * a02
    c22 = a00 * a11 - a01 * a01
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    c12 = a01 * a02 - a00 * a12
    det = a00 * c00 + a01 * c01 + a02 * c02
    tr = a00 + a11 + a22
    tr3 = tr * tr * tr
    if _TR3_MIN < tr3 < _INF and det >= FAST_DET_RTOL * tr3:
        q = c00 * u0 * u0 + c11 * u1 * u1 + c22 * u2 * u2  # u^T adj(A) u
        q += 2.0 * (c01 * u0 * u1 + c02 * u0 * u2 + c12 * u1 * u2)
        return math.sqrt(det / q)
    return float(_vtr_svd(J, np.array([[u0], [u1], [u2]]))[0])


def normalised_vtr(beta: np.ndarray, beta_max: np.ndarray) -> np.ndarray:
    """Normalised VTR (paper Sec. II, after Eq. 6): ``beta_i / beta_i_max`` [-], per axis.

    Makes the thresholds d_i, Delta_i of Eq. 5 robot-independent (like the normalised manipulability of
    the paper's [17]). ``beta_max`` (3,) [m/rad] is the per-axis maximum achievable VTR of the arm, in
    practice estimated once per arm by :func:`estimate_beta_max`; since a sampled maximum can only
    under-estimate the true one, the result can exceed 1 slightly and is deliberately not clipped.

    Args:
        beta: VTR (..., 3) [m/rad] from :func:`vtr_axes`.
        beta_max: per-axis maximum (3,) [m/rad], positive and finite (as returned by estimate_beta_max).

    Returns:
        beta / beta_max, same shape as beta [-].
    """
    return np.divide(beta, beta_max)


def estimate_beta_max(
    jacobian_fn: Callable[[np.ndarray], np.ndarray],
    lower: np.ndarray,
    upper: np.ndarray,
    n: int = 20000,
    seed: int = 0,
) -> np.ndarray:
    """Estimate the per-axis maximum VTR ``beta_i_max`` of an arm by sampling its joint box (Sec. II).

    Draws ``n`` joint vectors uniformly in ``[lower, upper]`` (seeded, reproducible) and returns
    ``max_q beta_i(J(q))`` for i = x, y, z (Eq. 4), the normaliser of :func:`normalised_vtr`. A sampled
    maximum under-estimates the true one (by little for a smooth beta and n of the order of 10^4).

    Args:
        jacobian_fn: q (N,) [rad] -> linear Jacobian J (3, N) [m/rad] in the frame of interest. With
            ``ArmKinematics`` use ``lambda q: kin.jacobian(q)[1]``.
        lower: joint lower limits (N,) [rad], finite.
        upper: joint upper limits (N,) [rad], finite, >= lower.
        n: number of samples, >= 1.
        seed: seed of ``numpy.random.default_rng``.

    Returns:
        beta_max (3,) [m/rad], positive.

    Raises:
        InvalidParameter: bad limits or n, or an axis along which the arm never transmits (beta_max = 0).
    """
    lower = np.asarray(lower, dtype=float)
    upper = np.asarray(upper, dtype=float)
    if lower.ndim != 1 or lower.shape != upper.shape:
        raise InvalidParameter(f"lower/upper must be 1-D of equal shape; got {lower.shape} and {upper.shape}")
    if not (np.isfinite(lower).all() and np.isfinite(upper).all() and (upper >= lower).all()):
        raise InvalidParameter(
            "joint limits must be finite with upper >= lower; "
            f"got lower={lower.tolist()}, upper={upper.tolist()}"
        )
    if int(n) != n or n < 1:
        raise InvalidParameter(f"n must be a positive integer; got {n!r}")
    rng = np.random.default_rng(seed)
    qs = rng.uniform(lower, upper, size=(int(n), lower.shape[0]))  # (n, N) [rad]
    best = np.zeros(3)
    beta = np.empty(3)
    for q in qs:
        vtr_axes(np.asarray(jacobian_fn(q), dtype=float), out=beta)
        np.maximum(best, beta, out=best)
    if not (best > 0.0).all():
        raise InvalidParameter(
            f"the arm never transmits velocity along some axis over {n} samples: "
            f"beta_max = {best.tolist()} [m/rad]"
        )
    return best


def limit_weighted_vtr(J: np.ndarray, q: np.ndarray, lower: np.ndarray, upper: np.ndarray, sign: np.ndarray,
                       margin: float) -> np.ndarray:
    """The VTR along x, y, z of the Jacobian with each joint's column weighted by its room to its limit in the
    direction the command needs (an option beside the paper's Eq. 3-4, which reads only J: an arm held at a
    joint limit keeps a high VTR along a direction it cannot move in, and the base never takes over).

    Per axis i with commanded sign s_i (of the operator's force f_i; 0: no command), the least-norm joint
    velocity that moves the hand along s_i e_i is ``qd = J^+ s_i e_i`` [rad/s per m/s]; joint j moves toward
    its upper limit if qd_j > 0, its lower one if qd_j < 0, and its room that way is ``r_j = upper_j - q_j`` or
    ``q_j - lower_j`` [rad]. With the weight ``h_j = clip(r_j / margin, 0, 1)`` [-] (joint-limit weighting as in
    the weighted least-norm methods, Chan and Dubey, IEEE Trans. Robot. Autom. 11(2), 1995) and
    ``H_i = diag(h)``::

        beta_i = (((J H_i)(J H_i)^T)^-1)_ii^(-1/2)        [m/rad]     (Eq. 4 of J H_i)

    ``beta_i`` equals the paper's Eq. 4 value when no joint is within `margin` [rad] of its limit the way it
    must move (or s_i = 0), and never exceeds it (H_i <= I shrinks the ellipsoid); a joint at its limit drops
    out, so an arm whose remaining joints cannot move the hand along s_i e_i gets beta_i = 0 and, by Eq. 5,
    the base takes that axis.

    Args: J (3, N) [m/rad]; q, lower, upper (N,) [rad]; sign (3,) in {-1, 0, 1} (any real: its sign is used);
    margin > 0 [rad]. Returns beta (3,) [m/rad], finite, >= 0.
    """
    J = check_jacobian(J)
    q, lo, hi = (np.asarray(x, dtype=float) for x in (q, lower, upper))
    if not (q.shape == lo.shape == hi.shape == (J.shape[1],)):
        raise InvalidParameter(f"q, lower, upper must have shape ({J.shape[1]},); got {q.shape}, {lo.shape}, "
                               f"{hi.shape}")
    if not (math.isfinite(margin) and margin > 0):
        raise InvalidParameter(f"margin must be finite and > 0 [rad]; got {margin}")
    s = np.sign(np.asarray(sign, dtype=float).reshape(3))
    beta = vtr_axes(J).copy()
    Jp = np.linalg.pinv(J)  # (N, 3)
    for i in range(3):
        if s[i] == 0:
            continue
        qd = Jp[:, i] * s[i]
        room = np.where(qd > 0, hi - q, np.where(qd < 0, q - lo, np.inf))
        h = np.clip(room / margin, 0.0, 1.0)
        if np.all(h >= 1.0):
            continue
        beta[i] = _vtr_svd(J * h[None, :], np.eye(3)[:, i:i + 1])[0]
    return beta


def commanded_sign(v: np.ndarray, threshold: float) -> np.ndarray:
    """The direction commanded along x, y, z (the `sign` of `limit_weighted_vtr`): sign(v_i) where |v_i| > threshold,
    else 0 (no command along that axis: its beta stays the paper's). v (3,) is the operator's force [N] or velocity
    [m/s] in the Jacobian's frame; threshold >= 0 in v's unit (a dead band, so that noise on an axis the operator does
    not drive cannot flip its beta). Returns (3,) in {-1, 0, 1}."""
    v = np.asarray(v, dtype=float).reshape(3)
    if not (math.isfinite(threshold) and threshold >= 0):
        raise InvalidParameter(f"threshold must be finite and >= 0; got {threshold}")
    return np.where(np.abs(v) > threshold, np.sign(v), 0.0)


def reach_weighted_vtr(J: np.ndarray, q: np.ndarray, lower: np.ndarray, upper: np.ndarray, f: np.ndarray,
                       q_eq: np.ndarray, k: np.ndarray, sign: np.ndarray, margin: float) -> np.ndarray:
    """The VTR along x, y, z of the Jacobian with each joint's column weighted by the room the joint has left the
    way the operator's push drives it under the TPO joint admittance (Eq. 7): an option beside the paper's Eq. 4
    (which reads only J) for an arm that cannot move further although its VTR is high.

    In steady state Eq. 7 holds joint j where its spring balances the push, ``q*_j = q_eq_j + tau_j / K_j`` with
    ``tau = J^T f`` [Nm] (Eq. 10 with W = I), or at its limit if that is nearer (K_j = 0: at its limit). Its room
    is ``r_j = sign(tau_j) (q*_j - q_j)`` [rad] (<= 0 once there), its weight ``h_j = clip(r_j / margin, 0, 1)``
    (1 for a joint the push does not drive, tau_j = 0), and along each commanded axis (sign_i != 0, as in
    `limit_weighted_vtr`)::

        beta_i = (((J H)(J H)^T)^-1)_ii^(-1/2),   H = diag(h)        [m/rad]     (Eq. 4 of J H)

    while an axis not commanded keeps Eq. 4's value. So beta never exceeds Eq. 4's; while every joint still has
    `margin` of room it equals it; where the arm has settled against its springs and limits (the hand held short
    of where the operator pushes it) it falls to 0 along the commanded axes, and by Eq. 5 the base takes them.

    Args: J (3, N) [m/rad] and f (3,) [N] in the same frame; q, lower, upper, q_eq (N,) [rad]; k (N,) [Nm/rad] >= 0;
    sign (3,) (its sign is used); margin > 0 [rad]. Returns beta (3,) [m/rad], finite, >= 0.
    """
    J = check_jacobian(J)
    n = J.shape[1]
    q, lo, hi, qe, kk = (np.asarray(x, dtype=float).reshape(-1) for x in (q, lower, upper, q_eq, k))
    if not all(x.shape == (n,) for x in (q, lo, hi, qe, kk)):
        raise InvalidParameter(f"q, lower, upper, q_eq, k must have shape ({n},)")
    f = np.asarray(f, dtype=float).reshape(3)
    if not (np.isfinite(f).all() and np.isfinite(kk).all() and (kk >= 0).all()):
        raise InvalidParameter(f"f must be finite and k finite and >= 0; got f={f.tolist()}, k={kk.tolist()}")
    if not (math.isfinite(margin) and margin > 0):
        raise InvalidParameter(f"margin must be finite and > 0 [rad]; got {margin}")
    s = np.sign(np.asarray(sign, dtype=float).reshape(3))
    beta = vtr_axes(J).copy()
    if not s.any():
        return beta
    tau = J.T @ f
    with np.errstate(divide="ignore", invalid="ignore"):
        spring = np.where(kk > 0, qe + tau / np.where(kk > 0, kk, 1.0), np.where(tau > 0, hi, lo))
    settle = np.clip(spring, lo, hi)
    h = np.where(tau == 0, 1.0, np.clip(np.sign(tau) * (settle - q) / margin, 0.0, 1.0))
    if np.all(h >= 1.0):
        return beta
    held = vtr_axes(J * h[None, :])
    return np.where(s != 0, np.minimum(held, beta), beta)


class PushStall:
    """The blocked-arm option "stall" for one arm: the operator pushes as hard as they can and the hand gets no
    further. An option beside the paper's Eq. 4 (which reads only J): an arm held short of where it is pushed, at a
    joint limit or by its admittance springs (Eq. 7), keeps a high VTR along the push, so by Eq. 5 the base never
    takes over. Latched (`step` returns True) once, for `hold_s` [s] on end, the push is at least `f_on` [N] and the
    hand, by the arm's own joints (its position in the arm's base frame, torso_2, which the base does not move),
    has got no further along the push than `v_stall * hold_s` [m] past the furthest point it had reached: its
    progress, not its speed, so a hand that swings about where it is held (an arm stretched at the edge of its
    workspace, shaking under the push) is held as well as one at rest. Released when the push falls below `f_off`
    [N] or turns by more than 60 deg from its direction at the latch. While latched, beta is 0 on every axis and
    Eq. 5 gives the push to the base. The arm, no longer driven, stays stalled, so the latch does not flip tick to
    tick: it holds until the operator eases off (the base has brought the hand near) or pushes another way. A hand
    held at its target by a steady push below `f_on` is never latched.

    The base blocked too (`base_s` > 0, and `step` given the base's pose): while latched, once the pelvis (in world)
    has got no further along the push than `v_stall * base_s` [m] for `base_s` [s] (at the end of the squat's range,
    its motion into a wall cut by the robot side), the latch lets go and the push goes back to Eq. 4's beta (the
    arm); it does not latch again until the push eases below `f_off` or turns. Without this the two wait on each other
    for as long as the operator pushes."""

    COS_TURN = 0.5  # cos 60 deg

    def __init__(self, f_on: float, f_off: float, v_stall: float, hold_s: float, base_s: float = 0.0) -> None:
        if not (math.isfinite(f_on) and 0 < f_off <= f_on):
            raise InvalidParameter(f"need 0 < f_off <= f_on [N]; got f_on={f_on}, f_off={f_off}")
        if not (v_stall >= 0 and hold_s >= 0 and base_s >= 0):
            raise InvalidParameter(f"v_stall [m/s], hold_s and base_s [s] must be >= 0; got {v_stall}, {hold_s}, "
                                   f"{base_s}")
        self.f_on, self.f_off, self.v_stall, self.hold_s, self.base_s = f_on, f_off, v_stall, hold_s, base_s
        self.reset()

    def reset(self) -> None:
        self.refused: np.ndarray | None = None  # the push's direction when the latch let go for a blocked base
        self.since: float | None = None  # [s] when the hand last got further along the push
        self.u: np.ndarray | None = None  # the push's direction then (unit)
        self.best = 0.0  # [m] the furthest the hand had got along u
        self.at: np.ndarray | None = None  # the push's direction at the latch (unit), None: not latched
        self.u_world: np.ndarray | None = None  # while latched: the push's direction at the latch, in world
        self.base_best = 0.0  # [m] the furthest the pelvis had got along u_world
        self.base_since = 0.0  # [s] when it last got further

    def step(self, t: float, f: np.ndarray, p_hand: np.ndarray,
             base: tuple[np.ndarray, np.ndarray] | None = None) -> bool:
        """At time t [s], the operator's force f (3,) [N] and the hand's position by the arm's joints p_hand (3,)
        [m], in one frame (torso_2): whether the arm is latched blocked. base: (R, p) the rotation of torso_2 in
        world (3, 3) and the pelvis position in world (3,) [m], for the base-blocked release (None: not checked)."""
        f, p = np.asarray(f, dtype=float).reshape(3), np.asarray(p_hand, dtype=float).reshape(3)
        n = float(np.linalg.norm(f))
        if self.refused is not None:  # let go for a blocked base: not again until the push eases or turns
            if n >= self.f_off and float(f @ self.refused) >= self.COS_TURN * n:
                return False
            self.refused = None
        if self.at is not None:
            if n < self.f_off or float(f @ self.at) < self.COS_TURN * n:
                self.reset()
            elif base is not None and self.base_s > 0 and self._base_blocked(t, base):
                at = self.at
                self.reset()
                self.refused = at
            return self.at is not None
        if n < self.f_on or (self.u is not None and float(f @ self.u) < self.COS_TURN * n):
            self.reset()  # not pushing hard, or pushing another way: no stall
            return False
        if self.u is None or float(p @ self.u) > self.best + self.v_stall * self.hold_s:
            self.since, self.u = t, f / n  # the hand got further: the clock starts over from here
            self.best = float(p @ self.u)
        elif t - self.since >= self.hold_s:
            self.at = f / n
        return self.at is not None

    def _base_blocked(self, t: float, base: tuple[np.ndarray, np.ndarray]) -> bool:
        """While latched: whether the pelvis has got no further along the push (in world) for base_s."""
        R, p_base = base
        if self.u_world is None:
            self.u_world = np.asarray(R, dtype=float) @ self.at
            self.base_best, self.base_since = float(np.asarray(p_base, dtype=float) @ self.u_world), t
            return False
        x = float(np.asarray(p_base, dtype=float) @ self.u_world)
        if x > self.base_best + self.v_stall * self.base_s:
            self.base_best, self.base_since = x, t
            return False
        return t - self.base_since >= self.base_s
