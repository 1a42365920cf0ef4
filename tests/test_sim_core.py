"""Properties of the simulated CENTAURO on the ideal base (sim.base = "ideal", locoman.sim.core.SimCore) without
Zenoh: standing still, the ideal base (CartesI/O-like clamp, world-frame realisation, expiry), squatting, arm
tracking, e-stop, readout. The wheels base: tests/test_sim_wheels.py."""

from __future__ import annotations

import math

import msgspec
import mujoco
import numpy as np
import pytest

from locoman.core import model as rm
from locoman.core.world import WorldKinematics
from locoman.schemas.config import SQUAT_REACH, SimConfig
from locoman.schemas.messages import JointState, SceneState, encode
from locoman.sim.core import SimCore

DT = 0.002  # [s] control period used by most tests (2 model timesteps)


def _arm_q(c: SimCore, arm: str) -> np.ndarray:
    js = c.joint_state()
    return np.array([js["q"][js["names"].index(j)] for j in rm.ARM_JOINTS[arm]])


def _home_arm(c: SimCore, arm: str) -> np.ndarray:
    return np.array([c.home[j] for j in rm.ARM_JOINTS[arm]])


def _drive(c: SimCore, v, wz: float, seconds: float) -> None:
    """Send a fresh base command every tick for `seconds` of sim time."""
    for k in range(round(seconds / c.dt)):
        c.set_base(np.asarray(v, dtype=float), wz, c.stamp_ns, k)
        c.step()


def _idle(c: SimCore, seconds: float) -> None:
    for _ in range(round(seconds / c.dt)):
        c.step()


def test_standing_still_from_home_keeps_the_pelvis_height_and_stays_finite():
    """No commands for 2 s at 1 kHz: pelvis height within 2 mm of home, planar pose still, state finite."""
    c = SimCore(SimConfig(base="ideal"), 0.001)
    p0 = np.array(c.joint_state()["pelvis_pos"])
    worst = 0.0
    for _ in range(2000):
        c.step()
        worst = max(worst, abs(c.d.qpos[c.base_q[2]] - p0[2]))
        assert c.finite()
    js = c.joint_state()
    assert worst < 2e-3, f"pelvis height moved {worst * 1e3:.2f} mm"
    assert np.linalg.norm(np.array(js["pelvis_pos"][:2]) - p0[:2]) < 2e-3
    assert np.all(np.isfinite(js["q"])) and np.all(np.isfinite(js["dq"]))
    assert c.stamp_ns == 2000 * 1_000_000  # sim time is k * dt, in integer ns


@pytest.mark.parametrize(("yaw", "v_cmd"), [(0.0, (2.0, 0.0)), (0.7, (2.0, 0.0)), (0.7, (3.0, 4.0)),
                                             (-2.0, (0.3, -0.2))])
def test_base_command_is_clamped_in_planar_norm_and_realised_in_the_world_frame(yaw, v_cmd):
    """v (pelvis frame) is scaled to norm <= base_v_max keeping its direction, then rotated by the pelvis yaw
    into the world: the measured world velocity is R(yaw) v_clamped."""
    cfg = SimConfig(base="ideal")
    c = SimCore(cfg, DT)
    c.d.qpos[c.base_q[3]] = yaw
    mujoco.mj_forward(c.m, c.d)
    v = np.array([*v_cmd, 0.0])
    _drive(c, v, 0.0, 0.6)
    sp = math.hypot(*v_cmd)
    expect = v[:2] * min(1.0, cfg.base_v_max / sp)  # pelvis frame, clamped
    np.testing.assert_allclose(c.v_applied[:2], expect, rtol=1e-12)
    assert math.hypot(*c.v_applied[:2]) <= cfg.base_v_max * (1 + 1e-12)
    R = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
    world = np.array(c.joint_state()["pelvis_lin_vel"][:2])
    np.testing.assert_allclose(world, R @ expect, atol=0.02 * max(1.0, np.linalg.norm(expect)))
    assert abs(c.joint_state()["pelvis_lin_vel"][2]) < 0.01


def test_yaw_rate_and_squat_rate_are_clamped():
    """wz is clamped to +-base_wz_max and the squat rate v[2] to +-squat_rate_max (reached through the drives'
    acceleration limits: test_drives.py)."""
    cfg = SimConfig(base="ideal")
    c = SimCore(cfg, DT)
    _drive(c, [0.0, 0.0, -5.0], 9.0, 0.3)
    assert c.wz_applied == cfg.base_wz_max
    assert c.v_applied[2] == -cfg.squat_rate_max
    _drive(c, [0.0, 0.0, 0.0], -9.0, 0.3)
    assert c.wz_applied == -cfg.base_wz_max


def test_base_command_expires_after_cmd_timeout_in_sim_time():
    """A base command is applied while (t - stamp) <= cmd_timeout_s (sim time), then the base ramps out within
    the drives' acceleration limit and stops."""
    cfg = SimConfig(base="ideal")
    c = SimCore(cfg, DT)
    _drive(c, [0.5, 0.0, 0.0], 0.0, 0.5)
    t_cmd = c.stamp_ns - c.dt_ns  # stamp of the last command
    ttl = int(cfg.cmd_timeout_s * 1e9)
    applied = []
    for _ in range(round(0.5 / DT)):
        t = c.stamp_ns
        c.step()
        applied.append((t - t_cmd, float(c.v_applied[0])))
    for age, vx in applied:
        expired_s = (age - ttl) / 1e9
        assert vx == (0.5 if age <= ttl else pytest.approx(max(0.0, 0.5 - cfg.base_a_max * expired_s))), (age, vx)
    assert applied[-1][1] == 0.0
    assert abs(c.joint_state()["pelvis_lin_vel"][0]) < 0.01  # the base really stopped


def test_squat_rate_integrates_into_pelvis_height_and_is_clamped_to_the_range():
    """dz = integral of the squat rate; the legs carry the pelvis to home + dz; dz stays in [squat_min,
    squat_max] and the applied rate is 0 once clamped."""
    cfg = SimConfig(base="ideal")
    c = SimCore(cfg, DT)
    z0 = c.d.qpos[c.base_q[2]]
    n = round(0.4 / DT)
    for k in range(n):
        c.set_base(np.array([0.0, 0.0, -0.1]), 0.0, c.stamp_ns, k)
        c.step()
    # the last command stays in force for cmd_timeout_s more (applied on ticks with age <= ttl)
    extra = int(cfg.cmd_timeout_s * 1e9) // c.dt_ns
    _idle(c, 0.5)
    assert c.dz == pytest.approx(-0.1 * DT * (n + extra), abs=1e-9)
    assert c.d.qpos[c.base_q[2]] - z0 == pytest.approx(c.dz, abs=2e-3)
    _drive(c, [0.0, 0.0, -0.2], 0.0, 1.5)
    assert c.dz == cfg.squat_min and c.v_applied[2] == 0.0
    _idle(c, 0.5)
    assert c.d.qpos[c.base_q[2]] - z0 == pytest.approx(cfg.squat_min, abs=2e-3)
    _drive(c, [0.0, 0.0, 0.2], 0.0, 2.0)
    assert c.dz == cfg.squat_max and c.v_applied[2] == 0.0
    _idle(c, 0.5)
    assert c.d.qpos[c.base_q[2]] - z0 == pytest.approx(cfg.squat_max, abs=2e-3)
    assert c.finite()


@pytest.mark.parametrize(("squat_min", "squat_max"), [(-0.5, 0.2), (-0.3, 0.15), SQUAT_REACH])
def test_every_accepted_squat_range_is_realised_by_the_legs(squat_min, squat_max):
    """A squat range that SimConfig and SimCore accept must be one the legs can reach: driven to either end,
    the pelvis height follows the reported dz (the realised command). Rejecting the range at construction is
    the other correct outcome."""
    try:
        cfg = msgspec.convert({"base": "ideal", "squat_min": squat_min, "squat_max": squat_max,
                               "squat_rate_max": 1.0}, SimConfig)
        c = SimCore(cfg, DT)
    except (ValueError, msgspec.ValidationError):
        return
    z0 = c.d.qpos[c.base_q[2]]
    for rate in (-1.0, 1.0):
        _drive(c, [0.0, 0.0, rate], 0.0, 1.0)
        _idle(c, 0.5)
        assert c.d.qpos[c.base_q[2]] - z0 == pytest.approx(c.dz, abs=2e-3), (
            f"sim reports dz = {c.dz} m but the pelvis moved {c.d.qpos[c.base_q[2]] - z0:.4f} m "
            f"(legs reach {rm.SQUAT_DZ_RANGE})")


@pytest.mark.parametrize("arm", rm.ARMS)
def test_arm_reference_is_tracked_within_one_second(arm):
    """A step q_ref (inside the limits) is tracked to < 5 mrad after 1 s; the other arm stays at home."""
    c = SimCore(SimConfig(base="ideal"), DT)
    other = "right" if arm == "left" else "left"
    q0 = _home_arm(c, arm)
    target = q0 + np.array([0.2, 0.2, 0.2, 0.15, -0.3, 0.3]) * (1 if arm == "left" else -1)
    lo, hi, _ = rm.joint_limits(rm.ARM_JOINTS[arm])
    assert np.all(target > lo) and np.all(target < hi)
    c.set_arm(arm, target, np.zeros(6), c.stamp_ns, 0)
    _idle(c, 1.0)
    assert np.abs(_arm_q(c, arm) - target).max() < 5e-3
    assert np.abs(_arm_q(c, other) - _home_arm(c, other)).max() < 5e-3


def test_hold_zeroes_base_velocity_and_arm_velocity_references():
    """E-stop: every arm qd_ref = 0 with q_ref kept, the base reference is 0 and an old command does not
    come back; the base comes to rest."""
    c = SimCore(SimConfig(base="ideal"), DT)
    q_l = _home_arm(c, "left") + 0.05
    for k in range(100):
        c.set_arm("left", q_l, np.full(6, 0.3), c.stamp_ns, k)
        c.set_base(np.array([0.4, 0.2, 0.0]), 0.5, c.stamp_ns, k)
        c.step()
    assert np.linalg.norm(c.joint_state()["pelvis_lin_vel"][:2]) > 0.2
    c.hold()
    for a in rm.ARMS:
        assert np.all(c.arm[a].qd_ref == 0.0)
    np.testing.assert_array_equal(c.arm["left"].q_ref, q_l)
    assert np.all(c.base.v == 0.0) and c.base.wz == 0.0
    c.step()
    assert np.all(c.v_applied == 0.0) and c.wz_applied == 0.0
    assert np.all(c.d.ctrl[c.base_act] == 0.0)
    _idle(c, 0.4)
    js = c.joint_state()
    assert np.linalg.norm(js["pelvis_lin_vel"][:2]) < 0.01 and abs(js["pelvis_ang_vel"][2]) < 0.01


def test_scene_state_has_three_buttons_the_box_pose_and_both_hands():
    """scene_state: 3 buttons (bool + force >= 0), a unit box quaternion, ee positions equal to the sites and
    to WorldKinematics of the published joint state; both readouts decode as their messages."""
    c = SimCore(SimConfig(base="ideal"), DT)
    c.d.qpos[c.base_q[3]] = 0.4
    mujoco.mj_forward(c.m, c.d)
    _idle(c, 0.1)
    s = c.scene_state()
    assert len(s["buttons"]) == 3 and all(isinstance(b, bool) for b in s["buttons"])
    assert len(s["button_force"]) == 3 and all(f >= 0.0 for f in s["button_force"])
    assert len(s["box_pos"]) == 3 and np.all(np.isfinite(s["box_pos"]))
    assert np.linalg.norm(s["box_quat"]) == pytest.approx(1.0, abs=1e-9)
    assert c.box_body >= 0
    assert set(s["ee_pos"]) == set(rm.ARMS)
    js = c.joint_state()
    wk = WorldKinematics()
    wk.set_state(js["names"], js["q"], js["pelvis_pos"], js["pelvis_quat"])
    for a in rm.ARMS:
        np.testing.assert_allclose(s["ee_pos"][a], c.d.site_xpos[c.ee_site[a]])
        np.testing.assert_allclose(wk.ee_pos(a), s["ee_pos"][a], atol=1e-4)  # site_xpos lags one substep
    msgspec.json.decode(encode(SceneState(stamp_ns=c.stamp_ns, seq=0, **s)), type=SceneState)
    msgspec.json.decode(encode(JointState(stamp_ns=c.stamp_ns, seq=0, **js)), type=JointState)


@pytest.mark.parametrize("dt", [0.0015, 0.0005, 0.0021])
def test_control_period_must_be_a_multiple_of_the_timestep(dt):
    """dt not an integer (>= 1) multiple of the model timestep is rejected with both numbers in the message."""
    with pytest.raises(ValueError, match="not a multiple of the model timestep"):
        SimCore(SimConfig(base="ideal"), dt)


@pytest.mark.parametrize("dt", [0.001, 0.002, 0.005])
def test_valid_control_periods_give_whole_substeps(dt):
    """dt = n * timestep gives n substeps and an integer-ns period."""
    c = SimCore(SimConfig(base="ideal"), dt)
    assert c.nsub * c.m.opt.timestep == pytest.approx(dt)
    assert c.dt_ns == round(dt * 1e9)


def test_the_base_speed_clamps_default_to_the_models_base_actuator_range():
    """One source: the sim's default planar speed and yaw rate clamps are the model's base velocity servos'
    ctrlrange (what the MJCF lets the base do), so a default command is never clipped twice differently."""
    c = SimCore(SimConfig(base="ideal"), DT)
    assert c.m.actuator("base_x").ctrlrange[1] == c.m.actuator("base_y").ctrlrange[1] == SimConfig().base_v_max
    assert c.m.actuator("base_yaw").ctrlrange[1] == SimConfig().base_wz_max


@pytest.mark.parametrize("base", ["ideal", "wheels"])
def test_a_diverged_step_is_seen_though_mujoco_resets_the_state(base, tmp_path, monkeypatch):
    """MuJoCo meets a NaN (or a huge value) in qpos, qvel or qacc by resetting the data (auto-reset: the robot would
    jump to the model's qpos0, every number finite again), so the sim reads its divergence from MuJoCo's warning
    counts: `finite` is False after such a step, and stays so."""
    monkeypatch.chdir(tmp_path)  # (MuJoCo writes its warning to MUJOCO_LOG.TXT in the working directory)
    c = SimCore(msgspec.convert({"base": base}, SimConfig), 0.001)
    for _ in range(10):
        c.step()
    assert c.finite()
    c.d.qvel[c.vadr[0]] = np.nan  # a joint's velocity blown up
    c.step()
    assert np.all(np.isfinite(c.d.qpos)) and np.all(np.isfinite(c.d.qvel))  # MuJoCo reset it
    assert not c.finite()
    c.step()
    assert not c.finite()
