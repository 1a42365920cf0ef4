"""Properties of the operator filter s(.) and virtual force of paper Eq. 9: locoman.core.filters."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from locoman.core.errors import InvalidParameter
from locoman.core.filters import (
    ForceFilter,
    OperatorFilter,
    SecondOrderLowPass,
    dead_zone,
    zoh_second_order,
)
from locoman.schemas.config import FilterConfig

SETTINGS = settings(max_examples=200, deadline=None)
vec3 = arrays(float, 3, elements=st.floats(-10.0, 10.0))


def analytic_step(t: np.ndarray, wn: float, zeta: float) -> np.ndarray:
    """Unit-step response of wn^2 / (s^2 + 2 zeta wn s + wn^2) (textbook closed forms)."""
    if zeta < 1.0:
        wd = wn * math.sqrt(1 - zeta**2)
        return 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta**2) * np.sin(wd * t))
    if zeta == 1.0:
        return 1 - np.exp(-wn * t) * (1 + wn * t)
    r = math.sqrt(zeta**2 - 1)
    p1, p2 = wn * (zeta - r), wn * (zeta + r)  # the two real pole magnitudes
    return 1 - (p2 * np.exp(-p1 * t) - p1 * np.exp(-p2 * t)) / (p2 - p1)


def expm_taylor(A: np.ndarray) -> np.ndarray:
    """Reference matrix exponential: scaling and squaring with a 30-term Taylor series."""
    k = max(0, int(np.ceil(np.log2(max(np.abs(A).sum(axis=1).max(), 1e-300)))) + 1)
    B = A / 2**k
    E, term = np.eye(len(A)), np.eye(len(A))
    for i in range(1, 30):
        term = term @ B / i
        E = E + term
    for _ in range(k):
        E = E @ E
    return E


@pytest.mark.parametrize("zeta", [0.3, 0.8, 1.0, 1.5, 4.0])
@pytest.mark.parametrize("dt", [1e-3, 1e-2, 0.07])
def test_step_response_matches_the_continuous_one_at_the_samples(zeta, dt):
    """ZOH is exact for a step: y[k] = y_c(k dt) to ~1e-12 (default bandwidth 3 Hz, several dampings)."""
    lp = SecondOrderLowPass(dt, bandwidth_hz=3.0, damping=zeta, dim=3)
    n = int(2.0 / dt)
    y = np.array([lp.step(np.ones(3))[0] for _ in range(n)])
    t = dt * np.arange(1, n + 1)
    np.testing.assert_allclose(y, analytic_step(t, 2 * math.pi * 3.0, zeta), rtol=0, atol=1e-12)


@pytest.mark.parametrize(
    ("wn", "zeta", "dt"),
    [
        (18.85, 0.8, 1e-3),
        (5.0, 0.2, 0.3),
        (50.0, 1.0, 0.01),
        (3.0, 2.5, 0.5),
        (1.0, 40.0, 2.0),
        (20.0, 1.0 + 1e-9, 0.01),
    ],
)
def test_zoh_matrices_equal_the_matrix_exponential(wn, zeta, dt):
    """Ad = expm(A dt) and Bd = int_0^dt expm(A s) ds B, from the augmented [[A, B], [0, 0]] exponential."""
    A = np.array([[0.0, 1.0], [-(wn**2), -2 * zeta * wn]])
    B = np.array([0.0, wn**2])
    aug = np.zeros((3, 3))
    aug[:2, :2], aug[:2, 2] = A, B
    E = expm_taylor(aug * dt)
    Ad, Bd = zoh_second_order(wn, zeta, dt)
    np.testing.assert_allclose(Ad, E[:2, :2], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(Bd, E[:2, 2], rtol=1e-10, atol=1e-12)


def test_overdamped_large_dt_does_not_overflow():
    """A very overdamped filter at a long period (cosh would overflow) still gives finite, stable Ad."""
    Ad, Bd = zoh_second_order(100.0, 50.0, 10.0)
    assert np.all(np.isfinite(Ad)) and np.all(np.isfinite(Bd))
    assert max(abs(np.linalg.eigvals(Ad))) < 1.0


@settings(max_examples=100, deadline=None)
@given(st.floats(0.01, 100.0), st.floats(0.05, 10.0), st.floats(1e-4, 1.0))
def test_discrete_filter_is_stable_with_unit_dc_gain(bw, zeta, dt):
    """For every dt the poles are e^(lambda dt) inside the unit circle and a constant input is passed at
    gain 1 (the fixed point of x+ = Ad x + Bd u is (u, 0))."""
    Ad, Bd = zoh_second_order(2 * math.pi * bw, zeta, dt)
    assert max(abs(np.linalg.eigvals(Ad))) < 1.0
    fixed = np.linalg.solve(np.eye(2) - Ad, Bd)
    np.testing.assert_allclose(fixed, [1.0, 0.0], atol=1e-9)


def test_default_filter_overshoot_is_the_documented_one():
    """Defaults (3 Hz, zeta 0.8): step overshoot exp(-zeta pi / sqrt(1 - zeta^2)) = 1.52 %."""
    lp = SecondOrderLowPass(1e-3)
    assert (lp.bandwidth_hz, lp.damping) == (3.0, 0.8)
    peak = max(lp.step(np.ones(3))[2] for _ in range(1000))
    assert peak - 1.0 == pytest.approx(math.exp(-0.8 * math.pi / 0.6), rel=1e-3)


def test_reset_restarts_at_rest():
    """reset() forgets the history; reset(value) starts at rest at value (a constant input stays put)."""
    lp = SecondOrderLowPass(1e-2)
    fresh = SecondOrderLowPass(1e-2)
    for _ in range(50):
        lp.step(np.array([1.0, -2.0, 3.0]))
    lp.reset()
    u = np.array([0.3, 0.1, -0.2])
    np.testing.assert_array_equal(lp.step(u), fresh.step(u))
    v = np.array([0.5, -0.5, 2.0])
    lp.reset(v)
    for _ in range(10):
        np.testing.assert_allclose(lp.step(v), v, rtol=1e-15)


@SETTINGS
@given(vec3, st.floats(0.0, 5.0))
def test_dead_zone_is_zero_inside_and_shrinks_the_norm(x, r0):
    """|x| <= r0 gives exactly 0; outside, the output keeps x's direction with norm |x| - r0."""
    y = dead_zone(x, r0)
    n = np.linalg.norm(x)
    if n <= r0:
        assert np.all(y == 0.0)
    else:
        assert np.linalg.norm(y) == pytest.approx(n - r0, rel=1e-12, abs=1e-12)
        np.testing.assert_allclose(y * n, x * (n - r0), rtol=1e-12, atol=1e-12)


@SETTINGS
@given(vec3, vec3, st.floats(0.0, 5.0))
def test_dead_zone_is_1_lipschitz_hence_continuous(a, b, r0):
    """|dz(a) - dz(b)| <= |a - b| (dz = identity minus the projection on the ball): continuous everywhere,
    in particular across |x| = r0."""
    assert np.linalg.norm(dead_zone(a, r0) - dead_zone(b, r0)) <= np.linalg.norm(a - b) * (1 + 1e-12) + 1e-12


def test_dead_zone_is_continuous_at_the_boundary():
    """Just outside the radius the output is just above 0 (no jump)."""
    u = np.array([0.6, 0.0, 0.8])
    for h in (1e-3, 1e-6, 1e-9):
        assert np.linalg.norm(dead_zone(u * (0.02 + h), 0.02)) == pytest.approx(h, rel=1e-6)
    assert np.all(dead_zone(u * 0.02, 0.02) == 0.0)


def test_operator_filter_applies_lowpass_then_dead_zone():
    """s(r) = dead_zone(lowpass(r)): exactly 0 while the filtered displacement is inside the dead zone."""
    s = OperatorFilter(1e-3, FilterConfig(dead_zone_m=0.01))
    lp = SecondOrderLowPass(1e-3)
    r = np.array([0.05, 0.0, 0.0])
    for _ in range(500):
        out = s.step(r)
        np.testing.assert_allclose(out, dead_zone(lp.step(r).copy(), 0.01), rtol=1e-15)
    small = OperatorFilter(1e-3, FilterConfig(dead_zone_m=0.01))
    for _ in range(2000):
        assert np.all(small.step(np.array([0.005, 0.004, 0.0])) == 0.0)


@SETTINGS
@given(st.floats(0.1, 1e3), vec3)
def test_operator_force_is_k_cam_times_s(k_cam, r):
    """Eq. 9: f = k_cam s(r) for the same filter state, and reset() clears the force."""
    f = ForceFilter(k_cam, 1e-2, FilterConfig(dead_zone_m=0.001))
    s = OperatorFilter(1e-2, FilterConfig(dead_zone_m=0.001))
    for _ in range(5):
        np.testing.assert_allclose(f.step(r), k_cam * s.step(r), rtol=1e-14, atol=1e-300)
    f.reset()
    assert np.all(f.step(np.zeros(3)) == 0.0)


@pytest.mark.parametrize(
    ("ctor", "pattern"),
    [
        (lambda: SecondOrderLowPass(0.0), "dt"),
        (lambda: SecondOrderLowPass(1e-3, bandwidth_hz=-1.0), "bandwidth_hz"),
        (lambda: SecondOrderLowPass(1e-3, damping=np.nan), "damping"),
        (lambda: SecondOrderLowPass(1e-3, dim=0), "dim"),
        (lambda: OperatorFilter(1e-3, FilterConfig(dead_zone_m=-0.1)), "dead_zone_m"),
        (lambda: ForceFilter(0.0, 1e-3), "k_cam"),
    ],
)
def test_invalid_parameters_are_rejected(ctor, pattern):
    """Non-positive or non-finite dt, bandwidth, damping, gain, or a negative dead zone raise."""
    with pytest.raises(InvalidParameter, match=pattern):
        ctor()
