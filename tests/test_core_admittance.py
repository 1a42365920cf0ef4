"""Properties of the discretised TPO admittance (paper Eq. 7) and its limits: locoman.core.admittance."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from locoman.core.admittance import (
    AdmittanceParams,
    admittance_floats,
    admittance_step,
    bound_lead,
    check_stable,
    hold_lead_floats,
    lead_window,
    limit_and_integrate,
    max_stable_dt,
)
from locoman.core.errors import InvalidParameter

SETTINGS = settings(max_examples=60, deadline=None)
N = 7
DT = 1e-3  # [s] the 1 kHz control period


def params(m=1.0, k=50.0, d=20.0, dt=DT, lower=-np.inf, upper=np.inf, vmax=np.inf) -> AdmittanceParams:
    full = lambda x: np.full(N, x, dtype=float) if np.ndim(x) == 0 else np.asarray(x, dtype=float)  # noqa: E731
    return AdmittanceParams(full(m), full(k), full(d), dt, full(lower), full(upper), full(vmax))


def simulate(p: AdmittanceParams, q0, q_eq, steps: int, tau=None, stop_above: float = np.inf, qd0=0.0):
    """Kinematic closed loop (q = q_ref) from (q0, qd0); returns the q_ref trajectory (<= steps, N),
    cut short once some |q_ref - q_eq| exceeds stop_above (divergence detected, before any overflow)."""
    q, qd = np.array(q0, dtype=float), np.full(N, qd0, dtype=float)
    tau = np.zeros(N) if tau is None else tau
    traj = np.empty((steps, N))
    for i in range(steps):
        q, qd, *_ = admittance_step(p, q, qd, q, q_eq, tau)
        traj[i] = q
        if np.abs(q - q_eq).max() > stop_above:
            return traj[: i + 1]
    return traj


def unchecked(p: AdmittanceParams, dt: float) -> AdmittanceParams:
    """The same parameters with dt forced past the constructor's stability check (to test the claim)."""
    object.__setattr__(p, "dt", dt)
    return p


gains = st.tuples(st.floats(0.1, 10.0), st.floats(0.0, 500.0), st.floats(0.1, 100.0))  # m, k, d
joint_gains = st.lists(  # per joint m [Nm s^2/rad], k [Nm/rad], d [Nm s/rad]: time constants <= 1 s
    st.tuples(st.floats(0.5, 2.0), st.floats(40.0, 400.0), st.floats(4.0, 40.0)), min_size=N, max_size=N
)


@settings(max_examples=20, deadline=None)
@given(joint_gains, st.integers(0, 2**31))
def test_zero_force_returns_to_q_eq_and_stays_bounded(mkd, seed):
    """tau = 0, q = q_ref, dt = 1 ms: q_ref converges to q_eq and stays within twice the initial error."""
    m, k, d = (np.array(x) for x in zip(*mkd, strict=True))
    p = params(m, k, d)
    rng = np.random.default_rng(seed)
    q_eq = rng.uniform(-1, 1, N)
    q0 = q_eq + rng.uniform(-0.5, 0.5, N)
    traj = simulate(p, q0, q_eq, 10_000)  # 10 s >= 10 time constants
    e0 = np.abs(q0 - q_eq)
    assert np.all(np.isfinite(traj))
    assert np.all(np.abs(traj - q_eq) <= 2.0 * e0 + 1e-12)  # bounded
    assert np.all(np.abs(traj[-1] - q_eq) <= 1e-3 * e0 + 1e-12)  # returned


def test_constant_torque_settles_at_the_static_deflection():
    """Steady state of Eq. 7 under constant tau: K (q_eq - q) + tau = 0, i.e. q = q_eq + tau / k."""
    p = params(m=1.0, k=50.0, d=20.0)
    tau = np.linspace(-5, 5, N)
    traj = simulate(p, np.zeros(N), np.zeros(N), 20_000, tau)
    np.testing.assert_allclose(traj[-1], tau / 50.0, atol=1e-9)


@settings(max_examples=40, deadline=None)
@given(gains, st.floats(0.02, 0.5))
def test_stability_condition_is_tight_from_both_sides(mkd, margin):
    """check_stable accepts dt < h_max and rejects dt >= h_max; the simulation decays just below h_max
    and diverges just above it (the derived condition is exact, not merely sufficient)."""
    m, k, d = mkd
    h_max = float(max_stable_dt([m], [k], [d])[0])
    below, above = h_max * (1 - margin), h_max * (1 + margin)
    check_stable([m], [k], [d], below)
    with pytest.raises(InvalidParameter, match="h_max"):
        check_stable([m], [k], [d], above)
    with pytest.raises(InvalidParameter):
        check_stable([m], [k], [d], h_max)

    # spectral radius of the one-joint transition matrix, from the derivation
    def rho(h):
        kap, dl = k / m, d / m
        phi = np.array([[1 - h * h * kap, h * (1 - h * dl)], [-h * kap, 1 - h * dl]])
        return max(abs(np.linalg.eigvals(phi)))

    assert rho(above) > 1.0
    assert rho(below) <= 1.0
    if k / m * below**2 > 1e-9:  # k = 0 (or negligible): a marginal pole at 1 (free joint), nothing grows
        assert rho(below) < 1.0

    # the implementation itself, from (e, v) = (1e-3, 1e-3 / h_max) (both modes excited, also for k = 0):
    # divergent just above (rho >= 1.04 for margin >= 0.02), bounded and not growing just below
    x0 = dict(q0=np.full(N, 1e-3), q_eq=np.zeros(N), qd0=1e-3 / h_max)
    p_above = unchecked(params(m, k, d, dt=below), above)
    e_above = np.abs(simulate(p_above, steps=2000, stop_above=1e3, **x0)[:, 0])
    assert e_above.max() > 1e3  # grew by more than 10^6
    e_below = np.abs(simulate(params(m, k, d, dt=below), steps=1500, **x0)[:, 0])
    assert np.all(np.isfinite(e_below)) and e_below.max() <= 1e-2 and e_below[-1] <= e_below.max()


def test_unstable_dt_diverges_in_the_step_function():
    """A concrete case: k/m = 1e4, d/m = 10 -> h_max = 0.01904 s; dt = 0.02 s blows up, 0.018 s converges."""
    h_max = float(max_stable_dt([1.0], [1e4], [10.0])[0])
    assert h_max == pytest.approx(4 / (10 + np.sqrt(100 + 4e4)))
    with pytest.raises(InvalidParameter, match=r"joint 0: m=1.0, k=10000.0, d=10.0"):
        check_stable([1.0], [1e4], [10.0], 0.02)
    p = unchecked(params(1.0, 1e4, 10.0, dt=0.018), 0.02)
    assert np.abs(simulate(p, np.full(N, 0.1), np.zeros(N), 2000, stop_above=1e6)[-1]).max() > 1e6
    p = params(1.0, 1e4, 10.0, dt=0.018)
    assert np.abs(simulate(p, np.full(N, 0.1), np.zeros(N), 2000)[-1]).max() < 1e-6


def test_limiting_cases_of_the_condition():
    """h_max -> 2/omega_n without damping and 2 m/d without stiffness (the classic bounds)."""
    assert max_stable_dt([2.0], [8.0], [1e-12])[0] == pytest.approx(2 / np.sqrt(4.0))
    assert max_stable_dt([2.0], [0.0], [4.0])[0] == pytest.approx(1.0)


@pytest.mark.parametrize(
    ("kw", "pattern"),
    [
        ({"m": 0.0}, "m > 0"),
        ({"d": 0.0}, "d > 0"),
        ({"k": -1.0}, "k >= 0"),
        ({"dt": 0.0}, "dt must be"),
        ({"dt": 1.0}, "not below"),
        ({"lower": 1.0, "upper": 0.0}, "lower <= upper"),
        ({"vmax": 0.0}, "vmax"),
        ({"m": [1.0, 1.0]}, "shape"),
    ],
)
def test_invalid_parameters_are_rejected_at_construction(kw, pattern):
    """Bad gains, an unstable dt, inverted limits, non-positive vmax or a shape mismatch raise."""
    with pytest.raises(InvalidParameter, match=pattern):
        params(**kw)


def test_diagonal_matrices_are_accepted_and_off_diagonal_rejected():
    """M, K, D may be given as diagonal (N, N) matrices (Eq. 7); a coupled matrix is rejected."""
    check_stable(np.diag([1.0, 2.0]), np.diag([10.0, 10.0]), np.diag([5.0, 5.0]), DT)
    with pytest.raises(InvalidParameter, match="diagonal"):
        check_stable(np.ones((2, 2)), np.eye(2), np.eye(2), DT)


@SETTINGS
@given(st.integers(0, 2**31), st.floats(0.1, 2.0), st.floats(1.0, 200.0))
def test_limits_are_never_exceeded_and_masks_report_them(seed, vmax, torque_scale):
    """Under random torques the commanded q_ref stays in [lower, upper], |qd_ref| <= vmax, the masks are
    exactly where a limit is active, and no velocity keeps pushing into a hit limit."""
    rng = np.random.default_rng(seed)
    lower, upper = -rng.uniform(0.1, 1.0, N), rng.uniform(0.1, 1.0, N)
    p = params(1.0, 10.0, 5.0, lower=lower, upper=upper, vmax=vmax)
    q, qd, q_eq = np.zeros(N), np.zeros(N), np.zeros(N)
    for _ in range(300):
        tau = torque_scale * rng.standard_normal(N)
        prev = q
        qd_unclipped = qd + p.dt * p.inv_m * (p.k * (q_eq - q) - p.d * qd + tau)
        out = admittance_step(p, q, qd, q, q_eq, tau)
        q, qd = out.q_ref, out.qd_ref
        assert np.all((q >= lower) & (q <= upper))
        assert np.all(np.abs(qd) <= vmax)
        np.testing.assert_array_equal(out.vel_limited, np.abs(qd_unclipped) > vmax)
        np.testing.assert_array_equal(out.at_lower, q == lower)
        np.testing.assert_array_equal(out.at_upper, q == upper)
        assert np.all(qd[out.at_lower] >= 0.0) and np.all(qd[out.at_upper] <= 0.0)
        free = ~(out.at_lower | out.at_upper)
        np.testing.assert_allclose(q[free], prev[free] + p.dt * qd[free], rtol=0, atol=1e-15)
    assert np.isfinite(q).all()


def test_no_windup_against_a_limit():
    """Pushed into the upper limit for long, the joint leaves it on the first step the push reverses."""
    p = params(1.0, 0.0, 5.0, lower=-0.1, upper=0.1, vmax=1.0)
    q, qd = np.zeros(N), np.zeros(N)
    for _ in range(2000):
        q, qd, at_lower, at_upper, vel = admittance_step(p, q, qd, q, np.zeros(N), np.full(N, 50.0))
    assert np.all(q == 0.1) and np.all(at_upper) and np.all(qd == 0.0)
    out = admittance_step(p, q, qd, q, np.zeros(N), np.full(N, -50.0))
    assert np.all(out.q_ref < 0.1) and not out.at_upper.any()


def test_measured_q_drives_the_spring():
    """Eq. 7 uses the measured q in the spring: a lagging q changes qdd, q_ref integrates its own state."""
    p = params(1.0, 100.0, 10.0)
    q_ref, qd_ref, q_eq = np.zeros(N), np.zeros(N), np.zeros(N)
    q_meas = np.full(N, -0.01)  # robot lags behind the reference
    out = admittance_step(p, q_ref, qd_ref, q_meas, q_eq, np.zeros(N))
    np.testing.assert_allclose(out.qd_ref, DT * 100.0 * 0.01)  # qdd = k (q_eq - q) / m = 1 rad/s^2
    np.testing.assert_allclose(out.q_ref, DT * out.qd_ref)


def test_limit_and_integrate_clips_velocity_then_position():
    """The shared limiter: velocity clipped to +-vmax, position into the box, pushing velocity zeroed."""
    out = limit_and_integrate(
        np.array([0.0, 0.95, -0.95]),
        np.array([5.0, 2.0, -0.5]),
        0.1,
        np.full(3, -1.0),
        np.full(3, 1.0),
        np.full(3, 1.0),
    )
    np.testing.assert_allclose(out.q_ref, [0.1, 1.0, -1.0])
    np.testing.assert_allclose(out.qd_ref, [1.0, 0.0, 0.0])
    assert out.vel_limited.tolist() == [True, True, False]
    assert out.at_upper.tolist() == [False, True, False] and out.at_lower.tolist() == [False, False, True]


def test_the_reference_runs_no_further_than_the_lead_bound_ahead_of_a_joint_held_back():
    """A joint held still (a hand against a wall) under a steady push: the admittance alone winds q_ref up without
    bound; bound_lead keeps it within lead_max of the measured q and zeroes the velocity that would carry it on,
    and the push reversed takes it back at once."""
    p = params(1.0, 0.0, 5.0, lower=-3.0, upper=3.0, vmax=2.0)
    q_meas, lead = np.zeros(N), 0.1
    q, qd = np.zeros(N), np.zeros(N)
    free_q, free_qd = np.zeros(N), np.zeros(N)
    held_any = False
    for _ in range(1000):
        free = admittance_step(p, free_q, free_qd, q_meas, np.zeros(N), np.full(N, 20.0))
        free_q, free_qd = free.q_ref, free.qd_ref
        r, held = bound_lead(admittance_step(p, q, qd, q_meas, np.zeros(N), np.full(N, 20.0)), q, q_meas, lead)
        q, qd = r.q_ref, r.qd_ref
        held_any |= held
    assert np.all(free_q > 1.0)  # wound up
    assert held_any and np.allclose(q, lead) and np.all(qd == 0.0)
    r, held = bound_lead(admittance_step(p, q, qd, q_meas, np.zeros(N), np.full(N, -20.0)), q, q_meas, lead)
    assert not held and np.all(r.q_ref < lead)


def test_the_lead_bound_does_not_drag_the_reference_after_a_joint_pushed_away():
    """The world pushes the joint away from its reference (q 0.3 rad below it): the bound lets the reference come
    back toward q, or stay, but never follow q further, so the servo holds as stiffly as before."""
    prev, q_meas = np.full(N, 0.3), np.zeros(N)
    lo, hi = lead_window(prev, q_meas, 0.1)
    np.testing.assert_allclose(lo, -0.1)
    np.testing.assert_allclose(hi, 0.3)
    p = params(1.0, 0.0, 5.0, lower=-3.0, upper=3.0, vmax=2.0)
    r, held = bound_lead(admittance_step(p, prev, np.zeros(N), q_meas, np.zeros(N), np.zeros(N)), prev, q_meas, 0.1)
    assert not held and np.allclose(r.q_ref, prev)  # (no push: it stays)
    r, held = bound_lead(admittance_step(p, prev, np.full(N, 1.0), q_meas, np.zeros(N), np.zeros(N)), prev, q_meas,
                         0.1)
    assert held and np.allclose(r.q_ref, prev) and np.all(r.qd_ref == 0.0)  # (no further from q)


def _array_step(p: AdmittanceParams, q_ref, qd_ref, q, q_eq, tau, lead_max):
    """Eq. 7 with its limits and the lead bound as the formula over arrays (what these functions computed with
    numpy calls until issue 16 moved them onto floats), the reference the floats must equal bit for bit."""
    qd = qd_ref + (p.k * (q_eq - q) - p.d * qd_ref + tau) * p.inv_m * p.dt
    vel = np.abs(qd) > p.vmax
    qd = np.maximum(np.minimum(qd, p.vmax), -p.vmax)
    qn = qd * p.dt + q_ref
    at_lo, at_hi = qn <= p.lower, qn >= p.upper
    qn = np.minimum(np.maximum(qn, p.lower), p.upper)
    qd = np.where((at_lo & (qd < 0.0)) | (at_hi & (qd > 0.0)), 0.0, qd)
    lo, hi = np.minimum(q - lead_max, q_ref), np.maximum(q + lead_max, q_ref)
    over, under = qn > hi, qn < lo
    held = None
    if over.any() or under.any():
        qn = np.clip(qn, lo, hi)
        qd = np.where((over & (qd > 0.0)) | (under & (qd < 0.0)), 0.0, qd)
        held = over | under
    return qn, qd, at_lo, at_hi, vel, held


special = st.sampled_from([0.0, -0.0, 1e-300, 1e300, -1e300, np.inf, -np.inf, np.nan, -1.5, 1.5, 2.0, -2.0])
AT_REST_ON_THE_LIMITS = [(-1.5, 0.0, -1.5, -1.5, 0.0), (1.5, 0.0, 1.5, 1.5, 0.0), (-1.5, -2.0, -1.5, -1.5, 0.0),
                         (0.5, 2.5, 0.5, 0.5, 0.0), (1.0, 0.0, 1.0, 1.0, 0.0), (0.0, 2.0, 0.0, 0.0, 0.0),
                         (0.1, -3.0, 0.1, 0.1, 0.0)]  # (q_ref, qd_ref, q, q_eq, tau) per joint
values = st.one_of(st.floats(-4.0, 4.0), st.floats(allow_nan=True, allow_infinity=True), special)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(*[values] * 5), min_size=N, max_size=N), st.floats(0.0, 0.5),
       st.sampled_from([(1.0, 50.0, 20.0), (2.0, 0.0, 5.0), (0.5, 300.0, 30.0)]))
@example(AT_REST_ON_THE_LIMITS, 0.0, (1.0, 50.0, 20.0))
@example(AT_REST_ON_THE_LIMITS, 0.1, (2.0, 0.0, 5.0))
def test_the_float_steps_equal_the_array_formula_bit_for_bit_nan_and_limits_included(joints, lead_max, mkd):
    """The arm controller's Eq. 7 step (`admittance_floats`) and lead bound (`hold_lead_floats`), one joint at a
    time on floats, give exactly what the formula over arrays gives: every value, every limit mask and the joints
    held back, also where an input is NaN, infinite or huge (a NaN command stays NaN: it goes out as JSON null, which
    the sim's shell rejects; it is not clipped into a plausible one), and with the numpy functions' wrappers
    (`admittance_step`, `bound_lead`) agreeing too."""
    m, k, d = mkd
    p = params(m, k, d, lower=-1.5, upper=np.array([1.5, 2.0, 0.5, 1.0, 1.5, 3.0, 0.1]), vmax=2.0)
    q_ref, qd_ref, q, q_eq, tau = (np.array(c) for c in zip(*joints, strict=True))
    with np.errstate(all="ignore"):  # (inf - inf, inf * 0: NaN, as asked)
        tau = tau * 100.0
        want = _array_step(p, q_ref, qd_ref, q, q_eq, tau, lead_max)
        got = admittance_floats(p, q_ref.tolist(), qd_ref.tolist(), q.tolist(), q_eq.tolist(), tau.tolist())
        r, v = got[0], got[1]
        held = hold_lead_floats(r, v, q_ref.tolist(), q.tolist(), lead_max)
        wrapped, wrapped_held = bound_lead(admittance_step(p, q_ref, qd_ref, q, q_eq, tau), q_ref, q, lead_max)
    for a, b in ((r, want[0]), (v, want[1]), (wrapped.q_ref, want[0]), (wrapped.qd_ref, want[1])):
        np.testing.assert_array_equal(np.array(a), b)  # (NaN where NaN; -0.0 == 0.0)
    for a, b in zip(got[2:], want[2:5], strict=True):
        assert list(a) == b.tolist()
    assert (held is None) == (want[5] is None) == (not wrapped_held)
    if held is not None:
        assert held == want[5].tolist()
