"""The paper's experiments (Sec. IV), as the scenario files in scenarios/, run for real through the evaluation:
real processes, lockstep, the judge and the metrics from the streams (the transport also through the recorder's
MCAP, read back). Small N (2 seeds) for CI; `locoman eval ... --seeds N` gives the table for more.

- Reaching (Sec. IV-A): shared control presses the three buttons without a single control-point switch, and
  takes less time than the baseline operator, who must switch to locomotion and back (Fig. 6), on the same seeds.
- Box approach (Sec. IV-B): the hands reach the box sides from the tracked (noisy) pose, the base never moving
  sideways (d_y = Delta_y = 0).
- Box transport (Sec. IV-B): the box is carried to the spot and set down without dropping; while the operator
  drives it, the base's lateral motion follows the commanded object velocity (high x/y thresholds, Eq. 12/13),
  and its vertical motion is shared: the arms take it while their beta_z is high, squatting as it falls.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from locoman.eval import runner as evaluation
from locoman.ingest.scenario import load_scenario
from locoman.schemas.config import load_graph
from locoman.sessions.reader import read_session

SCENARIOS = Path(__file__).parents[1] / "scenarios"
SEEDS = (0, 1)
W_SWINGS_10S = 6  # the chatter bound: swings of w per axis in any 10 s (locoman.sessions.metrics.w_swings)


def by(rows, mode):
    return {r["seed"]: r for r in rows if r["mode"] == mode}


# ---- reaching: the CLI, both modes ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def reaching(tmp_path_factory):
    out = tmp_path_factory.mktemp("reaching")
    js = out / "eval.json"
    # one operator (the scenario's, profile set "fixed") on both seeds: the suite checks the method, the table
    # (`locoman eval`, profile set "people") the spread over operators
    code = evaluation.run([str(SCENARIOS / "reaching.toml"), "--modes", "shared,baseline", "--seeds", str(len(SEEDS)),
                           "--profiles", "fixed", "--json", str(js), "--no-record"])
    return code, json.loads(js.read_text())


def test_reaching_succeeds_in_shared_mode_without_switches(reaching):
    _, res = reaching
    shared = by(res["runs"], "shared")
    assert sorted(shared) == list(SEEDS)
    for seed, r in shared.items():
        assert r["success"], (seed, r["reason"])
        assert r["switches"] == 0, "shared control: the operator never leaves the end-effector"
        assert r["judge"]["press_t_s"] == sorted(r["judge"]["press_t_s"]) and len(r["judge"]["press_t_s"]) == 3
        assert r["base_path_m"] > 1.0, "the buttons are beyond the arm's reach: the base moved"
        assert r["beta_min"][0] < 0.2, "the base moved because the hand's VTR fell into the band (Eq. 5)"
        # no chatter (Fig. 7's weights are smooth): at most W_SWINGS_10S swings of w >= 0.3 per axis in any 10 s
        # (with Delta_y = 0.04 instead of reaching.toml's 0.08, w_y made 38 in 10 s on seed 0, profiles "fixed")
        assert max(r["w_swings_10s"]) <= W_SWINGS_10S, (seed, r["w_swings_10s"])


def test_shared_control_reaches_faster_than_the_baseline_on_the_same_seeds(reaching):
    """The paper's claim (Fig. 6): without the switches the task takes less time."""
    code, res = reaching
    shared, base = by(res["runs"], "shared"), by(res["runs"], "baseline")
    for seed in SEEDS:
        assert base[seed]["success"], (seed, base[seed]["reason"])
        assert base[seed]["switches"] >= 2, "the baseline operator switched to locomotion and back"
        assert shared[seed]["time_s"] < base[seed]["time_s"], seed
    assert code == 0


def test_the_evaluation_writes_the_table_as_json(reaching):
    _, res = reaching
    rows = {(s["scenario"], s["mode"]): s for s in res["summary"]}
    assert set(rows) == {("reaching", "shared"), ("reaching", "baseline")}
    for s in rows.values():
        assert s["n"] == len(SEEDS) and s["success"] == len(SEEDS)
        for k in ("time_s", "switches", "effort_Ns", "base_path_m"):
            mean, sd = s[k]
            assert np.isfinite(mean) and sd >= 0
        assert len(s["beta_min"]) == len(s["below_s"]) == 3
        assert s["tip_stops"][0] >= 0 and s["contact_cut_s"][0] >= 0
    for r in res["runs"]:  # the robot side's guard, from the sim's diag: the hand pressed buttons
        assert r["contact_force_peak_n"] > 1.0 and np.isfinite(r["tip_margin_min_m"]), r
    assert res["argv"][0].endswith("reaching.toml")


# ---- the held-out reaching variants, with the blocked-arm option ------------------------------------------------
@pytest.mark.parametrize("variant", ["reaching_held_out.toml", "reaching_held_out_231.toml"])
def test_the_held_out_reaching_variants_succeed_in_shared_mode_with_the_stall_option_without_chatter(variant):
    """reaching_held_out.toml (buttons 3, 2, 1; d = 0.12, Delta = 0.04) and reaching_held_out_231.toml (2, 3, 1;
    d = 0.10, Delta = 0.04): with the paper's Eq. 4 alone the hand stalls short of a button with beta above
    d + Delta, and the base never takes over (the README: timeouts). With vtr.blocked_arm = "stall" (PushStall) the
    base takes the push while the operator pushes their hardest and the hand gets no further, and the task
    completes: all three buttons in order, no switch, within the chatter bound."""
    spec = evaluation.RunSpec(SCENARIOS / variant, "shared", 0, None, sets={"vtr": {"blocked_arm": "stall"}},
                              profiles="fixed")
    r = evaluation.run_one(spec)
    assert r["success"], (r["reason"], r.get("ended"))
    assert r["switches"] == 0
    assert r["base_path_m"] > 1.0, "the base took over"
    assert max(r["w_swings_10s"]) <= W_SWINGS_10S, r["w_swings_10s"]


# ---- box approach --------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def approach():
    return [evaluation.run_one(evaluation.RunSpec(SCENARIOS / "box_approach.toml", "shared", s, None)) for s in SEEDS]


def test_box_approach_reaches_the_box_sides_without_lateral_base_motion(approach):
    sc = load_scenario(SCENARIOS / "box_approach.toml")
    for r in approach:
        assert r["success"], (r["seed"], r["reason"])
        assert r["judge"]["lateral_m"] < sc.success.lateral_max_m
        assert r["judge"]["grip_error_m"] < sc.success.approach_tolerance_m


# ---- box transport -------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def transport(tmp_path_factory):
    out = tmp_path_factory.mktemp("transport")
    rows = []
    for s in SEEDS:
        spec = evaluation.RunSpec(SCENARIOS / "box_transport.toml", "shared", s, out / f"transport-{s}.mcap",
                                  profiles="fixed")
        rows.append(evaluation.run_one(spec))
    return rows


def test_box_is_carried_to_the_spot_without_dropping(transport):
    sc = load_scenario(SCENARIOS / "box_transport.toml")
    for r in transport:
        assert r["success"], (r["seed"], r["reason"], r.get("ended"), r.get("live_judge"),
                              r.get("launcher_trouble"))
        assert r["drops"] == 0
        assert r["slip_mm"] < 1e3 * sc.success.slip_max_m
        assert r["judge"]["spot_error_m"] < sc.success.spot_tolerance_m


def test_lateral_base_motion_follows_the_commanded_object_velocity(transport):
    """While the operator drives the box (Eq. 13), with W_obj = 0 in y the base's lateral command is the object
    velocity (Eq. 12), so the base carries the box sideways: the two move together."""
    for r in transport:
        assert r["carry_s"] > 1.0
        assert r["base_obj_corr_y"] > 0.95, r
        assert abs(r["box_dy_m"]) > 0.2, "the box went sideways"
        assert r["base_dy_m"] == pytest.approx(r["box_dy_m"], rel=0.15), "and the base with it"


def test_the_carry_shares_the_vertical_motion_between_the_arms_and_squatting(transport):
    """Eq. 12-13 on z: the carry's thresholds are high on x and y only, so W_obj is 0 there (the base carries the
    box) and on z it is the arms' (the paper's W_obj: the W of the arm with the lower VTR). The arms move the box
    vertically while beta_z is high, and as it falls on the way down to the stand, squatting takes over: each gets
    part of the vertical object velocity (it was all squatting, W_obj = 0 on every axis, before the stand)."""
    for r in transport:
        assert r["w_obj_paper_x"] == 0.0 and r["w_obj_paper_y"] == 0.0, r
        assert 0.1 < r["w_obj_paper_z"] < 0.9, r
        assert 0.1 < r["arm_z_share"] < 0.9, r


def test_the_object_velocity_is_k_cart_times_the_operator_force(transport):
    """Eq. 13 on the wire: every `operator/object/velocity` equals K_cart f of that tick's object force message."""
    r = transport[0]
    sess = read_session(r["mcap"], ("operator/left/force", "operator/object/velocity"))
    k_cart = np.asarray(load_graph(None, load_scenario(SCENARIOS / "box_transport.toml").graph).base.K_cart)
    f = {m.stamp_ns: m for m in sess.msgs("operator/left/force")}
    obj = sess.msgs("operator/object/velocity")
    assert len(obj) > 100
    for v in obj:
        m = f[v.stamp_ns]
        assert m.input == "object"
        np.testing.assert_allclose(v.v, k_cart * np.asarray(m.f), rtol=0, atol=1e-12)


def test_the_report_of_a_transport_has_the_object_figure(transport, tmp_path):
    """A transport session is mostly the autonomous approach (velocity input); its carry (object input, Eq. 13)
    still gets the Fig. 11 layout."""
    from locoman.sessions.report import write_report
    summary, paths = write_report(read_session(transport[0]["mcap"]), tmp_path / "rep")
    assert (tmp_path / "rep" / "object.png").is_file() and "object.png" in summary["figures"]
    assert (tmp_path / "rep" / "arm_left.png").is_file()
