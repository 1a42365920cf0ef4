"""Properties of the VTR (paper Eq. 1-4) and its normalisation (Sec. II): locoman.core.vtr."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from locoman.core.errors import InvalidParameter, LocomanError
from locoman.core.vtr import (
    _vtr_svd,
    check_jacobian,
    estimate_beta_max,
    normalised_vtr,
    vtr_along,
    vtr_axes,
)

SETTINGS = settings(max_examples=150, deadline=None)

finite = st.floats(-2.0, 2.0, allow_nan=False, allow_infinity=False)
jacobians = st.integers(1, 8).flatmap(lambda n: arrays(float, (3, n), elements=finite))


def well_conditioned(J: np.ndarray, cond: float = 1e3) -> bool:
    s = np.linalg.svd(J, compute_uv=False)
    return s.shape[0] == 3 and s[-1] > 1e-3 and s[0] / s[-1] < cond


def separated(J: np.ndarray) -> bool:
    """J = 0, or full rank with s_min > 1e-6 s_max.

    Near or at a singularity beta is ill-conditioned (relative accuracy ~ eps s_max / s_min, and at an
    exact singularity the value depends on rounding-level components along the lost direction), so
    invariances there hold only to that accuracy; the 1e-8 invariance tests exclude it, and singular J are
    tested for their own properties below."""
    s = np.linalg.svd(J, compute_uv=False)
    return bool(s[0] == 0.0 or (s.shape[0] == 3 and s[-1] > 1e-6 * s[0]))


def naive_beta(J: np.ndarray) -> np.ndarray:
    return np.diag(np.linalg.inv(J @ J.T)) ** -0.5


def rotation(seed: int) -> np.ndarray:
    Q, R = np.linalg.qr(np.random.default_rng(seed).standard_normal((3, 3)))
    Q = Q * np.sign(np.diag(R))
    if np.linalg.det(Q) < 0:
        Q[:, 0] = -Q[:, 0]
    return Q


def toy_arm_jacobian(q: np.ndarray) -> np.ndarray:
    """Linear Jacobian (3, 4) of a 4R arm: a yaw joint, then three pitch joints with links 0.4, 0.3, 0.2 m."""
    lengths = np.array([0.4, 0.3, 0.2])
    phi = np.cumsum(q[1:])  # absolute pitch angles (3,)
    r = lengths @ np.cos(phi)  # horizontal reach [m]
    dr = -np.cumsum((lengths * np.sin(phi))[::-1])[::-1]  # d r / d q_j, j = 1..3
    dz = np.cumsum((lengths * np.cos(phi))[::-1])[::-1]  # d z / d q_j
    c, s = np.cos(q[0]), np.sin(q[0])
    J = np.empty((3, 4))
    J[:, 0] = [-r * s, r * c, 0.0]
    J[:, 1:] = np.stack([dr * c, dr * s, dz])
    return J


@SETTINGS
@given(jacobians)
def test_closed_form_equals_inverse_for_well_conditioned_J(J):
    """Eq. 4 by the cofactor closed form equals diag(inv(J J^T))^-1/2 when J is well conditioned."""
    assume(well_conditioned(J))
    np.testing.assert_allclose(vtr_axes(J), naive_beta(J), rtol=1e-9)


@SETTINGS
@given(jacobians)
def test_fast_path_and_svd_fallback_agree(J):
    """The two implementations (closed form, scaled SVD) agree wherever J is well conditioned."""
    assume(well_conditioned(J, 1e2))
    np.testing.assert_allclose(vtr_axes(J), _vtr_svd(J, np.eye(3)), rtol=1e-9)


@SETTINGS
@given(jacobians)
def test_beta_e_i_lies_on_the_ellipsoid_surface(J):
    """beta_i e_i satisfies u^T (J J^T)^-1 u = 1 (Eq. 1 with equality, Eq. 2) for full-rank J."""
    assume(well_conditioned(J))
    Ainv = np.linalg.inv(J @ J.T)
    for i, b in enumerate(vtr_axes(J)):
        u = b * np.eye(3)[i]
        assert u @ Ainv @ u == pytest.approx(1.0, rel=1e-9)


@SETTINGS
@given(jacobians, arrays(float, 3, elements=finite))
def test_vtr_along_lies_on_the_ellipsoid_surface(J, u):
    """beta(u) u/|u| is on the ellipsoid surface (Eq. 2) for any direction u."""
    assume(well_conditioned(J) and np.linalg.norm(u) > 1e-3)
    x = vtr_along(J, u) * u / np.linalg.norm(u)
    assert x @ np.linalg.inv(J @ J.T) @ x == pytest.approx(1.0, rel=1e-9)


@SETTINGS
@given(jacobians, st.floats(1e-12, 1e6) | st.floats(-1e6, -1e-12))
def test_scaling_J_by_c_scales_beta_by_abs_c(J, c):
    """beta(c J) = |c| beta(J): the VTR is positively homogeneous, down to 1e-12 and up to 1e6."""
    assume(separated(J))
    nz = np.abs(J[J != 0])  # (subnormal entries of c J have no 1e-8 relative precision: not this property's range)
    assume(nz.size == 0 or abs(c) * nz.min() > 1e12 * np.finfo(float).tiny)
    np.testing.assert_allclose(vtr_axes(c * J), abs(c) * vtr_axes(J), rtol=1e-8, atol=0.0)


@pytest.mark.parametrize("c", [1e-150, 1e-100, 1e100, 1e150])
def test_extreme_scales_are_handled(c):
    """Scales where det(J J^T) under/overflows still give |c| beta(J) (scaled SVD fallback)."""
    J = np.random.default_rng(3).standard_normal((3, 7))
    np.testing.assert_allclose(vtr_axes(c * J), c * vtr_axes(J), rtol=1e-9)


@SETTINGS
@given(jacobians, st.randoms(use_true_random=False))
def test_permuting_columns_changes_nothing(J, rnd):
    """J J^T, hence beta, does not depend on the joint order."""
    assume(separated(J))
    perm = list(range(J.shape[1]))
    rnd.shuffle(perm)
    np.testing.assert_allclose(vtr_axes(J[:, perm]), vtr_axes(J), rtol=1e-9, atol=1e-14)


@SETTINGS
@given(jacobians, st.integers(0, 2**31))
def test_rotating_the_frame(J, seed):
    """beta along R e_i of R J equals beta along e_i of J (Eq. 2 is frame-covariant)."""
    assume(well_conditioned(J))
    R = rotation(seed)
    beta = vtr_axes(J)
    for i in range(3):
        assert vtr_along(R @ J, R[:, i]) == pytest.approx(beta[i], rel=1e-8)


@SETTINGS
@given(jacobians)
def test_vtr_along_axes_equals_vtr_axes(J):
    """Eq. 3 is Eq. 2 with u = e_i, and vtr_along ignores the length of u."""
    assume(separated(J))
    b = vtr_axes(J)
    for i in range(3):
        assert vtr_along(J, np.eye(3)[i]) == pytest.approx(b[i], rel=1e-9, abs=1e-12)
        assert vtr_along(J, 7.5 * np.eye(3)[i]) == pytest.approx(b[i], rel=1e-9, abs=1e-12)


@SETTINGS
@given(jacobians, st.sampled_from([0, 1, 2]), st.integers(0, 2**31), st.floats(1e-12, 1e6))
def test_any_J_gives_finite_nonnegative_beta(J, rank_cut, seed, scale):
    """Never NaN/inf/exception for finite J, including rank-deficient and tiny/huge scales."""
    U, s, Vt = np.linalg.svd(J, full_matrices=False)
    s[s.shape[0] - min(rank_cut, s.shape[0]) :] = 0.0  # drop the smallest singular values
    Jr = scale * rotation(seed) @ (U * s) @ Vt
    for b in (vtr_axes(Jr), [vtr_along(Jr, u) for u in np.eye(3)]):
        assert np.all(np.isfinite(b)) and np.all(np.asarray(b) >= 0.0)


def test_all_zero_J_gives_zero():
    """J = 0 (no transmission anywhere) gives beta = 0, not NaN."""
    assert vtr_axes(np.zeros((3, 7))).tolist() == [0.0, 0.0, 0.0]
    assert vtr_along(np.zeros((3, 7)), [1.0, 2.0, 3.0]) == 0.0
    assert vtr_axes(np.zeros((3, 0))).tolist() == [0.0, 0.0, 0.0]


@pytest.mark.parametrize("scale", [1e-12, 1.0, 1e6])
def test_rank_two_lost_axis_is_zero_and_others_exact(scale):
    """Rank 2 with z lost: beta_z = 0 exactly, beta_x, beta_y from the pseudo-inverse (the 2-D ellipse)."""
    J = np.random.default_rng(0).standard_normal((3, 7))
    J[2] = 0.0
    J *= scale
    b = vtr_axes(J)
    assert b[2] == 0.0
    np.testing.assert_allclose(b[:2], np.diag(np.linalg.inv(J[:2] @ J[:2].T)) ** -0.5, rtol=1e-9)


def test_rank_deficient_generic_directions_are_zero():
    """Rank 1 and rank 2 with a generic lost direction: every principal axis has a lost component -> 0."""
    rng = np.random.default_rng(1)
    rank1 = np.outer(rng.standard_normal(3), rng.standard_normal(7))
    rank2 = rng.standard_normal((3, 2)) @ rng.standard_normal((2, 7))
    for J in (rank1, rank2, rng.standard_normal((3, 1)), rng.standard_normal((3, 2))):
        assert vtr_axes(J).tolist() == [0.0, 0.0, 0.0]
    # rank 1 along x: only x transmits, with beta_x = |J row x|
    J = np.zeros((3, 7))
    J[0] = rng.standard_normal(7)
    np.testing.assert_allclose(vtr_axes(J), [np.linalg.norm(J[0]), 0.0, 0.0], rtol=1e-12)


@pytest.mark.parametrize("eps", [1e-2, 1e-3, 1e-4, 1e-6, 1e-7])
def test_near_singularity_beta_goes_continuously_to_zero(eps):
    """With the z radius eps (fallback path below 1e-3), beta_z = eps to 1e-6 relative: continuous in eps."""
    J = np.zeros((3, 7))
    J[0, 0], J[1, 1], J[2, 2] = 1.0, 0.7, eps
    R = rotation(5)
    b = vtr_axes(J)
    np.testing.assert_allclose(b, [1.0, 0.7, eps], rtol=1e-6)
    assert vtr_along(R @ J, R[:, 2]) == pytest.approx(eps, rel=1e-6)


def test_below_zero_tolerance_is_exactly_zero():
    """A transmission 1e-9 of the best one is reported as exactly 0 (ZERO_RTOL = 1e-8)."""
    J = np.zeros((3, 7))
    J[0, 0], J[1, 1], J[2, 2] = 1.0, 0.7, 1e-9
    assert vtr_axes(J)[2] == 0.0


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_J_raises_invalid_parameter(bad):
    """A non-finite Jacobian is rejected at the API boundary with the evidence, never a NaN result."""
    J = np.random.default_rng(0).standard_normal((3, 7))
    J[1, 4] = bad
    with pytest.raises(InvalidParameter, match=r"non-finite.*\(1, 4\)"):
        vtr_axes(J)
    with pytest.raises(InvalidParameter):
        vtr_along(J, [1.0, 0.0, 0.0])
    with pytest.raises(LocomanError):
        check_jacobian(J)


def test_bad_shapes_and_directions_raise():
    """Shape (3, N) is required; u must be a finite non-zero 3-vector."""
    for J in (np.zeros((2, 7)), np.zeros(21), np.zeros((3, 7, 1))):
        with pytest.raises(InvalidParameter, match="shape"):
            vtr_axes(J)
    J = np.random.default_rng(0).standard_normal((3, 7))
    for u in ([0.0, 0.0, 0.0], [np.nan, 1.0, 0.0], [1.0, 0.0]):
        with pytest.raises(InvalidParameter):
            vtr_along(J, u)


def test_out_argument_is_filled_in_place():
    """vtr_axes(J, out) writes into out and returns it (allocation-free hot loop)."""
    J = np.random.default_rng(0).standard_normal((3, 7))
    out = np.empty(3)
    assert vtr_axes(J, out) is out
    np.testing.assert_allclose(out, naive_beta(J), rtol=1e-9)


def test_estimate_beta_max_is_the_sampled_maximum_and_reproducible():
    """beta_max is the per-axis maximum over the seeded samples; normalised VTR is <= 1 on them."""
    lower, upper = np.full(4, -2.0), np.full(4, 2.0)
    bmax = estimate_beta_max(toy_arm_jacobian, lower, upper, n=400, seed=7)
    assert np.all(bmax > 0)
    np.testing.assert_array_equal(bmax, estimate_beta_max(toy_arm_jacobian, lower, upper, n=400, seed=7))
    qs = np.random.default_rng(7).uniform(lower, upper, size=(400, 4))
    betas = np.array([vtr_axes(toy_arm_jacobian(q)) for q in qs])
    np.testing.assert_array_equal(bmax, betas.max(axis=0))
    nb = normalised_vtr(betas, bmax)
    assert nb.max() <= 1.0 and nb.min() >= 0.0
    np.testing.assert_allclose(nb.max(axis=0), 1.0)


def test_estimate_beta_max_rejects_bad_input():
    """Bad limits, bad n, or an axis the arm never moves along are rejected with the evidence."""
    with pytest.raises(InvalidParameter, match="upper >= lower"):
        estimate_beta_max(toy_arm_jacobian, np.ones(4), np.zeros(4), n=10)
    with pytest.raises(InvalidParameter, match="positive integer"):
        estimate_beta_max(toy_arm_jacobian, np.zeros(4), np.ones(4), n=0)

    def planar(q):
        J = toy_arm_jacobian(q)
        J[2] = 0.0
        return J

    with pytest.raises(InvalidParameter, match="never transmits"):
        estimate_beta_max(planar, np.zeros(4), np.ones(4), n=20)


def test_limit_weighted_vtr_is_the_papers_away_from_limits_and_drops_where_a_joint_is_held():
    """limit_weighted_vtr: far from the limits (or with no command) it is Eq. 4; with the joint that moves the
    hand along +x at its limit the way it must move, beta_x falls (0 when no other joint can move the hand so),
    while -x (that joint moving away from its limit) keeps Eq. 4; it never exceeds Eq. 4 for random inputs."""
    from locoman.core.vtr import limit_weighted_vtr

    J = np.array([[0.5, 0.0, 0.0], [0.0, 0.4, 0.1], [0.0, 0.0, 0.3]])  # joint 0 alone moves x
    lo, hi = -np.ones(3), np.ones(3)
    paper = vtr_axes(J)
    np.testing.assert_allclose(limit_weighted_vtr(J, np.zeros(3), lo, hi, [1, 1, -1], 0.1), paper)
    at_hi = np.array([1.0, 0.0, 0.0])  # joint 0 at its upper limit
    np.testing.assert_allclose(limit_weighted_vtr(J, at_hi, lo, hi, [0, 1, 1], 0.1), paper)  # x not commanded
    b = limit_weighted_vtr(J, at_hi, lo, hi, [1, 0, 0], 0.1)
    assert b[0] == 0.0 and b[1:] == pytest.approx(paper[1:])
    assert limit_weighted_vtr(J, at_hi, lo, hi, [-1, 0, 0], 0.1)[0] == pytest.approx(paper[0])
    half = limit_weighted_vtr(J, np.array([0.95, 0.0, 0.0]), lo, hi, [1, 0, 0], 0.1)[0]  # 0.05 rad of room
    assert half == pytest.approx(0.5 * paper[0])
    rng = np.random.default_rng(0)
    for _ in range(200):
        Jr = rng.normal(size=(3, 6))
        qr = rng.uniform(-1, 1, 6)
        b = limit_weighted_vtr(Jr, qr, lo[:1].repeat(6), hi[:1].repeat(6), rng.integers(-1, 2, 3), 0.3)
        assert np.all(b <= vtr_axes(Jr) * (1 + 1e-9)) and np.all(b >= 0)
    with pytest.raises(InvalidParameter, match="margin"):
        limit_weighted_vtr(J, np.zeros(3), lo, hi, [1, 0, 0], 0.0)


def test_commanded_sign_has_a_dead_band_and_refuses_a_bad_threshold():
    """commanded_sign: the sign of each axis above the dead band, 0 within it (an axis not driven keeps Eq. 4)."""
    from locoman.core.vtr import commanded_sign

    np.testing.assert_array_equal(commanded_sign([5.0, -0.5, -2.0], 1.0), [1.0, 0.0, -1.0])
    np.testing.assert_array_equal(commanded_sign([1.0, -1.0, 0.0], 1.0), [0.0, 0.0, 0.0])  # |v| = threshold: none
    np.testing.assert_array_equal(commanded_sign([1e-9, 0.0, -1e-9], 0.0), [1.0, 0.0, -1.0])
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(InvalidParameter, match="threshold"):
            commanded_sign(np.zeros(3), bad)


def test_reach_weighted_vtr_falls_to_zero_where_the_admittance_holds_the_arm_and_is_the_papers_elsewhere():
    """reach_weighted_vtr: with room left to where Eq. 7's spring balances the push (or to the limit), Eq. 4; with
    every driven joint there (the hand held short of where it is pushed), 0 along the commanded axes and Eq. 4
    along the others; half the margin of room, less; never above Eq. 4; bad inputs refused."""
    from locoman.core.vtr import reach_weighted_vtr

    J = np.array([[0.5, 0.0, 0.1], [0.0, 0.4, 0.1], [0.1, 0.0, 0.3]])
    lo, hi, q_eq, k = -2 * np.ones(3), 2 * np.ones(3), np.zeros(3), np.full(3, 3.0)
    f = np.array([6.0, 0.0, 0.0])  # pushed along +x: tau = J^T f = (3, 0, 0.6)
    paper = vtr_axes(J)
    held = q_eq + J.T @ f / k  # where the springs balance the push
    np.testing.assert_allclose(reach_weighted_vtr(J, q_eq, lo, hi, f, q_eq, k, [1, 0, 0], 0.1), paper)  # 1 rad of room
    np.testing.assert_allclose(reach_weighted_vtr(J, held, lo, hi, f, q_eq, k, [0, 0, 0], 0.1), paper)  # no command
    at = reach_weighted_vtr(J, held, lo, hi, f, q_eq, k, [1, 0, 0], 0.1)
    assert at[0] == 0.0 and at[1:] == pytest.approx(paper[1:])
    # the limit nearer than the spring's balance (joint 0 would settle at 1.0 rad; its limit at 0.5)
    near = reach_weighted_vtr(J, np.array([0.5, 0.0, 0.2]), np.array([-2, -2, -2.0]), np.array([0.5, 2, 2.0]),
                              f, q_eq, k, [1, 0, 0], 0.1)
    assert near[0] < 0.2 * paper[0]
    half = reach_weighted_vtr(J, held - np.sign(J.T @ f) * 0.05, lo, hi, f, q_eq, k, [1, 0, 0], 0.1)[0]
    assert 0.0 < half < paper[0]
    rng = np.random.default_rng(1)
    for _ in range(200):
        Jr, qr = rng.normal(size=(3, 5)), rng.uniform(-1, 1, 5)
        b = reach_weighted_vtr(Jr, qr, -np.ones(5), np.ones(5), rng.normal(size=3) * 10, np.zeros(5),
                               rng.uniform(0, 5, 5), rng.integers(-1, 2, 3), 0.2)
        assert np.isfinite(b).all() and (b >= 0).all() and (b <= vtr_axes(Jr) + 1e-12).all()
    with pytest.raises(InvalidParameter, match="shape"):
        reach_weighted_vtr(J, np.zeros(2), lo, hi, f, q_eq, k, [1, 0, 0], 0.1)
    with pytest.raises(InvalidParameter, match="k finite and >= 0"):
        reach_weighted_vtr(J, q_eq, lo, hi, f, q_eq, -k, [1, 0, 0], 0.1)
    with pytest.raises(InvalidParameter, match="margin"):
        reach_weighted_vtr(J, q_eq, lo, hi, f, q_eq, k, [1, 0, 0], 0.0)


def test_push_stall_latches_on_a_hard_push_the_hand_gets_no_further_along_and_lets_go_when_it_eases_or_turns():
    """PushStall (vtr.blocked_arm = "stall"): latched after hold_s of a push >= f_on in which the hand (where the
    arm's joints put it, torso_2) got no further along the push than v_stall * hold_s past its furthest point; not
    by a hand that follows, nor by a steady push below f_on (a hand held at its target); latched as well by a hand
    that swings about where it is held (seen: an arm stretched at its workspace's edge shaking at 2 Hz under the
    push, whose speed never fell below v_stall); released below f_off or when the push turns by more than 60 deg;
    a hand that gets further restarts the clock; bad parameters refused."""
    from locoman.core.vtr import PushStall

    dt = 0.01

    def run(p, f, path, t0, t1):
        """Steps from t0 to t1 with the hand at path(t) [m]; the last answer."""
        out = None
        for k in range(int(round((t1 - t0) / dt))):
            t = t0 + k * dt
            out = p.step(t, f, path(t))
        return out

    p = PushStall(27.0, 18.0, 0.02, 0.3)  # a stall: under 6 mm of progress in 0.3 s
    hard, y = np.array([0.0, 28.0, 0.0]), np.array([0.0, 1.0, 0.0])
    at = lambda c: (lambda t: c * y)  # noqa: E731 - the hand still at c along y
    assert not run(p, hard, lambda t: 0.1 * t * y, 0.0, 2.0)  # the hand follows the push at 0.1 m/s
    assert not run(p, np.array([0.0, 20.0, 0.0]), at(0.2), 2.0, 4.0)  # held at its target below f_on
    assert not run(p, hard, at(0.2), 4.0, 4.25)  # not yet hold_s
    assert not p.step(4.25, hard, 0.21 * y)  # got 1 cm further: the clock restarts
    assert not run(p, hard, at(0.21), 4.26, 4.5)
    assert run(p, hard, at(0.21), 4.5, 4.9)
    assert p.step(5.0, np.array([0.0, 19.0, 0.0]), 0.21 * y)  # eased, not below f_off: still latched (hysteresis)
    assert p.step(5.01, hard, 0.5 * y)  # latched: only the push lets it go
    assert not p.step(5.02, np.array([0.0, 17.0, 0.0]), 0.5 * y)  # below f_off: let go
    assert run(p, hard, at(0.5), 6.0, 6.4)
    assert not p.step(6.5, np.array([28.0, 5.0, 0.0]), 0.5 * y)  # turned 80 deg: let go
    # A hand that swings 4 cm either way along the push at 2 Hz, and 12 cm across it, about where it is held: its
    # speed along the push reaches 0.5 m/s, its progress stops after the first swing out.
    def swing(t, along=0.04, centre=None):
        c = 0.5 * y if centre is None else centre
        return c + along * np.sin(4 * np.pi * t) * y + np.array([0.12 * np.sin(4 * np.pi * t), 0.0, 0.0])

    p.reset()
    assert not run(p, hard, swing, 7.0, 7.3)
    assert run(p, hard, swing, 7.3, 7.9)
    # ... and one that shakes 5 mm along the push (12 cm across) as it follows it at 0.1 m/s is getting somewhere.
    p.reset()
    assert not run(p, hard, lambda t: swing(t, along=0.005, centre=0.1 * (t - 8.0) * y), 8.0, 12.0)
    with pytest.raises(InvalidParameter):
        PushStall(10.0, 20.0, 0.02, 0.3)
    with pytest.raises(InvalidParameter):
        PushStall(27.0, 18.0, -1.0, 0.3)
    with pytest.raises(InvalidParameter):
        PushStall(27.0, 18.0, 0.02, 0.3, base_s=-1.0)


def test_push_stall_lets_go_when_the_base_cannot_take_the_push_either():
    """Latched, the base takes the push; when the pelvis (world) gets no further along it than v_stall * base_s for
    base_s (at the end of the squat's range, held at a wall), the latch lets go and stays off until the push eases
    below f_off or turns; a base that moves keeps it; a push along torso_2's y is the world's x when torso_2 is
    turned 90 deg (R), so the pelvis moving along world x is progress."""
    from locoman.core.vtr import PushStall

    dt = 0.01
    hard, y = np.array([0.0, 28.0, 0.0]), np.array([0.0, 1.0, 0.0])
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # torso_2 y -> world -x
    p = PushStall(27.0, 18.0, 0.02, 0.3, base_s=1.0)

    def run(t0, t1, pelvis, f=hard):
        out = []
        for k in range(int(round((t1 - t0) / dt))):
            t = t0 + k * dt
            out.append(p.step(t, f, 0.5 * y, (R, pelvis(t))))
        return out

    assert run(0.0, 0.5, lambda t: np.zeros(3))[-1]  # latched after 0.3 s
    moving = run(0.5, 3.0, lambda t: np.array([-0.1 * (t - 0.5), 0.0, 0.0]))  # the base carries it: world -x
    assert all(moving)
    blocked = run(3.0, 5.0, lambda t: np.array([-0.25, 0.0, 0.0]))  # the base held where it is
    first_off = blocked.index(False)
    assert 0.95 <= first_off * dt <= 1.1 and not any(blocked[first_off:])  # let go after base_s, and stays off
    assert not run(5.0, 6.0, lambda t: np.array([-0.25, 0.0, 0.0]))[-1]  # the same push: still off
    assert not p.step(6.0, np.array([0.0, 10.0, 0.0]), 0.5 * y, (R, np.array([-0.25, 0.0, 0.0])))  # eased
    assert run(6.01, 6.5, lambda t: np.array([-0.25, 0.0, 0.0]))[-1]  # a fresh hard push latches again
    q = PushStall(27.0, 18.0, 0.02, 0.3)  # base_s 0: never lets go for the base
    assert [q.step(k * dt, hard, 0.5 * y, (R, np.zeros(3))) for k in range(50)][-1]
    assert all(q.step(0.5 + k * dt, hard, 0.5 * y, (R, np.zeros(3))) for k in range(300))
