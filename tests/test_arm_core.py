"""Properties of the arm controller core (locoman.arm.core.ArmController): Eq. 7 admittance with Eq. 10 torque,
the Eq. 12 Cartesian mode, baseline weights, e-stop hold, bumpless start and the joint limits."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from locoman.arm.core import ArmController
from locoman.core.model import ArmKinematics
from locoman.schemas.config import ArmConfig
from locoman.shell.inputs import NONE, OperatorTick

DT = 0.001  # [s]
CFG = ArmConfig()
KIN = {a: ArmKinematics(a) for a in ("left", "right")}


def force(f, mode="shared", cp="ee", active=True) -> OperatorTick:
    return OperatorTick("force", np.asarray(f, float), np.zeros(3), mode, cp, active, 0)


def velocity(xd, input="velocity", mode="shared", cp="ee") -> OperatorTick:
    return OperatorTick(input, np.zeros(3), np.asarray(xd, float), mode, cp, True, 0)


def run(ctl: ArmController, q: np.ndarray, w, op: OperatorTick, n: int, estop: bool = False):
    """n ticks with a perfectly tracking arm (measured q = last q_ref) and J at q; returns (q, outputs)."""
    outs = []
    for _ in range(n):
        _, J = KIN[ctl.arm].jacobian(q)
        out = ctl.step(q, J, np.asarray(w, float), op, estop)
        outs.append(out)
        q = out.q_ref
    return q, outs


@pytest.mark.parametrize("arm", ["left", "right"])
def test_zero_force_from_a_displaced_posture_returns_toward_q_eq(arm):
    """f = 0: the Eq. 7 spring pulls q_ref back to q_eq; with these overdamped gains every joint's error
    shrinks monotonically without overshoot."""
    ctl = ArmController(arm, CFG, DT)
    q0 = np.clip(ctl.q_eq + 0.3 * np.array([1, 1, 1, 1, -1, 1]), ctl.lower, ctl.upper)
    e0 = q0 - ctl.q_eq
    q, outs = run(ctl, q0, np.ones(3), force(np.zeros(3)), 2000)
    errs = np.array([o.q_ref - ctl.q_eq for o in outs])  # (n, 6)
    assert np.all(np.diff(np.abs(errs), axis=0) <= 1e-15)
    assert np.all(errs * np.sign(e0) >= 0)  # no overshoot
    assert np.linalg.norm(q - ctl.q_eq) < 0.3 * np.linalg.norm(e0)


@given(arrays(float, 3, elements=st.floats(-1000.0, 1000.0)))
@settings(max_examples=30, deadline=None)
def test_zero_weight_gives_zero_torque(f):
    """W = 0 on every axis: tau = J^T W f = 0 (Eq. 10), so q_ref moves exactly as with f = 0 (the spring)."""
    a, b = ArmController("left", CFG, DT), ArmController("left", CFG, DT)
    q0 = a.q_eq + 0.1
    qa, oa = run(a, q0, np.zeros(3), force(f), 50)
    qb, _ = run(b, q0, np.zeros(3), force(np.zeros(3)), 50)
    np.testing.assert_array_equal(qa, qb)
    assert all(np.all(o.f_arm == 0.0) for o in oa)
    np.testing.assert_array_equal(oa[-1].f_in, f)


def test_estop_holds_q_ref_with_zero_velocity():
    """E-stop: q_ref stays where it was, qd_ref = 0, no input reported, for as long as it lasts."""
    ctl = ArmController("left", CFG, DT)
    q, outs = run(ctl, ctl.q_eq, np.ones(3), force([50.0, 0.0, 30.0]), 200)
    assert np.any(outs[-1].qd_ref != 0.0)
    held = outs[-1].q_ref.copy()
    for _ in range(100):
        _, J = KIN["left"].jacobian(q)
        out = ctl.step(q, J, np.ones(3), force([50.0, 0.0, 30.0]), True)
        np.testing.assert_array_equal(out.q_ref, held)
        assert np.all(out.qd_ref == 0.0) and out.input == "none" and np.all(out.f_in == 0.0)
    # release: starts again from rest (no velocity stored from before the e-stop), only the spring acts:
    # qd_ref = dt M^-1 K (q_eq - q)
    _, J = KIN["left"].jacobian(held)
    out = ctl.step(held, J, np.ones(3), force(np.zeros(3)), False)
    np.testing.assert_allclose(out.qd_ref, DT * CFG.K / CFG.M * (ctl.q_eq - held), rtol=1e-9, atol=1e-15)


big_f = arrays(float, 3, elements=st.floats(-1000.0, 1000.0))
big_v = arrays(float, 3, elements=st.floats(-10.0, 10.0))
unit3 = arrays(float, 3, elements=st.floats(0.0, 1.0))


@given(st.sampled_from(["left", "right"]), st.sampled_from(["force", "velocity"]), big_f, big_v, unit3,
       arrays(float, 6, elements=st.floats(0.0, 1.0)))
@settings(max_examples=25, deadline=None)
def test_joint_limits_are_never_exceeded(arm, inp, f, xd, w, s):
    """Large forces (up to 1 kN) or velocities (up to 10 m/s) for 300 ticks from any posture inside the limits:
    q_ref stays in [lower, upper] and |qd_ref| <= vmax * vel_scale at every tick."""
    ctl = ArmController(arm, CFG, DT)
    q0 = ctl.lower + s * (ctl.upper - ctl.lower)
    op = force(f) if inp == "force" else velocity(xd)
    _, outs = run(ctl, q0, w, op, 300)
    vmax = ctl.params.vmax
    for o in outs:
        assert np.all(o.q_ref >= ctl.lower) and np.all(o.q_ref <= ctl.upper)
        assert np.all(np.abs(o.qd_ref) <= vmax)


def test_baseline_weights():
    """Baseline: control point 'ee' -> W = 1 whatever the VTR weight (the arm takes all of f); 'base' -> W = 0
    (the arm takes nothing and only the spring moves it)."""
    f = np.array([40.0, -20.0, 10.0])
    w_vtr = np.array([0.2, 0.5, 0.0])
    a = ArmController("left", CFG, DT)
    _, oa = run(a, a.q_eq, w_vtr, force(f, mode="baseline", cp="ee"), 5)
    np.testing.assert_array_equal(oa[-1].w, np.ones(3))
    np.testing.assert_array_equal(oa[-1].f_arm, f)
    ref = ArmController("left", CFG, DT)
    _, oref = run(ref, ref.q_eq, np.ones(3), force(f), 5)  # shared with W = 1: the same as baseline 'ee'
    np.testing.assert_array_equal(oa[-1].q_ref, oref[-1].q_ref)
    b = ArmController("left", CFG, DT)
    qb, ob = run(b, b.q_eq + 0.05, w_vtr, force(f, mode="baseline", cp="base"), 5)
    np.testing.assert_array_equal(ob[-1].w, np.zeros(3))
    np.testing.assert_array_equal(ob[-1].f_arm, np.zeros(3))
    c = ArmController("left", CFG, DT)
    qc, _ = run(c, c.q_eq + 0.05, w_vtr, force(np.zeros(3)), 5)
    np.testing.assert_array_equal(qb, qc)


def test_first_step_is_bumpless():
    """The first q_ref is the measured q (clipped into the limits): exactly under e-stop or at rest at q_eq,
    and within the one-step spring motion dt^2 K/M |q_eq - q| otherwise."""
    J = KIN["left"].jacobian(np.zeros(6))[1]
    ctl = ArmController("left", CFG, DT)
    q = ctl.q_eq + 0.2
    np.testing.assert_array_equal(ctl.step(q, J, np.ones(3), NONE, True).q_ref, q)
    ctl = ArmController("left", CFG, DT)
    np.testing.assert_array_equal(ctl.step(ctl.q_eq, J, np.ones(3), NONE, False).q_ref, ctl.q_eq)
    ctl = ArmController("left", CFG, DT)
    out = ctl.step(q, J, np.ones(3), NONE, False)
    assert np.all(np.abs(out.q_ref - q) <= DT * DT * CFG.K / CFG.M * 0.2 * (1 + 1e-9))
    ctl = ArmController("left", CFG, DT)
    outside = ctl.upper + 0.5
    out = ctl.step(outside, J, np.ones(3), NONE, True)
    np.testing.assert_array_equal(out.q_ref, ctl.upper)


def test_reset_starts_over_bumpless_from_the_new_posture():
    """After reset (a new sim clock) the next q_ref is the newly measured q, at rest, wherever the old run left
    q_ref: a restarted sim's robot is at home, and the old reference would be a jump."""
    J = KIN["left"].jacobian(np.zeros(6))[1]
    ctl = ArmController("left", CFG, DT)
    run(ctl, ctl.q_eq + 0.3, np.zeros(3), force([0.0, 30.0, 0.0]), 200)
    assert np.abs(ctl.qd_ref).max() > 0
    ctl.reset()
    out = ctl.step(ctl.q_eq, J, np.ones(3), NONE, True)
    np.testing.assert_array_equal(out.q_ref, ctl.q_eq)
    np.testing.assert_array_equal(out.qd_ref, np.zeros(6))


@pytest.mark.parametrize("xd", [[0.05, 0.0, 0.0], [0.0, -0.05, 0.0], [0.0, 0.0, 0.05], [0.03, 0.03, -0.03]])
@pytest.mark.parametrize("inp", ["velocity", "object"])
def test_cartesian_input_moves_the_hand_along_the_command(xd, inp):
    """Eq. 12 with W = 1: over 0.2 s the hand (ArmKinematics, torso_2) moves by ~xd* T along xd*."""
    xd = np.asarray(xd)
    ctl = ArmController("left", CFG, DT)
    q0 = ctl.q_eq
    q, outs = run(ctl, q0, np.ones(3), velocity(xd, input=inp), 200)
    dp = KIN["left"].jacobian(q)[0] - KIN["left"].jacobian(q0)[0]
    expect = xd * 200 * DT
    assert dp @ expect / (np.linalg.norm(dp) * np.linalg.norm(expect)) > 0.999
    assert np.linalg.norm(dp - expect) < 0.05 * np.linalg.norm(expect)
    assert outs[-1].input == inp
    np.testing.assert_array_equal(outs[-1].xd_in, xd)
    np.testing.assert_array_equal(outs[-1].xd_arm, xd)


def test_cartesian_input_with_zero_weight_gives_no_motion():
    """W = 0: xdot = W xd* = 0, q_ref does not move at all; W = (1, 0, 1) removes the y motion only."""
    ctl = ArmController("left", CFG, DT)
    q0 = ctl.q_eq + 0.05
    q, outs = run(ctl, q0, np.zeros(3), velocity([0.05, 0.05, 0.05]), 100)
    np.testing.assert_array_equal(q, q0)
    assert np.all(outs[-1].xd_arm == 0.0) and np.all(outs[-1].qd_ref == 0.0)
    ctl = ArmController("left", CFG, DT)
    q, _ = run(ctl, ctl.q_eq, np.array([1.0, 0.0, 1.0]), velocity([0.05, 0.05, 0.0]), 200)
    dp = KIN["left"].jacobian(q)[0] - KIN["left"].jacobian(ctl.q_eq)[0]
    assert dp[0] == pytest.approx(0.01, rel=0.05)
    assert abs(dp[1]) < 0.02 * abs(dp[0]) and abs(dp[2]) < 0.02 * abs(dp[0])


def test_inactive_input_is_no_input():
    """An inactive tick (tracking lost / stale) gives f_in = 0 and input 'none', even if it carries a force."""
    ctl = ArmController("left", CFG, DT)
    _, outs = run(ctl, ctl.q_eq, np.ones(3), force([100.0, 0.0, 0.0], active=False), 20)
    assert outs[-1].input == "none" and np.all(outs[-1].f_in == 0.0)
    np.testing.assert_array_equal(outs[-1].q_ref, ctl.q_eq)


def test_object_input_holds_the_hands_rotation_about_the_line_between_the_hands():
    """Two hands holding a box (object input): the arm lowers the hand 0.2 m (the commanded posture tracked, as a
    perfect servo) with its orientation kept where the hold began (arm.object_hold_gain). Free (gain 0: position
    only, as Eq. 12 alone), the same motion turns the hand 0.6 rad about y, and two ball hands turn the box with
    them (scenarios/README.md)."""
    from locoman.core import model as rm
    from locoman.core.dls import held_rotation_rate

    y = np.array([0.0, 1.0, 0.0])
    kin = ArmKinematics("left")
    home = rm.home_q()
    turned = {}
    for gain in (5.0, 0.0):
        ctl = ArmController("left", ArmConfig(object_hold_gain=gain), 0.004)
        q = np.array([home[j] for j in rm.ARM_JOINTS["left"]])
        R0, _ = kin.rotation(q)
        p0, _ = kin.jacobian(q)
        op = OperatorTick("object", np.zeros(3), np.array([0.0, 0.0, -0.1]), "shared", "ee", True, 1)
        for _ in range(500):  # 2 s at 0.1 m/s
            _, J = kin.jacobian(q)
            q = ctl.step(q, J, np.ones(3), op, False).q_ref
        R, _ = kin.rotation(q)
        p, _ = kin.jacobian(q)
        np.testing.assert_allclose(p - p0, [0.0, 0.0, -0.2], atol=2e-3)
        theta = -held_rotation_rate(R, R0, 1.0)  # the rotation vector from the start [rad]
        turned[gain] = (abs(float(theta @ y)), float(np.linalg.norm(theta)))  # about y, and in all
    assert turned[5.0][1] < 0.02 and turned[0.0][0] > 0.3, turned


@pytest.mark.parametrize("arm", ["left", "right"])
def test_a_hand_held_back_does_not_wind_the_reference_up(arm):
    """The operator pushes for 2 s and the arm does not move (measured q fixed: a hand against a wall): q_ref leads q
    by at most arm.lead_max_rad, the command says it is limited, and a perfectly tracking arm under the same push
    goes much further."""
    ctl = ArmController(arm, CFG, DT)
    q0 = ctl.q_eq.copy()
    _, J = KIN[arm].jacobian(q0)
    outs = [ctl.step(q0, J, np.ones(3), force([40.0, 0.0, 0.0]), False) for _ in range(2000)]
    lead = np.abs(outs[-1].q_ref - q0).max()
    assert lead <= CFG.lead_max_rad + 1e-12 and outs[-1].limited, lead
    q_free, _ = run(ArmController(arm, CFG, DT), q0, np.ones(3), force([40.0, 0.0, 0.0]), 2000)
    assert np.abs(q_free - q0).max() > 3 * CFG.lead_max_rad
