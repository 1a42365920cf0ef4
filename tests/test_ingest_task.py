"""Properties of the scenario format and the task runner (locoman.ingest.scenario, locoman.ingest.task), pure:
targets and positions come from the file or the scene model, each phase sends the input the paper's method
needs (force, velocity, object), the marker tracker's noise and dropouts, and the switch count."""

from __future__ import annotations

import numpy as np
import pytest

from locoman.core.world import WorldKinematics
from locoman.ingest.scenario import Box, BoxGeometry, Scenario, Tracker, button_sensors, load_scenario, resolve_targets
from locoman.ingest.sources import Raw
from locoman.ingest.task import BoxTracker, Obs, TaskRunner
from locoman.schemas.config import IngestConfig, OperatorModelConfig, load_graph
from locoman.schemas.keys import ARMS

WK = WorldKinematics()
QUIET = OperatorModelConfig(noise_m=0.0, reaction_s=0.0)


def write(tmp_path, text: str, name: str = "s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def obs(t: float, **kw) -> Obs:
    z = np.zeros(3)
    base = dict(hand={a: z.copy() for a in ARMS}, ball={a: z.copy() for a in ARMS}, pelvis=np.array([0, 0, 0.81]))
    return Obs(t=t, **(base | kw))


# ---- the format ----------------------------------------------------------------------------------------------
def test_the_repository_scenarios_load_and_their_graphs_validate():
    """Every file in scenarios/ decodes, and its [graph] is a valid graph config."""
    from pathlib import Path

    files = sorted((Path(__file__).parents[1] / "scenarios").glob("*.toml"))
    assert {f.stem for f in files} >= {"reaching", "box_approach", "box_transport"}
    for f in files:
        sc = load_scenario(f)
        assert sc.name == f.stem
        load_graph(None, sc.graph)


@pytest.mark.parametrize("text, match", [
    ("[scenario]\nbogus = 1\n", "bogus"),
    ("[[targets]]\nbody = 'button_1'\npos = [1, 2, 3]\n", "exactly one"),
    ("[[targets]]\narm = 'middle'\nbody = 'button_1'\n", "middle"),
    ("[[targets]]\nbody = 'button_1'\n[[phases]]\nkind = 'lift'\n", "not both"),
    ("[[phases]]\nkind = 'fly'\n", "fly"),
    ("[[phases]]\nkind = 'carry'\n", "spot"),
])
def test_bad_scenarios_are_rejected_naming_the_file(tmp_path, text, match):
    p = write(tmp_path, text)
    with pytest.raises(ValueError, match=match) as e:
        load_scenario(p)
    assert str(p) in str(e.value)


def test_targets_come_from_the_scene_or_the_file_with_their_button_sensor(tmp_path):
    """body + offset from the scene model; `pos` as given; the press sensor by name (a button body presses its own
    sensor, `press` names another); `approach` adds a line-up point passed without a dwell."""
    sc = load_scenario(write(tmp_path, """
[[targets]]
body = "button_2"
offset = [0.05, 0.0, 0.0]
approach = [-0.1, 0.0, 0.0]
[[targets]]
pos = [1.0, -0.5, 1.1]
press = "button_3"
[[targets]]
pos = [0.8, 0.0, 1.0]
"""))
    aims = resolve_targets(sc.targets, WK, ["left"])["left"]
    b2 = WK.body_pose("button_2")[0]
    assert button_sensors(WK.m) == ["button_1", "button_2", "button_3"]
    np.testing.assert_allclose(aims[0].pos, b2 + [-0.1, 0, 0])
    assert (aims[0].press, aims[0].dwell_s) == (-1, 0.0)
    np.testing.assert_allclose(aims[1].pos, b2 + [0.05, 0, 0])
    assert aims[1].press == 1
    assert aims[2].press == 2 and aims[3].press == -1
    np.testing.assert_allclose(aims[3].pos, [0.8, 0.0, 1.0])


def test_unknown_bodies_and_sensors_are_errors(tmp_path):
    sc = load_scenario(write(tmp_path, "[[targets]]\nbody = 'nope'\n"))
    with pytest.raises(ValueError, match="nope"):
        resolve_targets(sc.targets, WK, ["left"])
    sc = load_scenario(write(tmp_path, "[[targets]]\npos = [1, 0, 1]\npress = 'button_9'\n"))
    with pytest.raises(ValueError, match="button_9"):
        resolve_targets(sc.targets, WK, ["left"])


def test_box_geometry_comes_from_the_scene_model():
    """Half sizes from the box geom, ball radius from each hand's sphere; grip points beside the sides."""
    geo = BoxGeometry(WK.m, Box())
    np.testing.assert_allclose(geo.half, [0.11, 0.13, 0.15])
    assert geo.ball_radius["left"] == pytest.approx(0.071)
    g = geo.grip_points(np.array([1.0, -2.6, 0.9]), 0.0, gap=0.04, up=0.1)
    np.testing.assert_allclose(g["left"], [1.0, -2.6 + 0.13 + 0.071 + 0.04, 0.9 + 0.06 + 0.1])
    np.testing.assert_allclose(g["right"], [1.0, -2.6 - 0.241, 1.06])
    g = geo.grip_points(np.zeros(3), np.pi / 2, gap=0.0)  # box yawed 90 deg: its +y is world -x
    np.testing.assert_allclose(g["left"][:2], [-0.201, 0.0], atol=1e-12)
    np.testing.assert_allclose(BoxGeometry.inward("left", np.pi / 2), [1.0, 0.0, 0.0], atol=1e-12)


# ---- the tracker -------------------------------------------------------------------------------------------
def test_tracker_is_seeded_noisy_at_its_rate_and_holds_through_dropouts():
    cfg = Tracker(rate_hz=30.0, noise_m=0.004, dropout_per_s=0.5, dropout_s=0.3)
    true = np.array([1.0, -2.6, 0.9])
    runs = []
    for seed in (1, 1, 2):
        tr = BoxTracker(cfg, seed)
        runs.append(np.array([tr.update(k * 0.004, true, 0.0)[0] for k in range(25000)]))
    np.testing.assert_array_equal(runs[0], runs[1])
    assert not np.array_equal(runs[0], runs[2])
    est = runs[0]
    changes = np.flatnonzero(np.any(np.diff(est, axis=0) != 0, axis=1))
    frames = len(changes) + 1
    assert frames < 100 * 30  # never more than one estimate per frame
    assert np.std(est[:, 0] - true[0]) == pytest.approx(0.004, rel=0.15)
    tr = BoxTracker(cfg, 1)
    for k in range(25000):
        tr.update(k * 0.004, true, 0.0)
    assert tr.dropped > 0 and tr.frames > 0
    # lost about dropout_per_s * dropout_s of the time: 0.15 of the 3000 frames
    assert 0.05 < tr.dropped / (tr.frames + tr.dropped) < 0.3


# ---- the runner ----------------------------------------------------------------------------------------------
def test_reaching_sends_the_modelled_operators_force_input_until_every_button_is_pressed(tmp_path):
    sc = load_scenario(write(tmp_path, "[[targets]]\nbody = 'button_1'\n[[targets]]\nbody = 'button_2'\n"))
    cfg = IngestConfig(arms=["left"], loop=False, operator=QUIET)
    run = TaskRunner(sc, cfg, "shared", WK)
    p = run.step(obs(0.0))
    assert list(p.arms) == ["left"] and p.arms["left"].input == "force" and p.arms["left"].person
    b1 = WK.body_pose("button_1")[0]
    assert np.dot(p.arms["left"].r, b1) > 0  # toward the button
    t = 0.0
    for pressed in ([True, False, False], [False, True, False]):
        for _ in range(round(QUIET.dwell_s / 0.01) + 2):
            t += 0.01
            p = run.step(obs(t, pressed=pressed))
    assert p.done and run.reached == 2 and run.switches == 0


def test_a_live_device_overrides_the_model_and_its_switches_count(tmp_path):
    sc = load_scenario(write(tmp_path, "[[targets]]\nbody = 'button_1'\n"))
    run = TaskRunner(sc, IngestConfig(arms=["left"], operator=QUIET), "baseline", WK)
    live = {"left": Raw(np.array([0.0, 0.1, 0.0]), True, "base")}
    p = run.step(obs(0.0, live=live))
    np.testing.assert_array_equal(p.arms["left"].r, [0.0, 0.1, 0.0])
    assert p.arms["left"].control_point == "base" and run.switches == 1


def box_runner(mode: str = "shared", extra: str = "") -> tuple[TaskRunner, Scenario]:
    from pathlib import Path

    text = (Path(__file__).parents[1] / "scenarios" / "box_transport.toml").read_text() + extra
    import tomllib

    import msgspec

    sc = msgspec.convert(tomllib.loads(text), Scenario)
    g = load_graph(None, sc.graph)
    return TaskRunner(sc, g.ingest, mode, WK), sc


def test_drive_goes_to_the_pelvis_goal_through_the_locomotion_control_point():
    run, sc = box_runner()
    goal = np.array(sc.phases[0].pelvis)
    p = run.step(obs(0.0, pelvis=np.array([0.0, 0.0, 0.81])))
    for a in ARMS:
        q = p.arms[a]
        assert (q.input, q.control_point, q.mode) == ("velocity", "base", "baseline")
        assert np.linalg.norm(q.xd) == pytest.approx(sc.phases[0].speed)
        np.testing.assert_allclose(q.xd[:2] / np.linalg.norm(q.xd), goal / np.linalg.norm(goal))
    p = run.step(obs(0.01, pelvis=np.array([*goal, 0.81])))
    assert run.phase == "approach" and not p.done


def test_approach_heads_for_the_tracked_grip_points_above_then_onto_them():
    run, sc = box_runner()
    run.tracker.cfg = Tracker(noise_m=0.0, yaw_noise_rad=0.0, dropout_per_s=0.0)  # the true pose
    geo = BoxGeometry(WK.m, sc.box)
    goal = np.array(sc.phases[0].pelvis)
    run.step(obs(0.0, pelvis=np.array([*goal, 0.81])))  # drive done
    box = np.array([1.0, -2.6, 0.9])
    balls = {a: np.array([0.5, -2.6 + 0.2 * BoxGeometry.side(a), 1.05]) for a in ARMS}
    p = run.step(obs(0.01, ball=balls, box_pos=box))
    above = geo.grip_points(run.tracker.pos, run.tracker.yaw, sc.box.clearance, sc.box.above)
    for a in ARMS:
        q = p.arms[a]
        assert (q.input, q.control_point, q.mode) == ("velocity", "ee", None)  # Eq. 12 in the run's mode
        e = above[a] - balls[a]
        np.testing.assert_allclose(q.xd, e / np.linalg.norm(e) * sc.phases[1].speed)
    t = 0.02
    p = run.step(obs(t, ball=above, box_pos=box))
    assert run.phases[1].stage == 1  # above reached: now onto the points
    onto = geo.grip_points(run.tracker.pos, run.tracker.yaw, sc.box.clearance)
    while run.phase == "approach" and t < 2.0:
        t += 0.01
        p = run.step(obs(t, ball=onto, box_pos=box))
    assert run.phase == "squeeze" and t >= sc.phases[1].hold_s


def test_squeeze_closes_until_the_force_and_sends_the_carry_thresholds():
    run, sc = box_runner()
    run.i = 2  # squeeze
    box = np.array([1.0, -2.6, 0.9])
    p = run.step(obs(0.0, box_pos=box, hand_force={"left": 0.0, "right": 0.0}))
    assert p.vtr_params == {"thresholds": sc.phases[2].vtr}
    for a in ARMS:
        assert (p.arms[a].control_point, p.arms[a].mode) == ("ee", "baseline")  # the arms alone
        assert np.sign(p.arms[a].xd[1]) == -BoxGeometry.side(a)  # inward
    f = {a: sc.phases[2].force_n for a in ARMS}
    t = 0.0
    while run.phase == "squeeze":
        t += 0.01
        p = run.step(obs(t, box_pos=box, hand_force=f))
        assert p.vtr_params is None
    assert run.phase == "lift" and all(np.allclose(q.xd, 0) for q in p.arms.values())


def test_carry_drives_the_object_and_a_baseline_switch_counts_once():
    run, sc = box_runner("baseline")
    run.i = 4  # carry
    box = np.array([1.0, -2.6, 0.94])
    p = run.step(obs(0.0, box_pos=box))
    assert p.object_r is not None and np.linalg.norm(p.object_r) > 0
    assert all(q.input == "object" for q in p.arms.values())
    t = 0.0
    while run.switches == 0 and t < 10:  # the box stalls: the person switches to locomotion
        t += 0.01
        p = run.step(obs(t, box_pos=box))
    assert run.switches == 1 and all(q.control_point == "base" for q in p.arms.values())


def test_the_box_task_runs_every_phase_in_order_and_ends_done():
    """With the sim's answers faked kinematically (the ball centres follow their commanded velocity, the box
    follows the hands once squeezed), every phase finishes and the runner ends done."""
    run, sc = box_runner()
    dt = 0.004
    pel = np.array([0.0, 0.0, 0.81])
    balls = {a: pel + [0.5, 0.21 * BoxGeometry.side(a), 0.24] for a in ARMS}
    box = np.array([1.0, -2.6, 0.9])
    t, seen = 0.0, []
    held = False
    while not run.done and t < 120:
        f = {a: sc.phases[2].force_n if held else 0.0 for a in ARMS}  # the squeeze reaches its force
        p = run.step(obs(t, pelvis=pel.copy(), ball={a: b.copy() for a, b in balls.items()}, box_pos=box.copy(),
                         hand_force=f))
        if not seen or seen[-1] != p.phase:
            seen.append(p.phase)
        for a, q in p.arms.items():
            if q.input == "velocity":
                if q.control_point == "base":
                    pel += q.xd * dt / len(ARMS)
                    balls = {b: balls[b] + q.xd * dt / len(ARMS) for b in balls}
                else:
                    balls[a] = balls[a] + q.xd * dt
        if p.object_r is not None:
            v = 4.0 * p.object_r  # K_cart k_cam
            box += v * dt
            balls = {b: balls[b] + v * dt for b in balls}
        if p.phase == "squeeze":
            held = max(abs(balls[a][1] - box[1]) for a in ARMS) < 0.13 + 0.071 + 0.005
        if p.phase == "lift":
            box[2] = balls["left"][2] - 0.08
        if p.phase == "release":
            held = False
        t += dt
    assert run.done, (run.phase, t)
    assert seen == ["drive", "approach", "squeeze", "lift", "carry", "release"] and run.phase == "done"
    assert run.step(obs(t)).phase == "done"
    np.testing.assert_allclose(box[:2], sc.phases[4].spot[:2], atol=0.03)


def test_the_baseline_approach_backs_the_base_up_to_a_hand_stalled_beyond_its_goal():
    """Box approach, baseline (seed 2 deadlocked so): the goals are within the rest reach, but the right hand
    stalls 0.13 m beyond its goal (arm stretched, near singular along x: it cannot pull back). After stall_s the
    base alone drives backwards (-x, no lateral motion) until that hand is within tolerance, then the arms
    resume; the rule before only ever drove the base by the rest reach, so nothing moved."""
    run, sc = box_runner("baseline")
    run.tracker.cfg = Tracker(noise_m=0.0, yaw_noise_rad=0.0, dropout_per_s=0.0)
    geo = BoxGeometry(WK.m, sc.box)
    goal = np.array(sc.phases[0].pelvis)
    run.step(obs(0.0, pelvis=np.array([*goal, 0.81])))  # drive done
    ph = run.phases[1]
    ph.stage = 1  # onto the points
    box = np.array([1.0, -2.6, 0.9])
    pts = geo.grip_points(box, 0.0, sc.box.clearance)
    rest = {a: pts[a] - np.array([sc.phases[1].baseline_reach_m, 0.0, 0.0]) for a in ARMS}  # within reach
    balls = {"left": pts["left"].copy(), "right": pts["right"] + np.array([0.13, 0.0, 0.0])}
    t, cps = 0.01, []
    while t < 2.0:
        p = run.step(obs(t, ball=balls, box_pos=box, rest=rest))
        cps.append(p.arms["right"].control_point)
        t += 0.01
    assert cps[0] == "ee" and cps[-1] == "base"
    v = p.arms["right"].xd
    assert v[0] < -0.1 and v[1] == 0.0 and p.arms["left"].control_point == "base"
    shift = np.array([0.125, 0.0, 0.0])  # the base backed up: both hands moved with it
    p = run.step(obs(t, ball={a: b - shift for a, b in balls.items()}, box_pos=box, rest=rest))
    assert p.arms["right"].control_point == "ee"
