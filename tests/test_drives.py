"""The robot side's own limits (locoman.sim.drives) in the simulated CENTAURO, without Zenoh: whatever the sim is
sent, a joint moves no faster than the model's velocity limit and the base's twist changes no faster than the
drives' acceleration limits; stale commands are refused."""

from __future__ import annotations

import math

import numpy as np
import pytest

from locoman.core import model as rm
from locoman.schemas.config import SimConfig
from locoman.sim.core import SimCore
from locoman.sim.drives import check_stamp

DT = 0.002  # [s]
SLACK = 1.05  # the servo's tracking transient on top of a reference moving at the limit


def _dq(c: SimCore, arm: str) -> np.ndarray:
    js = c.joint_state()
    return np.array([js["dq"][js["names"].index(j)] for j in rm.ARM_JOINTS[arm]])


def test_a_q_ref_step_moves_no_joint_faster_than_its_velocity_limit():
    """A forged step of 1 rad on every joint of the left arm (within the position limits)."""
    c = SimCore(SimConfig(), DT)
    lo, hi, vmax = rm.joint_limits(rm.ARM_JOINTS["left"])
    q0 = c.arm["left"].q_ref.copy()
    target = np.clip(q0 + np.where(hi - q0 > q0 - lo, 1.0, -1.0), lo, hi)
    c.set_arm("left", target, np.zeros(6), c.stamp_ns, 0)
    peak = np.zeros(6)
    for _ in range(round(1.5 / DT)):
        c.set_arm("left", target, np.zeros(6), c.stamp_ns, 0)  # fresh every tick: never expires
        c.step()
        peak = np.maximum(peak, np.abs(_dq(c, "left")))
    assert np.all(peak <= vmax * SLACK), f"peak |dq| {np.round(peak, 2)} vs limits {vmax}"
    js = c.joint_state()
    q = np.array([js["q"][js["names"].index(j)] for j in rm.ARM_JOINTS["left"]])
    assert np.abs(q - target).max() < 0.02, "and it gets there"


def test_a_huge_qd_ref_is_clamped_to_the_velocity_limit():
    """qd_ref = 100 rad/s on every joint for 2 s, the q_ref held at home: no joint beyond its limit, the pelvis
    stays put."""
    c = SimCore(SimConfig(), DT)
    _, _, vmax = rm.joint_limits(rm.ARM_JOINTS["left"])
    q0 = c.arm["left"].q_ref.copy()
    p0 = np.array(c.joint_state()["pelvis_pos"])
    peak = np.zeros(6)
    for k in range(round(2.0 / DT)):
        c.set_arm("left", q0, np.full(6, 100.0), c.stamp_ns, k)
        c.step()
        peak = np.maximum(peak, np.abs(_dq(c, "left")))
    assert np.all(peak <= vmax * SLACK), f"peak |dq| {np.round(peak, 2)} vs limits {vmax}"
    assert np.linalg.norm(np.array(c.joint_state()["pelvis_pos"]) - p0) < 0.05


def _realised(c: SimCore) -> np.ndarray:
    return np.array([*c.v_applied[:2], c.wz_applied])


def _max_accel(trace: list[np.ndarray]) -> tuple[float, float]:
    """Largest planar [m/s^2] and yaw [rad/s^2] change of the realised twist per tick."""
    a = np.diff(np.array(trace), axis=0) / DT
    return float(np.hypot(a[:, 0], a[:, 1]).max()), float(np.abs(a[:, 2]).max())


def test_a_base_resumed_after_expiry_ramps_in_and_an_expired_one_ramps_out():
    cfg = SimConfig()
    c = SimCore(cfg, DT)
    trace = []
    for phase_s, cmd in ((0.6, True), (0.4, False), (0.6, True)):  # drive, go silent past the TTL, resume
        for _ in range(round(phase_s / DT)):
            if cmd:
                c.set_base(np.array([0.8, 0.3, 0.0]), 0.8, c.stamp_ns, c.k)
            c.step()
            trace.append(_realised(c))
    lin, ang = _max_accel(trace)
    assert lin <= cfg.base_a_max * 1.0001 and ang <= cfg.base_alpha_max * 1.0001, (lin, ang)
    assert math.hypot(*trace[-1][:2]) == pytest.approx(math.hypot(0.8, 0.3)), "full speed again"
    assert np.all(trace[round(1.0 / DT) - 1] == 0.0), "stopped while expired"


def test_after_an_estop_clears_the_waiting_command_ramps_in():
    cfg = SimConfig()
    c = SimCore(cfg, DT)
    c.hold()
    trace = []
    for _ in range(round(0.5 / DT)):
        c.set_base(np.array([1.0, 0.0, 0.0]), 0.0, c.stamp_ns, c.k)
        c.step()
        trace.append(_realised(c))
    assert _max_accel([np.zeros(3), *trace])[0] <= cfg.base_a_max * 1.0001
    assert trace[-1][0] == pytest.approx(1.0)


def test_the_measured_pelvis_acceleration_stays_within_the_drive_limit_on_a_step():
    cfg = SimConfig()
    c = SimCore(cfg, DT)
    vel = []
    for _ in range(round(0.5 / DT)):
        c.set_base(np.array([1.0, 0.0, 0.0]), 0.0, c.stamp_ns, c.k)
        c.step()
        vel.append(c.joint_state()["pelvis_lin_vel"][0])
    acc = np.abs(np.diff(vel)) / DT
    assert acc.max() <= cfg.base_a_max * 1.2, f"pelvis acceleration {acc.max():.1f} m/s^2"


@pytest.mark.parametrize(("stamp", "now", "ok"), [(0, 0, True), (5, 100, True), (0, 100, True), (0, 101, False),
                                                  (101, 100, False), (10**18, 100, False)])
def test_commands_ahead_or_older_than_the_ttl_are_refused(stamp, now, ok):
    assert (check_stamp(stamp, now, 100) is None) is ok
