"""Manipulability ellipsoid of a linear Jacobian, for display (paper Eq. 1, Fig. 3 and Fig. 5).

The ellipsoid ``{u : u^T (J J^T)^-1 u <= 1}`` (Eq. 1) has its principal axes along the eigenvectors of
``J J^T`` and radii ``sqrt(lambda_k)`` [m/rad], the singular values of J. We compute both from the SVD of
J (3 x N), ``J = U S V^T``: U's columns are the eigenvectors of ``J J^T`` and S holds the radii directly,
which is more accurate for the small radii than taking square roots of eigenvalues of ``J J^T`` (and
never gives the square root of a slightly negative rounding error). A rank-deficient J gives radius 0
along the lost direction, never NaN.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from locoman.core.vtr import check_jacobian

__all__ = ["Ellipsoid", "manipulability_ellipsoid"]


class Ellipsoid(NamedTuple):
    """Manipulability ellipsoid in the frame of J."""

    radii: np.ndarray  # (3,) [m/rad], descending, >= 0
    axes: np.ndarray  # (3, 3) rotation (det +1): column k is the unit axis of radius k, in J's frame


def manipulability_ellipsoid(J: np.ndarray) -> Ellipsoid:
    """Radii and axes of the manipulability ellipsoid of J (Eq. 1), for the panel.

    Args:
        J: linear Jacobian (3, N) [m/rad], finite.

    Returns:
        :class:`Ellipsoid`: radii (3,) = sqrt(eigenvalues of J J^T), descending [m/rad], and axes (3, 3), a
        right-handed rotation matrix whose columns are the matching eigenvectors (their signs are
        arbitrary; the last column is flipped if needed to make det = +1).

    Raises:
        InvalidParameter: J is not (3, N) or holds NaN/inf.
    """
    J = check_jacobian(J)
    scale = float(np.abs(J).max()) if J.size else 0.0
    if scale == 0.0:
        return Ellipsoid(np.zeros(3), np.eye(3))
    U, s, _ = np.linalg.svd(J / scale, full_matrices=True)  # U (3, 3), s (min(3, N),), descending
    radii = np.zeros(3)
    radii[: s.shape[0]] = s * scale
    if np.linalg.det(U) < 0.0:
        U[:, 2] = -U[:, 2]
    return Ellipsoid(radii, U)
