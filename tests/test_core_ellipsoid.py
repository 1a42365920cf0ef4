"""Properties of the manipulability ellipsoid for display (paper Eq. 1): locoman.core.ellipsoid."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from locoman.core.ellipsoid import manipulability_ellipsoid
from locoman.core.errors import InvalidParameter
from locoman.core.vtr import vtr_axes

SETTINGS = settings(max_examples=200, deadline=None)
jacobians = st.integers(1, 8).flatmap(lambda n: arrays(float, (3, n), elements=st.floats(-2.0, 2.0)))


def check_rotation(R: np.ndarray) -> None:
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)


@SETTINGS
@given(jacobians)
def test_radii_squared_are_the_eigenvalues_and_axes_a_rotation(J):
    """radii^2 = eig(J J^T) (descending), axes orthonormal and right-handed, J J^T = R diag(r^2) R^T."""
    e = manipulability_ellipsoid(J)
    A = J @ J.T
    lam = np.sort(np.linalg.eigvalsh(A))[::-1]
    scale = max(np.abs(A).max(), 1e-300)
    np.testing.assert_allclose(e.radii**2, np.clip(lam, 0, None), rtol=0, atol=1e-12 * scale + 1e-300)
    assert np.all(np.diff(e.radii) <= 0) and np.all(e.radii >= 0) and np.all(np.isfinite(e.radii))
    check_rotation(e.axes)
    np.testing.assert_allclose(e.axes @ np.diag(e.radii**2) @ e.axes.T, A, atol=1e-12 * scale + 1e-300)


@SETTINGS
@given(jacobians)
def test_axes_are_eigenvectors(J):
    """Each axis column k satisfies J J^T a_k = r_k^2 a_k."""
    e = manipulability_ellipsoid(J)
    A = J @ J.T
    scale = max(np.abs(A).max(), 1e-300)
    for k in range(3):
        np.testing.assert_allclose(A @ e.axes[:, k], e.radii[k] ** 2 * e.axes[:, k], atol=1e-12 * scale)


def test_rank_deficient_gives_zero_radii_never_nan():
    """Rank 2, rank 1, N < 3 and J = 0: the lost radii are exactly 0 (J = 0: identity axes), no NaN."""
    rng = np.random.default_rng(0)
    cases = {
        2: rng.standard_normal((3, 2)) @ rng.standard_normal((2, 7)),
        1: np.outer(rng.standard_normal(3), rng.standard_normal(7)),
        0: np.zeros((3, 7)),
    }
    for rank, J in cases.items():
        e = manipulability_ellipsoid(J)
        assert np.all(np.isfinite(e.radii)) and np.all(np.isfinite(e.axes))
        assert np.all(e.radii[rank:] <= 1e-15 * max(e.radii[0], 1.0))
        check_rotation(e.axes)
    e = manipulability_ellipsoid(rng.standard_normal((3, 1)))
    assert e.radii[1] == 0.0 and e.radii[2] == 0.0
    check_rotation(e.axes)
    assert manipulability_ellipsoid(np.zeros((3, 7))).radii.tolist() == [0.0, 0.0, 0.0]


@SETTINGS
@given(jacobians)
def test_the_vtr_is_the_ellipsoid_extent_along_the_axes(J):
    """beta_i = 1 / sqrt(sum_k R_ik^2 / r_k^2) (Eq. 2 in the ellipsoid's own frame) for full-rank J."""
    e = manipulability_ellipsoid(J)
    if e.radii[-1] < 1e-3:
        return
    beta = 1 / np.sqrt(((e.axes / e.radii) ** 2).sum(axis=1))
    np.testing.assert_allclose(beta, vtr_axes(J), rtol=1e-9)


def test_invalid_jacobian_raises():
    """Non-finite or mis-shaped J is rejected."""
    J = np.ones((3, 7))
    J[0, 0] = np.nan
    with pytest.raises(InvalidParameter):
        manipulability_ellipsoid(J)
    with pytest.raises(InvalidParameter):
        manipulability_ellipsoid(np.ones((2, 7)))
