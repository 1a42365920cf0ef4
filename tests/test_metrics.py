"""The session metrics the evaluation and the report share (locoman.sessions.metrics), on hand-made streams:
the operator's input starts, the dead time, the weight swings (the chatter measure)."""

from __future__ import annotations

from types import SimpleNamespace as NS

import numpy as np
import pytest

from locoman.sessions.metrics import dead_s, input_starts, swings, w_swings

DT = 0.004  # [s]


def force(k: int, f: float, tracking: bool = True, inp: str = "force") -> NS:
    return NS(stamp_ns=int(k * DT * 1e9), f=[f, 0.0, 0.0], tracking=tracking, input=inp)


def test_input_starts_count_pushes_with_hysteresis_not_noise():
    """A push is counted when |f| reaches 2 N from below 1 N: noise around 1.5 N is not a new push; an
    untracked or autonomous (velocity) input is no person's push."""
    f = [0.0] * 10 + [5.0] * 10 + [1.5, 2.5] * 5 + [0.0] * 10 + [3.0] * 5
    msgs = [force(k, x) for k, x in enumerate(f)]
    assert input_starts({"left": msgs}, ["left"]) == 2
    assert input_starts({"left": [force(k, 5.0, tracking=False) for k in range(10)]}, ["left"]) == 0
    assert input_starts({"left": [force(k, 5.0, inp="velocity") for k in range(10)]}, ["left"]) == 0


def test_dead_time_is_engaged_without_hand_motion():
    """1 s engaged, the hand moving at 0.1 m/s for the first 0.6 s and still after: 0.4 s dead; the part not
    engaged does not count."""
    n = 500  # 2 s of scene samples
    x = np.minimum(np.arange(n) * DT, 0.6) * 0.1
    scene = [NS(stamp_ns=int(k * DT * 1e9), ee_pos={"left": [float(x[k]), 0.0, 1.0]}) for k in range(n)]
    forces = {"left": [force(k, 10.0) for k in range(250)]}  # engaged the first 1 s
    assert dead_s(scene, forces, ["left"], DT, DT) == pytest.approx(0.4, abs=2 * DT)


def test_weight_swings_count_chatter_not_one_slow_dip():
    """A slow fall of w to 0 and back is 2 swings; 5 Hz chatter between 0.3 and 1 for 2 s is ~20; wiggles
    smaller than SWING_W (0.3) are none."""
    t = np.arange(0, 10, DT)
    dip = np.clip(np.abs(t - 5.0) - 1.0, 0.0, 1.0)
    assert swings(dip) == 2
    chatter = np.where((t > 3) & (t < 5), 0.65 + 0.35 * np.sign(np.sin(2 * np.pi * 5 * t)), 1.0)
    assert 18 <= swings(chatter) <= 21
    assert swings(1.0 - 0.2 * np.abs(np.sin(t))) == 0
    vtr = [NS(w=[1.0, float(c), float(d)]) for c, d in zip(chatter, dip, strict=True)]
    assert w_swings([vtr]) == [0, swings(chatter), 2]


def test_weight_swings_in_a_window_count_the_densest_10_s():
    """Two bursts of chatter, 6 swings at 1-2 s and 10 at 30-32 s: 16 in all, at most 10 in any 10 s window."""
    t = np.arange(0, 40, DT)
    sq = np.sign(np.sin(2 * np.pi * 2.5 * t))
    w = np.where((t > 1) & (t < 2.2), 0.5 + 0.5 * sq, np.where((t > 30) & (t < 32), 0.5 + 0.5 * sq, 1.0))
    vtr = [NS(stamp_ns=int(k * DT * 1e9), w=[1.0, float(x), 1.0]) for k, x in enumerate(w)]
    total, win = w_swings([vtr])[1], w_swings([vtr], window_s=10.0)[1]
    assert total == swings(w) and win < total and win == max(swings(w[t < 10]), swings(w[(t > 25) & (t < 35)]))


def test_w_obj_is_the_worse_arms_w_beside_the_per_axis_minimum():
    """W_obj (Sec. III): the W of the arm whose smallest beta is lower, whole; the per-axis minimum mixes arms."""
    from locoman.sessions.metrics import w_obj

    left = [NS(stamp_ns=0, beta=[0.1, 0.5, 0.5], w=[0.0, 1.0, 0.9])]
    right = [NS(stamp_ns=0, beta=[0.3, 0.3, 0.3], w=[1.0, 0.6, 0.5])]
    paper, mins = w_obj({"left": left, "right": right})
    np.testing.assert_array_equal(paper, [[0.0, 1.0, 0.9]])  # the left arm's (beta 0.1 < 0.3)
    np.testing.assert_array_equal(mins, [[0.0, 0.6, 0.5]])
