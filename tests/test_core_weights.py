"""Properties of the weights w_i (paper Eq. 5) and W (Eq. 6): locoman.core.weights."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from locoman.core.errors import InvalidParameter
from locoman.core.weights import VtrThresholds, smoothstep, weight_matrix, weights

SETTINGS = settings(max_examples=200, deadline=None)


@st.composite
def thresholds(draw, allow_step: bool = True, extreme: bool = False) -> VtrThresholds:
    """Valid thresholds; realistic magnitudes (d = 0 or in [1e-3, 2]) unless extreme (any float)."""
    d_values = st.floats(0.0, 1e300) if extreme else st.just(0.0) | st.floats(1e-3, 2.0)
    d = np.array([draw(d_values) for _ in range(3)])
    lo_frac = 0.0 if allow_step else 1e-3
    frac = np.array([draw(st.floats(lo_frac, 1.0)) for _ in range(3)])
    if not allow_step:
        d = np.maximum(d, 1e-3)
    return VtrThresholds(d=d, delta=d * frac)


betas = st.lists(st.floats(0.0, 5.0), min_size=3, max_size=3).map(np.array)


def w_axis(th: VtrThresholds, i: int, b: float) -> float:
    beta = np.zeros(3)
    beta[i] = b
    return float(weights(beta, th)[i])


@SETTINGS
@given(thresholds(), betas)
def test_w_is_in_unit_interval(th, beta):
    """0 <= w_i <= 1 for every beta_i >= 0 (Eq. 5)."""
    w = weights(beta, th)
    assert np.all((w >= 0.0) & (w <= 1.0))


@SETTINGS
@given(thresholds(extreme=True), st.lists(st.floats(0.0, 1e300), min_size=3, max_size=3).map(np.array))
def test_w_stays_in_unit_interval_for_extreme_thresholds(th, beta):
    """Subnormal Delta, huge d or beta: still 0 <= w <= 1, on both the scalar and the vectorised path."""
    for w in (weights(beta, th), weights(beta[None], th)[0]):
        assert np.all((w >= 0.0) & (w <= 1.0))


@SETTINGS
@given(thresholds(), betas, betas)
def test_w_is_non_decreasing_in_beta(th, b1, b2):
    """More transmission never gives the arm less of the command: beta <= beta' => w <= w'."""
    lo, hi = np.minimum(b1, b2), np.maximum(b1, b2)
    assert np.all(weights(lo, th) <= weights(hi, th))


@SETTINGS
@given(thresholds(), st.floats(0.0, 1.0))
@example(VtrThresholds(d=np.array([0.0, 1.0, 0.0]), delta=np.array([0.0, 1.75909263e-11, 0.0])), 0.0)  # (CI found it)
def test_w_is_exact_at_and_beyond_the_thresholds(th, frac):
    """w_i = 0 at and below d - Delta (< d + Delta), 1 at and above d + Delta, 1/2 at d if Delta > 0 (Eq. 5).

    Where d - Delta == d + Delta (Delta = 0, or below the resolution of d) the first branch of Eq. 5 wins. At d the
    weight is 1/2 up to the rounding of d -/+ Delta themselves: their spacing over the band's width (2.4e-6 for
    Delta = 1.8e-11 on d = 1; under 1e-9 for any Delta above 1e-6 d).
    """
    smooth = th.width > 0
    w_lo = weights(th.lo * frac, th)
    assert np.all(w_lo[smooth] == 0.0)
    assert np.all(weights(th.lo * frac * 0.999, th)[th.d > 0] == 0.0)
    assert np.all(weights(th.hi, th) == 1.0)
    assert np.all(weights(th.hi + frac, th) == 1.0)
    mid = weights(th.d.copy(), th)
    rounding = 4.0 * np.spacing(th.d[smooth]) / th.width[smooth]  # [-] the band's own representation error
    assert np.all(np.abs(mid[smooth] - 0.5) <= 1e-6 * 0.5 + rounding), (mid, rounding)


@SETTINGS
@given(thresholds(allow_step=False), st.sampled_from([0, 1, 2]))
def test_w_is_continuous_and_c1_at_both_thresholds(th, i):
    """w_i is continuous at d -+ Delta and its one-sided numerical derivatives there are ~0 (C1)."""
    lo, hi, delta = th.lo[i], th.hi[i], th.delta[i]
    for h in (1e-3 * delta, 1e-5 * delta):
        # continuity: the inner values approach the outer ones (quadratically, smoothstep ~ 3 t^2)
        assert w_axis(th, i, lo + h) <= 3.0 * (h / (2 * delta)) ** 2 * (1 + 1e-6) + 1e-15
        assert 1.0 - w_axis(th, i, hi - h) <= 3.0 * (h / (2 * delta)) ** 2 * (1 + 1e-6) + 1e-15
        # one-sided difference quotients at both thresholds, from both sides, are O(h / Delta^2) -> 0
        # (smoothstep: 3 h / (4 Delta^2); the peak slope is 0.75 / Delta), plus rounding ~ eps / h
        bound = 2.0 * h / delta**2 + 1e-15 / h
        if lo - h >= 0.0:
            assert abs(w_axis(th, i, lo) - w_axis(th, i, lo - h)) / h <= bound
        assert abs(w_axis(th, i, lo + h) - w_axis(th, i, lo)) / h <= bound
        assert abs(w_axis(th, i, hi) - w_axis(th, i, hi - h)) / h <= bound
        assert abs(w_axis(th, i, hi + h) - w_axis(th, i, hi)) / h <= bound


@SETTINGS
@given(thresholds(allow_step=False), st.sampled_from([0, 1, 2]), st.floats(0.05, 0.95))
def test_w_derivative_inside_matches_the_smoothstep(th, i, t):
    """Inside (d - Delta, d + Delta) the central difference equals dxi/dbeta = 3 t (1 - t) / Delta."""
    delta = th.delta[i]
    b = th.lo[i] + 2 * delta * t
    h = 1e-6 * delta
    num = (w_axis(th, i, b + h) - w_axis(th, i, b - h)) / (2 * h)
    assert num == pytest.approx(3 * t * (1 - t) / delta, rel=1e-4, abs=1e-6 / delta)


@SETTINGS
@given(st.floats(0.0, 2.0), betas)
def test_delta_zero_is_a_step(d, beta):
    """Delta_i = 0: w_i = 1 iff beta_i >= d_i, else 0."""
    th = VtrThresholds(d=d, delta=0.0)
    np.testing.assert_array_equal(weights(beta, th), (beta >= d).astype(float))
    assert weights(np.full(3, d), th).tolist() == [1.0, 1.0, 1.0]


@SETTINGS
@given(betas)
def test_d_and_delta_zero_always_leave_the_axis_to_the_arm(beta):
    """d_i = Delta_i = 0: w_i = 1 for every beta_i >= 0, including 0 (Sec. IV-B: no lateral base motion)."""
    th = VtrThresholds(d=[0.2, 0.0, 0.2], delta=[0.1, 0.0, 0.1])
    assert weights(beta, th)[1] == 1.0
    assert weights(np.zeros(3), th)[1] == 1.0


@SETTINGS
@given(thresholds(), st.lists(betas, min_size=1, max_size=5))
def test_vectorised_path_equals_per_vector_path(th, rows):
    """weights on (..., 3) equals weights on each (3,) row (the fast scalar path)."""
    B = np.stack(rows)
    expected = np.stack([weights(b, th) for b in rows])
    np.testing.assert_allclose(weights(B, th), expected, rtol=0, atol=1e-15)
    np.testing.assert_allclose(weights(B[None], th)[0], expected, rtol=0, atol=1e-15)


def test_out_argument_and_weight_matrix():
    """weights(beta, th, out) fills out; W = diag(w) (Eq. 6) and W f == w * f."""
    th = VtrThresholds(d=[0.5, 0.5, 0.5], delta=[0.25, 0.25, 0.25])
    out = np.empty(3)
    w = weights(np.array([0.1, 0.5, 0.8]), th, out)
    assert w is out and w.tolist() == [0.0, 0.5, 1.0]
    W = weight_matrix(w)
    f = np.array([1.0, -2.0, 3.0])
    np.testing.assert_array_equal(W @ f, w * f)
    np.testing.assert_array_equal(W, np.diag([0.0, 0.5, 1.0]))


def test_smoothstep_endpoints_and_clipping():
    """xi(t) = 3 t^2 - 2 t^3 on [0, 1], clipped outside: 0 -> 0, 1/2 -> 1/2, 1 -> 1."""
    assert smoothstep(0.0) == 0.0 and smoothstep(0.5) == 0.5 and smoothstep(1.0) == 1.0
    assert smoothstep(-3.0) == 0.0 and smoothstep(4.0) == 1.0


@pytest.mark.parametrize(
    ("d", "delta", "pattern"),
    [
        ([-0.1, 0.2, 0.2], 0.0, r"x: d=-0.1 must be >= 0"),
        ([0.2, 0.2, 0.2], [0.0, 0.3, 0.0], r"y: Delta=0.3 must satisfy 0 <= Delta <= d=0.2"),
        ([0.2, 0.2, 0.2], [0.0, 0.0, -0.1], r"z: Delta=-0.1"),
        ([0.2, np.nan, 0.2], 0.0, r"y: .*must be finite"),
        ([0.2, 0.2, np.inf], 0.0, r"z: .*must be finite"),
        ([0.2, 0.2], 0.0, r"shape \(3,\)"),
    ],
)
def test_invalid_thresholds_are_rejected_with_the_evidence(d, delta, pattern):
    """Construction validates d >= 0, 0 <= Delta <= d, finite, shape (3,), naming the axis and values."""
    with pytest.raises(InvalidParameter, match=pattern):
        VtrThresholds(d=d, delta=delta)


def test_thresholds_are_immutable():
    """A validated VtrThresholds cannot be changed after construction (frozen, read-only arrays)."""
    th = VtrThresholds(d=0.3, delta=0.1)
    with pytest.raises(dataclasses.FrozenInstanceError):
        th.d = np.zeros(3)
    with pytest.raises(ValueError):
        th.d[0] = 5.0
    assert th == VtrThresholds(d=[0.3] * 3, delta=[0.1] * 3) and hash(th) == hash(VtrThresholds(0.3, 0.1))
