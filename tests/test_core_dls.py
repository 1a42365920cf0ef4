"""Properties of the damped least squares of the Cartesian mode (paper Eq. 12): locoman.core.dls."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from locoman.core.dls import DlsParams, cartesian_mode_step, dls_damping, dls_velocity
from locoman.core.errors import InvalidParameter

SETTINGS = settings(max_examples=150, deadline=None)
jacobians = st.integers(3, 8).flatmap(lambda n: arrays(float, (3, n), elements=st.floats(-2.0, 2.0)))
vec3 = arrays(float, 3, elements=st.floats(-1.0, 1.0))
P = DlsParams(lambda_max=0.05, eps=0.05)


def smin(J):
    return np.linalg.svd(J, compute_uv=False)[-1]


@SETTINGS
@given(jacobians, vec3)
def test_equals_the_pseudo_inverse_far_from_singularity(J, xdot):
    """s_min >= eps: no damping, qdot = J^+ xdot (minimum-norm exact solution, J qdot = xdot)."""
    assume(smin(J) >= P.eps)
    res = dls_velocity(J, xdot, P)
    assert res.lambda_sq == 0.0
    np.testing.assert_allclose(res.qdot, np.linalg.pinv(J) @ xdot, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(J @ res.qdot, xdot, atol=1e-10)


@SETTINGS
@given(jacobians, vec3)
def test_equals_the_damped_normal_equations(J, xdot):
    """qdot = J^T (J J^T + lambda^2 I)^-1 xdot with the scheduled lambda (SVD form = textbook form)."""
    res = dls_velocity(J, xdot, P)
    assume(res.lambda_sq > 0.0 or smin(J) > 1e-6)
    ref = J.T @ np.linalg.solve(J @ J.T + res.lambda_sq * np.eye(3), xdot)
    np.testing.assert_allclose(res.qdot, ref, rtol=1e-7, atol=1e-9)


@SETTINGS
@given(jacobians, vec3, st.sampled_from([1, 2]), st.floats(1e-9, 1.0))
@example(J=np.diag([0.25, 0.0, 0.0]), xdot=np.full(3, 5.2566357e-163), rank_cut=1, shrink=1.0)  # (CI drew it)
def test_bounded_at_and_near_singularity(J, xdot, rank_cut, shrink):
    """Singular or nearly singular J: finite qdot with |qdot| <= |xdot| / (2 lambda) (each s / (s^2 + l^2)
    <= 1 / (2 l)), lambda^2 -> lambda_max^2 as s_min -> 0. Both bounds allow 1e-12 absolute: for an xdot of 5e-163
    numpy's norm underflows to 0 while qdot's is 2e-162."""
    U, s, Vt = np.linalg.svd(J, full_matrices=False)
    s[3 - rank_cut :] *= shrink * (s[3 - rank_cut :] > 0)
    s[3 - rank_cut :] = np.minimum(s[3 - rank_cut :], 0.5 * P.eps)
    Js = (U * s) @ Vt
    res = dls_velocity(Js, xdot, P)
    assert np.all(np.isfinite(res.qdot))
    assert res.lambda_sq > 0.0
    bound = np.linalg.norm(xdot) / (2 * np.sqrt(res.lambda_sq))
    assert np.linalg.norm(res.qdot) <= bound * (1 + 1e-9) + 1e-12
    exact = (U * np.r_[s[: 3 - rank_cut], np.zeros(rank_cut)]) @ Vt
    res0 = dls_velocity(exact, xdot, P)
    assert res0.lambda_sq == pytest.approx(P.lambda_max**2, rel=1e-6)
    assert np.linalg.norm(res0.qdot) <= np.linalg.norm(xdot) / (2 * P.lambda_max) * (1 + 1e-9) + 1e-12


def test_zero_and_short_jacobians_are_finite():
    """J = 0 gives qdot = 0; N < 3 joints gives s_min = 0 and full damping; lambda_max = 0 is the pinv."""
    assert np.all(dls_velocity(np.zeros((3, 7)), np.ones(3), P).qdot == 0.0)
    res = dls_velocity(np.ones((3, 2)), np.ones(3), P)
    assert res.s_min == 0.0 and res.lambda_sq == pytest.approx(P.lambda_max**2)
    J = np.zeros((3, 7))
    J[0, 0] = J[1, 1] = 1.0
    res = dls_velocity(J, np.array([1.0, 2.0, 3.0]), DlsParams(lambda_max=0.0, eps=0.05))
    np.testing.assert_allclose(res.qdot[:2], [1.0, 2.0])
    assert np.all(res.qdot[2:] == 0.0)


@SETTINGS
@given(st.floats(0.0, 1.0), st.floats(0.0, 1.0))
def test_damping_schedule(a, b):
    """lambda^2 is lambda_max^2 at s_min = 0, 0 for s_min >= eps, continuous at eps, non-increasing."""
    assert dls_damping(0.0, P) == pytest.approx(P.lambda_max**2)
    assert dls_damping(P.eps, P) == 0.0 and dls_damping(2 * P.eps, P) == 0.0
    assert dls_damping(P.eps * (1 - 1e-9), P) <= 3e-9 * P.lambda_max**2
    lo, hi = sorted((a * 2 * P.eps, b * 2 * P.eps))
    assert dls_damping(lo, P) >= dls_damping(hi, P)


def test_cartesian_mode_step_splits_tracks_and_limits():
    """Eq. 12 split is exact, the arm tracks W xdot* far from singularity, and joint limits hold."""
    rng = np.random.default_rng(2)
    J = rng.standard_normal((3, 7))
    w = np.array([1.0, 0.5, 0.0])
    xdot_star = np.array([0.1, -0.2, 0.3])
    q = np.zeros(7)
    lim = np.full(7, np.inf)
    out = cartesian_mode_step(J, w, xdot_star, q, 1e-3, -lim, lim, lim, P)
    np.testing.assert_array_equal(out.xdot + out.nu, xdot_star)
    np.testing.assert_allclose(J @ out.joints.qd_ref, w * xdot_star, atol=1e-12)
    np.testing.assert_allclose(out.joints.q_ref, 1e-3 * out.joints.qd_ref)
    tight = cartesian_mode_step(
        J, w, 100 * xdot_star, q, 0.1, np.full(7, -1e-3), np.full(7, 1e-3), np.full(7, 0.5), P
    )
    assert np.all(np.abs(tight.joints.q_ref) <= 1e-3) and np.all(np.abs(tight.joints.qd_ref) <= 0.5)
    assert tight.joints.limited


@pytest.mark.parametrize(
    ("kw", "pattern"), [({"lambda_max": -1.0}, "lambda_max"), ({"eps": 0.0}, "eps"), ({"eps": np.inf}, "eps")]
)
def test_invalid_parameters_are_rejected(kw, pattern):
    """lambda_max >= 0 and eps > 0, finite."""
    with pytest.raises(InvalidParameter, match=pattern):
        DlsParams(**kw)


def test_non_finite_jacobian_is_rejected():
    """A NaN Jacobian raises InvalidParameter rather than returning NaN joint velocities."""
    J = np.ones((3, 7))
    J[2, 3] = np.nan
    with pytest.raises(InvalidParameter):
        dls_velocity(J, np.ones(3), P)


def _rot(axis, angle):
    """Rodrigues: the rotation by `angle` [rad] about the unit `axis`."""
    k = np.asarray(axis, dtype=float)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def test_held_rotation_rate_turns_the_hand_back_to_where_the_hold_began():
    """held_rotation_rate: -gain times the rotation vector from the hold [rad/s]; no rotation, nothing."""
    from locoman.core.dls import held_rotation_rate

    R0 = _rot(np.array([0.3, 0.5, 0.8]) / np.linalg.norm([0.3, 0.5, 0.8]), 0.7)
    y, x = np.array([0.0, 1.0, 0.0]), np.array([1.0, 0.0, 0.0])
    np.testing.assert_allclose(held_rotation_rate(R0, R0, 5.0), np.zeros(3), atol=1e-12)
    np.testing.assert_allclose(held_rotation_rate(_rot(y, 0.2) @ R0, R0, 5.0), -1.0 * y, atol=1e-12)
    np.testing.assert_allclose(held_rotation_rate(_rot(x, -2.5) @ R0, R0, 2.0), 5.0 * x, atol=1e-12)


def test_the_hold_rows_track_the_angular_velocity_beside_the_linear_one():
    """cartesian_mode_step with `hold` (J_w, omega): on a 6-joint arm (the 6 x 6 task of full rank, no damping)
    both the linear velocity W xd* and the angular velocity omega are met (J_w qdot = omega); without it, the
    least-norm qdot turns the hand."""
    rng = np.random.default_rng(3)
    n = 6
    J, Jw = rng.normal(size=(3, n)), rng.normal(size=(3, n))
    lim = np.full(n, 10.0)
    p = DlsParams(lambda_max=0.0, eps=0.01)
    w, xd, omega = np.array([1.0, 0.5, 1.0]), np.array([0.1, -0.2, 0.05]), np.array([0.3, 0.0, -0.1])
    qd = cartesian_mode_step(J, w, xd, np.zeros(n), 0.004, -lim, lim, lim, p, hold=(Jw, omega)).joints.qd_ref
    np.testing.assert_allclose(J @ qd, w * xd, atol=1e-9)
    np.testing.assert_allclose(Jw @ qd, omega, atol=1e-9)
    free = cartesian_mode_step(J, w, xd, np.zeros(n), 0.004, -lim, lim, lim, p).joints.qd_ref
    np.testing.assert_allclose(J @ free, w * xd, atol=1e-9)
    assert np.linalg.norm(Jw @ free - omega) > 1e-3
