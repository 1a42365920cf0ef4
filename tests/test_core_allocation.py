"""Properties of the arm/base allocation (paper Eq. 10-13, Sec. IV-B): locoman.core.allocation."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from locoman.core.allocation import (
    arm_torque,
    average_base,
    base_velocity_from_force,
    bimanual_weights,
    check_diag_gain,
    object_velocity,
    split_velocity,
)
from locoman.core.errors import InvalidParameter

SETTINGS = settings(max_examples=300, deadline=None)

unit = st.floats(0.0, 1.0)
w3 = arrays(float, 3, elements=unit) | st.sampled_from([np.zeros(3), np.ones(3), np.array([0.5, 0.0, 1.0])])
vec3 = arrays(float, 3, elements=st.floats(-1e6, 1e6))
wide3 = arrays(float, 3, elements=st.floats(-1e300, 1e300))
gains = arrays(float, 3, elements=st.floats(1e-3, 1e3))
jacobians = st.integers(1, 8).flatmap(lambda n: arrays(float, (3, n), elements=st.floats(-2.0, 2.0)))


@SETTINGS
@given(w3, wide3)
def test_cartesian_split_sums_exactly_to_the_command(w, xdot_star):
    """Eq. 12: arm part + base part == xdot* bit-exactly, and each part is W xdot* / (I - W) xdot*."""
    xdot, nu = split_velocity(w, xdot_star)
    np.testing.assert_array_equal(xdot + nu, xdot_star)
    # relative, with a floor for subnormal commands (4 eps of 5e-324 is 0)
    tol = 4 * np.finfo(float).eps * np.abs(xdot_star) + 4 * np.finfo(float).smallest_subnormal
    assert np.all(np.abs(xdot - w * xdot_star) <= tol)
    assert np.all(np.abs(nu - (1 - w) * xdot_star) <= tol)


@SETTINGS
@given(w3, vec3, gains)
def test_force_mode_split_recovers_the_force(w, f, k_nu):
    """Eq. 10-11: W f + nu / K_nu == f (the force goes to the arm or the base, none is lost)."""
    nu = base_velocity_from_force(w, f, k_nu)
    np.testing.assert_allclose(w * f + nu / k_nu, f, rtol=1e-14, atol=1e-9)


@SETTINGS
@given(jacobians, w3, vec3)
def test_arm_torque_is_J_transpose_W_f(J, w, f):
    """Eq. 10 equals the matrix form J^T diag(w) f; w = 1 gives Eq. 8 (J^T f), w = 0 gives no torque."""
    np.testing.assert_allclose(arm_torque(J, w, f), J.T @ np.diag(w) @ f, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(arm_torque(J, np.ones(3), f), J.T @ f, rtol=1e-12, atol=1e-9)
    assert np.all(arm_torque(J, np.zeros(3), f) == 0.0)


@SETTINGS
@given(jacobians, w3, vec3, st.integers(0, 2**31))
def test_arm_torque_does_the_virtual_work_of_the_weighted_force(J, w, f, seed):
    """Power balance: tau . qdot == (W f) . (J qdot) for any joint velocity (duality of Eq. 10)."""
    qdot = np.random.default_rng(seed).standard_normal(J.shape[1])
    lhs = arm_torque(J, w, f) @ qdot
    rhs = (w * f) @ (J @ qdot)
    assert lhs == pytest.approx(rhs, rel=1e-9, abs=1e-6)


def test_weights_route_force_and_velocity():
    """w = 1 keeps everything on the arm (nu = 0); w = 0 sends everything to the base (nu = K_nu f)."""
    f = np.array([2.0, -4.0, 6.0])
    k = np.array([0.1, 0.2, 0.3])
    assert base_velocity_from_force(np.ones(3), f, k).tolist() == [0.0, 0.0, 0.0]
    np.testing.assert_allclose(base_velocity_from_force(np.zeros(3), f, k), k * f)
    xdot, nu = split_velocity(np.array([1.0, 0.0, 0.5]), f)
    assert xdot.tolist() == [2.0, 0.0, 3.0] and nu.tolist() == [0.0, -4.0, 3.0]


@SETTINGS
@given(vec3, gains)
def test_object_velocity_is_K_cart_f(f, k):
    """Eq. 13: xdot* = K_cart f, component-wise for the diagonal K_cart."""
    np.testing.assert_allclose(object_velocity(f, k), np.diag(k) @ f, rtol=1e-15)


@SETTINGS
@given(w3, w3)
def test_bimanual_weight_is_the_worse_arm_per_axis(wl, wr):
    """Object held by both arms: w = per-axis min (<= each arm's, equal to one of them, symmetric)."""
    w = bimanual_weights(wl, wr)
    assert np.all(w <= wl) and np.all(w <= wr)
    assert np.all((w == wl) | (w == wr))
    np.testing.assert_array_equal(w, bimanual_weights(wr, wl))


@SETTINGS
@given(vec3, vec3)
def test_base_command_is_the_average_over_arms(a, b):
    """Sec. IV-B: the base command is the mean of the two arms' nu (and equal inputs pass through)."""
    np.testing.assert_allclose(average_base(a, b), (a + b) / 2, rtol=1e-15)
    np.testing.assert_array_equal(average_base(a, a), a)


def test_check_diag_gain_accepts_the_diagonal_forms():
    """Scalar, (3,) and diagonal (3, 3) gains are accepted and returned as a read-only (3,)."""
    for k in (0.5, [0.5, 0.5, 0.5], np.diag([0.5, 0.5, 0.5])):
        g = check_diag_gain("K_nu", k)
        assert g.tolist() == [0.5, 0.5, 0.5]
        with pytest.raises(ValueError):
            g[0] = 1.0


@pytest.mark.parametrize(
    ("k", "pattern"),
    [
        (np.ones((3, 3)), "diagonal"),
        ([1.0, -1.0, 1.0], ">= 0"),
        ([1.0, np.nan, 1.0], "finite"),
        ([1.0, 2.0], "shape"),
    ],
)
def test_check_diag_gain_rejects_invalid_gains(k, pattern):
    """Off-diagonal, negative, non-finite or mis-shaped gains are rejected with the evidence."""
    with pytest.raises(InvalidParameter, match=pattern):
        check_diag_gain("K_nu", k, "[(m/s)/N]")
