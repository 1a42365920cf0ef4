"""Properties of the evaluation's pieces without a graph (locoman.eval): the judges decide from what the
sim reports, the run's graph is the scenario's with the evaluation's fixed fields, the table aggregates per
scenario and mode, and the CLI rejects bad arguments before running anything."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from locoman.eval import runner as evaluation
from locoman.eval.judges import ReachJudge, TransportJudge
from locoman.eval.runner import RunSpec, overrides
from locoman.eval.table import format_table, summarise
from locoman.ingest.scenario import load_scenario
from locoman.schemas.config import load_graph
from locoman.schemas.messages import JointState, SceneState

SC_DIR = Path(__file__).parents[1] / "scenarios"


def scene(t: float, buttons=(False, False, False), box=(1.0, -2.6, 0.9), force=(0.0, 0.0)) -> SceneState:
    return SceneState(stamp_ns=int(round(t * 1e9)), seq=0, box_pos=list(box), box_quat=[1.0, 0.0, 0.0, 0.0],
                      buttons=list(buttons), button_force=[0.0] * len(buttons),
                      hand_force={"left": force[0], "right": force[1]})


def test_reach_judge_needs_the_presses_in_order_and_times_the_last():
    j = ReachJudge([0, 1, 2])
    seq = [(0.5, (False, True, False)),  # out of order: counted, not progress
           (1.0, (True, False, False)), (1.5, (True, False, False)),  # held: one press
           (2.0, (False, False, True)),  # out of order again
           (2.5, (False, True, False)), (3.0, (False, False, False)), (3.5, (False, False, True))]
    for t, b in seq:
        assert not j.done
        j.feed(scene(t, b), None)
    assert j.done and j.success and j.t_done == 3.5
    assert j.extra["press_t_s"] == [1.0, 2.5, 3.5] and j.extra["other_presses"] == 2


def test_a_robot_that_fell_fails_the_run_whatever_the_task():
    """A run in which the robot fell is a failure at the fall, not a timeout (seen: the reaching task with the
    blocked-arm option `stall`, the latched base driving the robot into the wall; it lay on its side, pelvis tilted
    108 deg, for the rest of the 120 s): the pelvis tilted beyond FALL_TILT_DEG. A lean below it (16 deg is seen
    in completed reaching runs) does not fail it, and the presses still count."""
    from locoman.eval.judges import FALL_TILT_DEG, tilt_deg

    def leaning(t, deg, axis=(1.0, 0.0, 0.0)):
        h = np.radians(deg) / 2
        q = [np.cos(h)] + list(np.sin(h) * np.asarray(axis))
        return JointState(stamp_ns=int(round(t * 1e9)), seq=0, names=[], q=[], dq=[], pelvis_pos=[0.0, 0.0, 0.81],
                          pelvis_quat=q, pelvis_lin_vel=[0.0] * 3, pelvis_ang_vel=[0.0] * 3)

    assert tilt_deg(leaning(0, 30.0, (0.0, 1.0, 0.0)).pelvis_quat) == pytest.approx(30.0)
    assert tilt_deg([np.cos(0.5), 0.0, 0.0, np.sin(0.5)]) == pytest.approx(0.0, abs=1e-9)  # a yaw is upright
    j = ReachJudge([0, 1])
    j.feed(scene(1.0, (True, False)), leaning(1.0, 16.0))
    j.feed(scene(2.0, (False, False)), leaning(2.0, FALL_TILT_DEG - 1))
    assert not j.done and j.extra["press_t_s"] == [1.0]
    j.feed(scene(3.0, (False, True)), leaning(3.0, 95.0, (0.6, 0.8, 0.0)))  # on its side
    assert j.done and not j.success and j.t_done == 3.0 and "fell" in j.reason and "95 deg" in j.reason
    j.feed(scene(4.0, (False, True)), leaning(4.0, 0.0))  # decided: nothing after a fall changes it
    assert not j.success and j.extra["press_t_s"] == [1.0]
    jt, kin, _ = transport_judge()
    kin.balls_at = {"left": np.zeros(3), "right": np.zeros(3)}
    jt.feed(scene(0.0), leaning(0.0, 60.0))
    assert jt.done and not jt.success and "fell" in jt.reason


class FakeKin:
    """Ball centres at fixed offsets from the box (a box held still in the hands), or given."""

    def __init__(self) -> None:
        self.balls_at: dict | None = None

    def balls(self, js):
        return self.balls_at


def transport_judge():
    sc = load_scenario(SC_DIR / "box_transport.toml")
    kin = FakeKin()
    return TransportJudge(sc, kin), kin, sc


JS = JointState(stamp_ns=0, seq=0, names=[], q=[], dq=[], pelvis_pos=[0.0, 0.0, 0.81], pelvis_quat=[1.0, 0, 0, 0],
                pelvis_lin_vel=[0.0, 0.0, 0.0], pelvis_ang_vel=[0.0, 0.0, 0.0])


def feed_carry(j, kin, path, dt=0.01, slip=None):
    """Hold the box in both hands along `path` (box positions), the hands moving with it (plus `slip`(t))."""
    t = 0.0
    for p in path:
        p = np.asarray(p, dtype=float)
        off = np.zeros(3) if slip is None else slip(t)
        kin.balls_at = {"left": p + [0, 0.2, 0.08] + off, "right": p + [0, -0.2, 0.08] + off}
        j.feed(scene(t, box=p, force=(30.0, 30.0)), JS)
        t += dt
    return t


def test_transport_judge_success_when_the_box_rests_released_at_the_spot():
    j, kin, sc = transport_judge()
    spot = np.asarray(sc.phases[-2].spot)
    start = np.array([1.0, -2.6, 0.9])
    up = start + [0, 0, 0.04]
    path = [start] * 100 + list(np.linspace(start, up, 50)) + list(np.linspace(up, spot + [0, 0, 0.04], 200)) \
        + list(np.linspace(spot + [0, 0, 0.04], spot, 100))
    t = feed_carry(j, kin, path)
    assert not j.done and j.extra["lifted"] and j.extra["slip_m"] < 1e-9
    for k in range(80):  # let go: forces to zero, the box still at the spot
        j.feed(scene(t + k * 0.01, box=spot), JS)
    assert j.done and j.success and j.t_done == pytest.approx(t, abs=0.011)


def test_transport_judge_fails_on_a_drop_and_on_slip():
    j, kin, _ = transport_judge()
    start = np.array([1.0, -2.6, 0.9])
    t = feed_carry(j, kin, [start] * 100 + list(np.linspace(start, start + [0, 0, 0.05], 50)))
    z = 0.95
    for k in range(20):  # falls from the hands
        z -= 0.5 * 0.01
        j.feed(scene(t + k * 0.01, box=(1.0, -2.45, z)), JS)
    assert j.done and not j.success and "dropped" in j.reason and j.extra["drops"] == 1
    j, kin, sc = transport_judge()
    lift = [start] * 100 + list(np.linspace(start, start + [0, 0, 0.05], 50)) + [start + [0, 0, 0.05]] * 300
    feed_carry(j, kin, lift, slip=lambda t: np.array([0.0, 0.0, max(t - 1.5, 0.0) * 0.02]))  # hands creep up
    assert j.done and not j.success and "slipped" in j.reason
    assert j.extra["slip_m"] > sc.success.slip_max_m


def test_transport_judge_takes_a_box_lowered_fast_in_the_hands_for_carried_not_dropped():
    """Lowered by the hands at 0.4 m/s (faster than a drop's DROP_VZ), the box moves with them: carried, not
    dropped (it was judged dropped when the arms took the vertical motion; a drop falls away from the hands)."""
    from locoman.eval.judges import DROP_VZ

    j, kin, _ = transport_judge()
    start = np.array([1.0, -2.6, 0.9])
    up = start + [0, 0, 0.3]
    down = start + [0, 0, 0.05]
    n = int(round(0.25 / (-DROP_VZ + 0.15) / 0.01))  # 0.25 m at 0.4 m/s, 0.01 s a sample
    feed_carry(j, kin, [start] * 100 + list(np.linspace(start, up, 100)) + list(np.linspace(up, down, n)))
    assert not j.done and j.extra["drops"] == 0 and j.extra["slip_m"] < 1e-9


def test_a_run_graph_is_the_scenarios_with_the_evaluation_fields_fixed():
    p = SC_DIR / "reaching.toml"
    sc = load_scenario(p)
    ov = overrides(sc, RunSpec(p, "baseline", 7, None, {"rate_hz": 500.0}))
    g = load_graph(None, ov)
    assert g.clock == "lockstep" and g.rate_hz == 500.0  # --set wins over the scenario
    assert (g.ingest.source, g.ingest.script, g.ingest.mode, g.ingest.seed) == ("script", str(p), "baseline", 7)
    assert g.sim.duration_s == sc.scenario.timeout_s and g.sim.paused
    assert g.vtr.thresholds["left"].d == sc.graph["vtr"]["thresholds"]["left"]["d"]
    assert g.launch["panel"].enabled is False and g.launch["recorder"].enabled is False
    # the scenario inherits the default graph's operator, as the person its profile set draws for the seed
    from locoman.ingest.profiles import apply_profile, draw_profile, profile_set

    assert g.ingest.operator == apply_profile(load_graph().ingest.operator, draw_profile(profile_set("people"), 7))
    fixed = load_graph(None, overrides(sc, RunSpec(p, "baseline", 7, None, profiles="fixed")))
    assert fixed.ingest.operator == load_graph().ingest.operator
    ant = load_graph(None, overrides(sc, RunSpec(p, "anticipate", 7, None)))
    assert ant.ingest.mode == "baseline" and ant.ingest.operator.switch_rule == "anticipate"
    assert ant.ingest.operator.switch_s == draw_profile(profile_set("people"), 7)["anticipate_switch_s"]


def test_summary_and_table_aggregate_per_scenario_and_mode():
    rows = [{"scenario": "s", "mode": m, "seed": k, "success": ok, "time_s": t, "switches": sw, "effort_Ns": 10.0,
             "base_path_m": 1.0, "beta_min": [0.1, 0.2, 0.3], "below_s": [0.0, 1.0, 2.0]}
            for m, k, ok, t, sw in [("shared", 0, True, 10.0, 0), ("shared", 1, True, 12.0, 0),
                                    ("baseline", 0, True, 20.0, 4), ("baseline", 1, False, None, 6)]]
    s = {x["mode"]: x for x in summarise(rows)}
    # mean and 95 % CI half-width: t(0.975, 1 dof) = 12.706 times sd (n - 1: sqrt(2)) / sqrt(2)
    assert s["shared"]["success"] == 2 and s["shared"]["time_s"] == pytest.approx((11.0, 12.706))
    assert s["baseline"]["success"] == 1 and s["baseline"]["time_s"] == (20.0, 0.0)  # failed runs have no time
    assert s["baseline"]["switches"] == pytest.approx((5.0, 12.706))
    txt = format_table(summarise(rows))
    lines = txt.splitlines()
    assert "switches" in lines[0] and len(lines) == 5
    assert "11.0±12.7" in lines[2] and " 1/2 " in lines[3]


@pytest.mark.parametrize("argv, match", [
    (["nope.toml"], "nope.toml"),
    ([str(SC_DIR / "reaching.toml"), "--set", "rate_hz=-1"], "rate_hz"),
])
def test_the_cli_rejects_bad_input_before_running(argv, match, capsys):
    assert evaluation.run(argv) == 2
    assert match in capsys.readouterr().err


def test_the_cli_rejects_an_unknown_mode():
    with pytest.raises(SystemExit) as e:
        evaluation.run([str(SC_DIR / "reaching.toml"), "--modes", "shared,turbo"])
    assert e.value.code == 2


def test_the_switch_time_break_even_is_where_the_baseline_line_meets_shared():
    """break_even: baseline times 40 + 8 s per s of switch time; shared 48 s -> 1.0 s, inside the sweep; shared
    36 s -> -0.5 s, flagged as an extrapolation. The sweep's table finds it from rows, per baseline mode, and the
    summary keeps the switch times apart."""
    from locoman.eval.runner import break_even, sweep_table

    be = break_even([0.25, 0.5, 1.0, 1.5], [42.0, 44.0, 48.0, 52.0], 48.0)
    assert be["break_even_s"] == pytest.approx(1.0) and be["within"] and be["slope_s_per_s"] == pytest.approx(8.0)
    out = break_even([0.25, 1.5], [42.0, 52.0], 36.0)
    assert out["break_even_s"] == pytest.approx(-0.5) and not out["within"]
    rows = [{"scenario": "s", "mode": "shared", "switch_s": None, "success": True, "time_s": 48.0}]
    rows += [{"scenario": "s", "mode": "baseline", "switch_s": x, "success": True, "time_s": 40.0 + 8.0 * x + e}
             for x in (0.5, 1.0) for e in (-1.0, 1.0)]
    txt, res = sweep_table(rows, [0.5, 1.0])
    assert res[0]["mode"] == "baseline" and res[0]["break_even_s"] == pytest.approx(1.0)
    assert "break-even switch time 1.00 s" in txt
    assert [s["mode"] for s in summarise(rows)] == ["shared", "baseline s=0.5", "baseline s=1"]
    with pytest.raises(ValueError, match="two different"):
        break_even([1.0, 1.0], [2.0, 3.0], 2.0)


def test_the_live_reader_keeps_vtr_per_arm_and_lite():
    """A run's live reader keeps `vtr` (both arms per message) as `vtr/<arm>` with only what the metrics read,
    as a recorded Session reads it: not the Jacobians of every tick of a long run."""
    import msgspec
    from graphs import wait_for
    from test_schemas import EXAMPLES

    from locoman.schemas import messages as M
    from locoman.schemas.config import ZenohConfig
    from locoman.schemas.keys import Keys
    from locoman.shell.session import free_port, open_session

    s = open_session(ZenohConfig(connect=[], listen=[f"tcp/127.0.0.1:{free_port()}"]))
    try:
        live = evaluation._Live(s, Keys(), ["left"])
        s.put(Keys().vtr, M.encode(EXAMPLES[M.ArmsState]))
        got = wait_for(lambda: live.msgs("vtr/right"), 10, "vtr read per arm")
        v = live.msgs("vtr/left")[0]
        assert (v.stamp_ns, v.beta, v.d, v.delta) == (1, [0.2, 0.3, 0.4], [0.16] * 3, [0.04] * 3)
        assert len(got) == 1 and live.msgs("vtr") == [] and not hasattr(v, "J")
        assert msgspec.structs.asdict(v).keys() == {"stamp_ns", "beta", "beta_used", "w", "d", "delta"}
    finally:
        for sub in live.subs:
            sub.undeclare()
        s.close()


def test_the_carrys_arm_share_of_z_is_w_obj_z_weighted_by_the_vertical_object_velocity():
    """base_follow's `arm_z_share`: sum |W_obj,z xd*_z| / sum |xd*_z| over the carry's ticks, with W_obj the
    per-axis minimum of both arms' w (what the controllers apply). Here 10 ticks at xd*_z = -0.1 m/s with w_z 1 and
    0.5 (the minimum: 0.5), then 10 at -0.3 m/s with w_z 0: (10 * 0.05) / (10 * 0.1 + 10 * 0.3) = 0.125."""
    from types import SimpleNamespace as N

    from locoman.eval.runner import base_follow

    dt, n = 4_000_000, 20
    ks = [(i + 1) * dt for i in range(n)]
    vz = [-0.1] * 10 + [-0.3] * 10
    wz = {"left": [1.0] * 10 + [0.0] * 10, "right": [0.5] * 10 + [0.0] * 10}
    streams = {
        "operator/object/velocity": [N(stamp_ns=k, v=[0.0, 0.1, z]) for k, z in zip(ks, vz, strict=True)],
        "cmd/base": [N(stamp_ns=k, v=[0.0, 0.1, z]) for k, z in zip(ks, vz, strict=True)],
        "state/joints": [N(stamp_ns=k, pelvis_pos=[0.0, 0.001 * i, 0.8]) for i, k in enumerate(ks)],
        "state/scene": [N(stamp_ns=k, box_pos=[1.0, -2.6 + 0.001 * i, 0.9]) for i, k in enumerate(ks)],
        **{f"vtr/{a}": [N(stamp_ns=k, w=[0.0, 0.0, w], beta=list(np.array([0.2, 0.3, 0.5]) + (a == "right")))
                        for k, w in zip(ks, wz[a], strict=True)] for a in ("left", "right")},
    }
    out = base_follow(N(msgs=lambda stream: streams.get(stream, [])), float(ks[-1]))
    assert out["arm_z_share"] == pytest.approx(0.125)
    assert out["w_obj_min_z"] == pytest.approx(0.25)  # mean of the per-axis minimum: 0.5 then 0
    assert out["w_obj_paper_z"] == pytest.approx(0.5)  # the left arm's (lower smallest beta): 1 then 0


def test_the_live_judge_meets_each_scene_state_with_its_ticks_joint_state():
    """The live run's scene and joint states come on two keys, in either order: a scene state waits for its tick's
    joint state (as `judge_session` pairs them in the file), not the newest one in when it arrived (the hands of
    ticks before it: on a loaded machine the judge could see the box move against them, a drop or a slip)."""
    from types import SimpleNamespace as S

    p = evaluation.ScenePairing()
    p.add([S(stamp_ns=4)], [S(stamp_ns=k) for k in (1, 2, 3)])
    assert p.ready() == []  # tick 4's joint state is not in yet
    p.add([S(stamp_ns=8)], [S(stamp_ns=4)])
    assert [(s.stamp_ns, js.stamp_ns) for s, js in p.ready()] == [(4, 4)]
    p.add([], [S(stamp_ns=9)])  # tick 8's never came (a later one did): the newest up to 8
    p.add([S(stamp_ns=12)], [])
    assert [(s.stamp_ns, js.stamp_ns) for s, js in p.ready()] == [(8, 4)]
    assert [(s.stamp_ns, js.stamp_ns) for s, js in p.ready(flush=True)] == [(12, 9)]
    assert p.ready(flush=True) == [] and p.newest_ns == 9
