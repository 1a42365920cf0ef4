"""Allocation of the operator command between arm and mobile base: paper Eq. 10-13 and Sec. IV-B.

All weights are the diagonal of W (Eq. 6) as a vector ``w`` (3,) [-], and diagonal gain matrices are
given by their diagonal (3,), so ``W f`` is the element-wise ``w * f``. Every vector is in the frame of
the Jacobian the weights were computed in (torso_2 in the services); rotating the base command into the
pelvis frame is the base service's job.

Hot functions do no validation (validate gains once with :func:`check_diag_gain`).
"""

from __future__ import annotations

import numpy as np

from locoman.core.errors import InvalidParameter

__all__ = [
    "check_diag_gain",
    "arm_torque",
    "base_velocity_from_force",
    "split_velocity",
    "object_velocity",
    "bimanual_weights",
    "average_base",
]


def check_diag_gain(name: str, k, unit: str = "") -> np.ndarray:
    """Validate a diagonal gain (K_nu of Eq. 11, K_cart of Eq. 13): scalar, (3,) or diagonal (3, 3).

    Returns:
        The diagonal as a read-only float array (3,), finite and >= 0.

    Raises:
        InvalidParameter: wrong shape, off-diagonal terms, non-finite or negative entries.
    """
    a = np.asarray(k, dtype=float)
    if a.shape == ():
        a = np.full(3, float(a))
    elif a.shape == (3, 3):
        off = a - np.diag(np.diag(a))
        if np.any(off != 0.0):
            raise InvalidParameter(
                f"{name} must be diagonal (paper Eq. 11/13); got off-diagonal terms in {a.tolist()}"
            )
        a = np.diag(a).copy()
    elif a.shape != (3,):
        raise InvalidParameter(f"{name} must be a scalar, (3,) or diagonal (3, 3); got shape {a.shape}")
    if not (np.isfinite(a).all() and (a >= 0.0).all()):
        raise InvalidParameter(f"{name} must be finite and >= 0 {unit}; got {a.tolist()}")
    a.setflags(write=False)
    return a


def arm_torque(J: np.ndarray, w: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Joint torques from the weighted virtual force (paper Eq. 10): ``tau = J^T W f``.

    Args:
        J: linear Jacobian (3, N) [m/rad].
        w: weights (3,) [-] (diagonal of W, Eq. 6).
        f: virtual force (3,) [N] (Eq. 9), same frame as J.

    Returns:
        tau (N,) [Nm] (N m per rad of joint motion) for the admittance of Eq. 7.
    """
    return J.T.dot(w * f)  # (N,)


def base_velocity_from_force(w: np.ndarray, f: np.ndarray, k_nu: np.ndarray) -> np.ndarray:
    """Mobile-base reference velocity from the force (paper Eq. 11): ``nu = K_nu (I - W) f``.

    Args:
        w: weights (3,) [-].
        f: virtual force (3,) [N].
        k_nu: diagonal of K_nu (3,) [(m/s)/N].

    Returns:
        nu (3,) [m/s]. With K_nu invertible, ``W f + nu / K_nu == f`` (the force is split, not lost).
    """
    return k_nu * ((1.0 - w) * f)


def split_velocity(w: np.ndarray, xdot_star: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split a desired end-effector (or object) velocity between arm and base (paper Eq. 12).

    ``xdot = W xdot*`` (arm) and ``nu = (I - W) xdot*`` (base). The split is computed so that
    ``xdot + nu == xdot*`` holds bit-exactly in floating point (nothing of the command is lost or
    invented by rounding): per axis the larger part is formed by one multiplication (``w x`` if
    ``w >= 1/2``, else ``(1 - w) x``) and the other part as the difference, which is then exact (Sterbenz
    lemma). Each part is within ``eps * |xdot*|`` of its exact value.

    Args:
        w: weights (3,) [-] in [0, 1].
        xdot_star: desired linear velocity (3,) [m/s].

    Returns:
        (xdot (3,) [m/s] for the arm, nu (3,) [m/s] for the base).
    """
    xdot = np.where(w >= 0.5, w * xdot_star, xdot_star - (1.0 - w) * xdot_star)
    return xdot, xdot_star - xdot


def object_velocity(f: np.ndarray, k_cart: np.ndarray) -> np.ndarray:
    """Desired velocity of a bimanually held object from the operator force (paper Eq. 13).

    ``xdot* = K_cart f``; also the baseline (no-VTR) mode's base command ``xdot = K_cart f`` (Sec. IV-A).

    Args:
        f: virtual force (3,) [N].
        k_cart: diagonal of K_cart (3,) [(m/s)/N], > 0 in the paper.

    Returns:
        xdot* (3,) [m/s].
    """
    return k_cart * f


def bimanual_weights(w_left: np.ndarray, w_right: np.ndarray) -> np.ndarray:
    """W for an object held by both arms: the per-axis minimum of the two arms' weights (Sec. III, IV-B).

    The paper derives W "from the arm with the worst condition of manipulability" (Sec. III) and plots
    "the arm which has the lowest VTR at each instant" (Fig. 11). We take the worse arm *per axis*:
    ``w_i = min(w_i_left, w_i_right)``. Since w is non-decreasing in beta, with equal thresholds this is
    the weight of the arm with the lower beta_i along each axis, and in general it never asks either arm
    to move along an axis more than its own weight allows (the conservative choice for keeping a grasp).

    Args:
        w_left, w_right: weights (3,) [-] (or (..., 3)).

    Returns:
        w (3,) [-].
    """
    return np.minimum(w_left, w_right)


def average_base(nu_left: np.ndarray, nu_right: np.ndarray) -> np.ndarray:
    """Mobile-base command when both arms contribute: the average of the two ``nu`` (Sec. IV-B).

    Args:
        nu_left, nu_right: per-arm base velocities (3,) [m/s] from Eq. 11 or 12.

    Returns:
        nu (3,) [m/s] = (nu_left + nu_right) / 2.
    """
    return 0.5 * (nu_left + nu_right)
