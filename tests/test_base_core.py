"""Properties of the base command core (locoman.base.core): Eq. 11 / 12 per arm, the average over active arms
(Sec. IV-B), the baseline's manual locomotion, the torso_2 -> pelvis rotation and the velocity/acceleration
limiter."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from locoman.base.core import BaseLimiter, arm_nu, combine, command_dt
from locoman.core.allocation import split_velocity
from locoman.core.frames import torso_to_pelvis
from locoman.schemas.config import BaseConfig
from locoman.shell.inputs import OperatorTick

SETTINGS = settings(max_examples=100, deadline=None)
CFG = BaseConfig()
K_NU = np.asarray(CFG.K_nu)
K_CART = np.asarray(CFG.K_cart)

w3 = arrays(float, 3, elements=st.floats(0.0, 1.0)) | st.sampled_from([np.zeros(3), np.ones(3)])
f3 = arrays(float, 3, elements=st.floats(-1000.0, 1000.0))
v3 = arrays(float, 3, elements=st.floats(-10.0, 10.0))
axis_mask = arrays(bool, 3)


def tick(input="force", f=(0.0, 0.0, 0.0), xd=(0.0, 0.0, 0.0), mode="shared", cp="ee", active=True) -> OperatorTick:
    return OperatorTick(input, np.asarray(f, float), np.asarray(xd, float), mode, cp, active, 0)


@SETTINGS
@given(w3, axis_mask, f3, v3)
def test_full_weight_on_an_axis_gives_the_base_nothing_on_it(w, ones, f, xd):
    """w_i = 1 -> nu_i = 0, for force (Eq. 11) and velocity (Eq. 12) input."""
    w = np.where(ones, 1.0, w)
    for op in (tick("force", f=f), tick("velocity", xd=xd)):
        nu = arm_nu(op, w, w, CFG)
        assert np.all(nu[ones] == 0.0)


@SETTINGS
@given(w3, f3, st.integers(0, 2), st.floats(-1000.0, 1000.0))
def test_eq11_per_axis(w, f, j, fj):
    """Eq. 11: nu = K_nu (I - W) f axis by axis; changing f_j changes only nu_j."""
    nu = arm_nu(tick("force", f=f), w, w, CFG)
    np.testing.assert_allclose(nu, K_NU * (1.0 - w) * f, rtol=1e-15, atol=0.0)
    f2 = f.copy()
    f2[j] = fj
    nu2 = arm_nu(tick("force", f=f2), w, w, CFG)
    others = [i for i in range(3) if i != j]
    np.testing.assert_array_equal(nu2[others], nu[others])


@SETTINGS
@given(w3, v3)
def test_eq12_split_is_exact(w, xd):
    """Eq. 12: the base part is (I - W) xd* and arm part + base part == xd* exactly."""
    nu = arm_nu(tick("velocity", xd=xd), w, w, CFG)
    arm_part, _ = split_velocity(w, xd)
    np.testing.assert_array_equal(arm_part + nu, xd)
    np.testing.assert_allclose(nu, (1.0 - w) * xd, rtol=0.0, atol=4 * np.finfo(float).eps * 10.0)


@SETTINGS
@given(w3, w3, v3)
def test_object_input_uses_the_per_axis_minimum_weight(wl, wr, xd):
    """Eq. 13 + 12 for a bimanual object: both arms ask (I - min(W_l, W_r)) xd*, and so does the base."""
    ops = {"left": tick("object", xd=xd), "right": tick("object", xd=xd)}
    nu, per = combine(ops, {"left": wl, "right": wr}, CFG)
    expect = split_velocity(np.minimum(wl, wr), xd)[1]
    np.testing.assert_array_equal(per["left"], expect)
    np.testing.assert_array_equal(per["right"], expect)
    np.testing.assert_array_equal(nu, expect)


@SETTINGS
@given(w3, w3, f3, f3)
@example(np.array([0.7765348141110966, 0.0, 0.0]), np.zeros(3), np.full(3, 2.22507386e-311), np.zeros(3))
def test_inactive_arms_are_excluded_and_two_active_arms_average(wl, wr, fl, fr):
    """Sec. IV-B: the base command is the mean over ACTIVE arms; an inactive arm counts for nothing: with one arm
    active, the command is exactly that arm's Eq. 11, K_nu ((I - W) f). (Grouped (K_nu (I - W)) f instead, a
    subnormal force, 2e-311 N, differed by one unit of its last place, a relative 4e-11: CI found it.)"""
    w = {"left": wl, "right": wr}
    nl = K_NU * ((1.0 - wl) * fl)
    nr = K_NU * ((1.0 - wr) * fr)
    one, per = combine({"left": tick(f=fl), "right": tick(f=fr, active=False)}, w, CFG)
    np.testing.assert_array_equal(one, nl)
    np.testing.assert_array_equal(per["right"], np.zeros(3))
    two, _ = combine({"left": tick(f=fl), "right": tick(f=fr)}, w, CFG)
    np.testing.assert_allclose(two, 0.5 * (nl + nr), rtol=1e-12, atol=1e-15)
    none, _ = combine({"left": tick(f=fl, active=False), "right": tick(f=fr, active=False)}, w, CFG)
    np.testing.assert_array_equal(none, np.zeros(3))


@SETTINGS
@given(w3, f3, v3)
def test_baseline_moves_the_base_only_with_the_control_point_on_the_base(w, f, xd):
    """Baseline (no VTR): control point 'ee' -> nu = 0 whatever W; 'base' -> K_cart f (force input) or the
    commanded velocity (velocity input), ignoring W."""
    for inp in ("force", "velocity"):
        assert np.all(arm_nu(tick(inp, f=f, xd=xd, mode="baseline", cp="ee"), w, w, CFG) == 0.0)
    np.testing.assert_array_equal(arm_nu(tick("force", f=f, mode="baseline", cp="base"), w, w, CFG), K_CART * f)
    np.testing.assert_array_equal(arm_nu(tick("velocity", xd=xd, mode="baseline", cp="base"), w, w, CFG), xd)


@SETTINGS
@given(v3, st.floats(-2 * math.pi, 2 * math.pi))
def test_torso_to_pelvis_is_a_rotation_about_z(v, yaw):
    """Norm preserved, z unchanged, yaw then -yaw is the identity, and +90 deg maps x onto y."""
    r = torso_to_pelvis(v, yaw)
    assert np.linalg.norm(r) == pytest.approx(np.linalg.norm(v), rel=1e-12, abs=1e-12)
    assert r[2] == v[2]
    np.testing.assert_allclose(torso_to_pelvis(r, -yaw), v, atol=1e-12)
    np.testing.assert_allclose(torso_to_pelvis(np.array([1.0, 0.0, 0.0]), math.pi / 2), [0.0, 1.0, 0.0], atol=1e-15)


limits3 = arrays(float, 3, elements=st.floats(0.01, 2.0))
targets = st.lists(arrays(float, 3, elements=st.floats(-5.0, 5.0)), min_size=1, max_size=60)


@SETTINGS
@given(limits3, limits3, st.sampled_from([0.001, 0.002, 0.01]), targets)
def test_limiter_bounds_velocity_and_acceleration(v_max, a_max, dt, seq):
    """Whatever the targets: |v_i| <= v_max_i and |v_i(k) - v_i(k-1)| <= a_max_i dt at every step."""
    lim = BaseLimiter(BaseConfig(v_max=v_max.tolist(), a_max=a_max.tolist()), dt)
    prev = np.zeros(3)
    for t in seq:
        v, _ = lim.step(t)
        assert np.all(np.abs(v) <= v_max * (1 + 1e-12))
        assert np.all(np.abs(v - prev) <= a_max * dt * (1 + 1e-9))
        prev = v


@SETTINGS
@given(limits3, arrays(float, 3, elements=st.floats(0.5, 10.0)), arrays(float, 3, elements=st.floats(-5.0, 5.0)))
def test_limiter_reaches_a_constant_target(v_max, a_max, target):
    """A constant target is reached (clipped to v_max) after at most ceil(v_max / (a_max dt)) + 1 steps, and
    `limited` is False exactly when the command equals an unclipped target."""
    dt = 0.01
    lim = BaseLimiter(BaseConfig(v_max=v_max.tolist(), a_max=a_max.tolist()), dt)
    goal = np.clip(target, -v_max, v_max)
    n = int(np.ceil(np.max(v_max / (a_max * dt)))) + 1
    for _ in range(n):
        v, limited = lim.step(target)
    np.testing.assert_allclose(v, goal, rtol=0, atol=1e-12)
    v, limited = lim.step(target)
    np.testing.assert_allclose(v, goal, rtol=0, atol=1e-12)
    assert limited == bool(np.any(goal != target) or np.any(v != goal))



@settings(max_examples=200, deadline=None)
@given(limits3, limits3, st.sampled_from([0.001, 0.002, 0.01]),
       st.lists(arrays(float, 3, elements=st.floats(-5.0, 5.0) | st.sampled_from([np.nan, np.inf, -np.inf, 0.0])),
                min_size=1, max_size=30))
def test_the_limiter_on_floats_equals_its_formula_over_arrays(v_max, a_max, dt, seq):
    """BaseLimiter.step, axis by axis on floats, gives bit for bit what its formula over arrays gives (numpy's
    clip of the target to +-v_max, of the change to +-a_max dt, of the command to +-v_max), and the same `limited`;
    a NaN target gives a NaN command, flagged as limited (sent as JSON null, which the sim rejects and counts)."""
    lim = BaseLimiter(BaseConfig(v_max=v_max.tolist(), a_max=a_max.tolist()), dt)
    v = np.zeros(3)
    for target in seq:
        with np.errstate(invalid="ignore"):
            t = np.clip(target, -v_max, v_max)
            want = np.clip(v + np.clip(t - v, -a_max * dt, a_max * dt), -v_max, v_max)
        got, limited = lim.step(target)
        np.testing.assert_array_equal(got, want)
        assert limited == bool((t != target).any() or (want != t).any())
        v = want


def test_limiter_stop_now_gives_zero_at_once():
    """E-stop: stop_now() zeroes the command without the rate limit; the next step starts from 0."""
    lim = BaseLimiter(CFG, 0.001)
    for _ in range(500):
        v, _ = lim.step(np.array([0.4, -0.4, 0.1]))
    np.testing.assert_allclose(v, [0.4, -0.4, 0.1])
    lim.stop_now()
    assert np.all(lim.v == 0.0)
    v, limited = lim.step(np.array([0.4, 0.0, 0.0]))
    assert v[0] == pytest.approx(CFG.a_max[0] * 0.001) and limited


def test_limiter_reports_the_clipping():
    """`limited` is True when the target is clipped or rate limited, False once an in-range target is met."""
    lim = BaseLimiter(CFG, 0.001)
    _, limited = lim.step(np.array([10.0, 0.0, 0.0]))
    assert limited
    for _ in range(200):
        v, limited = lim.step(np.array([0.1, 0.0, 0.0]))
    assert not limited and v[0] == pytest.approx(0.1)


def test_a_base_that_skips_ticks_still_stops_within_v_max_over_a_max_of_sim_time():
    """Under load the base takes only the newest VTR pair (here every 6th tick): stepped with the sim time each
    command stands for (command_dt), the limiter stops from v_max in v_max / a_max of sim time, not 6 times
    that (what a step of one tick per command gave: the link-cut test saw 0.14 m/s left 1 s after the cut)."""
    dt, every = 0.001, 6
    lim = BaseLimiter(CFG, dt)
    last, k = -1, 0
    for _ in range(200):  # at v_max
        lim.step(np.array([1.0, 0.0, 0.0]), command_dt(k, last, dt, 0.1))
        last, k = k, k + every * 1_000_000
    assert lim.v[0] == pytest.approx(CFG.v_max[0])
    t0 = k
    while lim.v[0] > 0.0:
        lim.step(np.zeros(3), command_dt(k, last, dt, 0.1))
        last, k = k, k + every * 1_000_000
    assert (last - t0) * 1e-9 <= CFG.v_max[0] / CFG.a_max[0] + every * dt
    # one tick at least, the sim's command expiry at most (after a longer gap the sim has stopped the base)
    assert command_dt(5_000_000, 5_000_000, dt, 0.1) == dt
    assert command_dt(10_000_000_000, 0, dt, 0.1) == 0.1
    assert command_dt(123, -1, dt, 0.1) == dt
def test_an_input_gap_beyond_the_timeout_restarts_the_ramp_from_rest():
    """A vtr restart, a stalled link: no command for longer than input_timeout_s (the sim has stopped the base by
    then) and the next command ramps in from 0 instead of jumping back to the old speed; a shorter gap (ticks
    skipped under load) keeps the ramp where it was."""
    dt = 0.001
    lim = BaseLimiter(CFG, dt)
    k = 0
    for k in range(500):
        v, _ = lim.step(np.array([0.3, 0.0, 0.0]), stamp_ns=k * 1_000_000)
    assert v[0] == pytest.approx(0.3)
    k += 50  # 50 ms: within the timeout
    v, _ = lim.step(np.array([0.3, 0.0, 0.0]), stamp_ns=k * 1_000_000)
    assert v[0] == pytest.approx(0.3)
    k += round(CFG.input_timeout_s / dt) + 1  # beyond it
    v, limited = lim.step(np.array([0.3, 0.0, 0.0]), stamp_ns=k * 1_000_000)
    assert v[0] == pytest.approx(CFG.a_max[0] * dt) and limited
    assert lim.restarts == 1
