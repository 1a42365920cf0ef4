"""Properties of the modelled operator (locoman.ingest.operator.ModelledOperator): determinism per seed, the
displacement bound, the reaction delay, target sequencing, and the baseline's manual control-point switching."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from locoman.ingest.operator import ModelledOperator
from locoman.schemas.config import OperatorModelConfig

DT = 0.01  # [s] operator tick
QUIET = OperatorModelConfig(noise_m=0.0)
FAR = np.array([1.0, 0.0, 0.0])  # [m] a target far from the hand at the origin


def times(seconds: float, start: float = 0.0):
    return [start + k * DT for k in range(round(seconds / DT))]


def test_needs_a_target():
    """No targets is rejected at construction."""
    with pytest.raises(ValueError, match="at least one target"):
        ModelledOperator(QUIET, [], "shared", 0)


def test_same_seed_gives_identical_outputs_and_another_seed_does_not():
    """The noise stream is seeded: the same seed and inputs reproduce r bit for bit."""
    cfg = OperatorModelConfig()
    runs = []
    for seed in (3, 3, 4):
        op = ModelledOperator(cfg, [FAR, -FAR], "baseline", seed)
        runs.append(np.array([op.step(t, np.array([0.1 * t, 0.0, 0.0])).r for t in times(4.0)]))
    np.testing.assert_array_equal(runs[0], runs[1])
    assert not np.array_equal(runs[0], runs[2])


@given(arrays(float, 3, elements=st.floats(-3.0, 3.0)), arrays(float, 3, elements=st.floats(-3.0, 3.0)),
       st.floats(0.1, 20.0), st.sampled_from(["shared", "baseline"]))
@settings(max_examples=50, deadline=None)
def test_displacement_never_exceeds_r_max_without_noise(target, hand, gain, mode):
    """|r| <= r_max for any target, hand and gain (noise off)."""
    cfg = OperatorModelConfig(noise_m=0.0, gain=gain)
    op = ModelledOperator(cfg, [target], mode, 0)
    for t in times(0.5):
        assert np.linalg.norm(op.step(t, hand).r) <= cfg.r_max * (1 + 1e-12)


def test_displacement_with_noise_stays_within_r_max_plus_the_noise_bound():
    """With tracking noise of std s: |r| <= r_max + 6 s (3-D normal, seeded), and the noise is really there."""
    cfg = OperatorModelConfig()
    op = ModelledOperator(cfg, [FAR], "shared", 1)
    r = np.array([op.step(t, np.zeros(3)).r for t in times(20.0)])
    assert np.all(np.linalg.norm(r, axis=1) <= cfg.r_max + 6 * cfg.noise_m)
    assert np.std(r[:, 1]) == pytest.approx(cfg.noise_m, rel=0.1)


@pytest.mark.parametrize("reaction_s", [0.0, 0.25, 0.5])
def test_output_reacts_to_a_hand_jump_only_after_the_reaction_delay(reaction_s):
    """The hand jumps at t = 1 s; r follows the old hand until t = 1 + reaction_s, then the new one
    (reaction_s = 0: at the jump's own tick)."""
    cfg = OperatorModelConfig(noise_m=0.0, reaction_s=reaction_s)
    tgt = np.array([0.05, 0.0, 0.0])
    p0, p1 = np.zeros(3), np.array([0.0, 0.05, 0.0])  # both far from the target (no dwell)
    op = ModelledOperator(cfg, [tgt], "shared", 0)
    t_jump = 1.0
    first_new = None
    for t in times(2.0):
        r = op.step(t, p0 if t < t_jump - 1e-9 else p1).r
        if t < t_jump + cfg.reaction_s - DT / 2:
            np.testing.assert_allclose(r, tgt - p0, atol=1e-12)
        elif first_new is None and np.allclose(r, tgt - p1, atol=1e-12):
            first_new = t
    assert first_new is not None and abs(first_new - (t_jump + cfg.reaction_s)) <= DT / 2


def _reach_all(op: ModelledOperator, targets, seconds: float):
    """Put the hand on the current target at every tick; return the outputs."""
    outs = []
    for t in times(seconds):
        outs.append(op.step(t, targets[op.i].copy()))
    return outs


def test_target_advances_after_the_dwell_and_loops():
    """On the target for dwell_s -> reached + 1 and the next target; after the last, back to the first."""
    cfg = QUIET
    targets = [np.array([0.5, 0.2, 1.0]), np.array([0.5, -0.2, 1.0])]
    op = ModelledOperator(cfg, targets, "shared", 0, loop=True)
    outs = _reach_all(op, targets, 3.0)
    t_first = next(k for k, o in enumerate(outs) if o.reached == 1) * DT
    assert abs(t_first - cfg.dwell_s) <= DT / 2  # the hand starts on target 0: no reaction delay to wait for
    assert all(o.target == 0 for o in outs[: round(cfg.dwell_s / DT)])
    # the hand is on target 1 from the next tick, seen reaction_s later, then held dwell_s
    t_second = next(k for k, o in enumerate(outs) if o.reached == 2) * DT
    assert abs(t_second - (t_first + DT + cfg.reaction_s + cfg.dwell_s)) <= 1.5 * DT
    assert outs[round(t_second / DT)].target == 0  # looped
    assert max(o.reached for o in outs) >= 3


def test_without_loop_the_operator_stops_after_the_last_target():
    """loop = False: after the last target r = 0 for good and the target index stays on the last one."""
    targets = [np.array([0.5, 0.2, 1.0]), np.array([0.5, -0.2, 1.0])]
    op = ModelledOperator(OperatorModelConfig(), targets, "shared", 0, loop=False)
    outs = _reach_all(op, targets, 3.0)
    k = next(k for k, o in enumerate(outs) if o.reached == 2)
    assert op.done
    for o in outs[k + 1:]:  # from the tick after the last target was reached
        assert o.reached == 2 and o.target == 1 and np.all(o.r == 0.0)


def test_a_press_counts_as_reaching_the_target():
    """pressed = True starts the dwell even with the hand away from the target."""
    op = ModelledOperator(QUIET, [FAR, -FAR], "shared", 0)
    outs = [op.step(t, np.zeros(3), pressed=True) for t in times(QUIET.dwell_s + 2 * DT)]
    assert outs[-1].reached == 1 and outs[-1].target == 1


def test_baseline_switches_to_the_base_when_stalled_and_back_near_the_target():
    """Baseline: hand still and far -> after stall_s the person starts switching (r = 0 for switch_s), then
    drives the base (planar r); once the target is within base_reach_m (seen after the reaction delay) they
    switch back (r = 0 again for switch_s) to 'ee'."""
    cfg = OperatorModelConfig()  # with noise: r must still be exactly 0 while switching
    op = ModelledOperator(cfg, [FAR], "baseline", 0)
    t_base = cfg.stall_s + cfg.switch_s
    hand = np.zeros(3)
    for t in times(t_base + 1.0):
        o = op.step(t, hand)
        if t < cfg.stall_s - DT / 2:
            assert o.control_point == "ee" and np.linalg.norm(o.r) > 0.1
        elif cfg.stall_s + DT / 2 < t < t_base - DT / 2:
            assert o.control_point == "ee" and np.all(o.r == 0.0), t
        elif t > t_base + DT / 2:
            assert o.control_point == "base" and np.linalg.norm(o.r[:2]) > 0.1, t
            assert abs(o.r[2]) < 6 * cfg.noise_m  # the base drives in the plane
    assert op.switches == 1
    # the base brings the target within reach
    t_near = t_base + 1.0
    hand = FAR - np.array([cfg.base_reach_m * 0.5, 0.0, 0.0])
    t_ee = t_near + cfg.reaction_s + cfg.switch_s
    for t in times(cfg.reaction_s + cfg.switch_s + 0.2, start=t_near):
        o = op.step(t, hand)
        if t_near + cfg.reaction_s + DT / 2 < t < t_ee - DT / 2:
            assert o.control_point == "base" and np.all(o.r == 0.0), t
        elif t > t_ee + DT / 2:
            assert o.control_point == "ee", t
    assert op.switches == 2


def test_a_stall_is_noticed_only_after_the_reaction_delay():
    """The person sees the hand reaction_s late, its speed included: a hand that stops at t_stop cannot look
    stalled before t_stop + reaction_s, so the switch to 'base' completes no earlier than
    t_stop + reaction_s + stall_s + switch_s (and, with a ~0.1 s speed window, not much later)."""
    cfg = OperatorModelConfig(noise_m=0.0)
    op = ModelledOperator(cfg, [FAR], "baseline", 0)
    t_stop, v = 2.0, 0.1  # [s], [m/s] the hand slides along y (far from the target), then stops
    t_base = None
    for t in times(5.0):
        hand = np.array([0.0, v * min(t, t_stop), 0.0])
        if op.step(t, hand).control_point == "base" and t_base is None:
            t_base = t
    earliest = t_stop + cfg.reaction_s + cfg.stall_s + cfg.switch_s
    assert t_base is not None
    assert earliest - DT / 2 <= t_base <= earliest + 0.1 + 2 * DT, (t_base, earliest)


def test_shared_mode_never_switches():
    """Shared (the paper's method): however long the hand stalls, the control point stays on the hand and
    the operator keeps pushing."""
    op = ModelledOperator(OperatorModelConfig(), [FAR], "shared", 0)
    for t in times(10.0):
        o = op.step(t, np.zeros(3))
        assert o.control_point == "ee" and np.linalg.norm(o.r) > 0.1
    assert op.switches == 0


def test_profiles_are_deterministic_per_seed_within_their_ranges_and_differ_between_seeds():
    """draw_profile: the same seed draws the same person; every value lies in its stated range; 20 seeds give 20
    different people spread over the ranges (not all in one corner); the "fixed" set keeps the scenario's."""
    from locoman.ingest.profiles import FIELDS, apply_profile, draw_profile, profile_set

    ps = profile_set("people")
    draws = [draw_profile(ps, s) for s in range(20)]
    assert draws == [draw_profile(ps, s) for s in range(20)]
    for f in FIELDS:
        lo, hi = getattr(ps, f)
        xs = [d[f] for d in draws]
        assert all(lo <= x <= hi for x in xs), f
        assert len(set(xs)) == 20 and max(xs) - min(xs) > 0.5 * (hi - lo), f
    base = OperatorModelConfig(gain=0.1, rate_gain=0.2, switch_s=1.0)
    p = apply_profile(base, draws[3], "anticipate")
    k = draws[3]["gain_scale"]
    assert p.gain == pytest.approx(0.1 * k) and p.rate_gain == pytest.approx(0.2 * k)
    assert p.switch_s == draws[3]["anticipate_switch_s"] and p.reaction_s == draws[3]["reaction_s"]
    assert apply_profile(base, draws[3]).switch_s == draws[3]["switch_s"]
    fixed = apply_profile(base, draw_profile(profile_set("fixed"), 5))
    assert (fixed.gain, fixed.reaction_s, fixed.switch_s, fixed.noise_m) == (0.1, base.reaction_s, 1.0, base.noise_m)
    with pytest.raises(ValueError, match="unknown operator profile set"):
        profile_set("nobody")


def test_the_anticipating_baseline_switches_ahead_of_a_stall_and_back_near_the_target():
    """switch_rule "anticipate": a target seen beyond reach_m (floor plane) from the rest point makes the person
    switch to the base at once (here from the first step: the start is seen before any delay; no stall needed, the
    hand still moving), for switch_s with no input; once the base brings the target within base_reach_m (seen
    reaction_s late) they switch back; a target within reach is reached without a switch."""
    cfg = OperatorModelConfig(noise_m=0.0, switch_rule="anticipate", reach_m=0.3, base_reach_m=0.15, switch_s=0.3)
    op = ModelledOperator(cfg, [FAR], "baseline", 0)
    t_base = None
    for t in times(2.0):
        hand = np.array([0.1 * t, 0.0, 0.0])  # moving: never a stall
        o = op.step(t, hand, rest=np.zeros(3))
        if t < cfg.switch_s - DT / 2:
            assert np.all(o.r == 0.0), t  # switching: no input
        if o.control_point == "base" and t_base is None:
            t_base = t
    assert t_base == pytest.approx(cfg.switch_s, abs=1.5 * DT)
    assert t_base < cfg.stall_s + cfg.switch_s  # ahead of what the stall rule could do
    t0 = 2.0
    rest = FAR - np.array([0.1, 0.0, 0.0])  # the base brought the target within base_reach_m
    for t in times(cfg.reaction_s + cfg.switch_s + 0.2, start=t0):
        o = op.step(t, rest, rest=rest)
    assert o.control_point == "ee" and op.switches == 2
    near = ModelledOperator(cfg, [np.array([0.2, 0.0, 0.0])], "baseline", 0)
    for t in times(2.5):
        hand = np.array([min(0.1 * t, 0.2), 0.0, 0.0])  # the arm gets there
        assert near.step(t, hand, rest=np.zeros(3)).control_point == "ee"
    assert near.switches == 0 and near.reached == 1
    with pytest.raises(ValueError, match="must be below reach_m"):
        OperatorModelConfig(switch_rule="anticipate", reach_m=0.1, base_reach_m=0.15)
