"""The robot side's own limits (locoman.sim.drives) in the simulated CENTAURO, without Zenoh: whatever the sim is
sent, a joint moves no faster than the model's velocity limit and the base's twist changes no faster than the
drives' acceleration limits; stale commands are refused."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from locoman.core import model as rm
from locoman.schemas.config import SimConfig
from locoman.sim.core import SimCore
from locoman.sim.drives import ArmDrive, BaseGuard, Drives, check_stamp, contact_cut, support_margin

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
    cfg = SimConfig(tip_margin_m=0.0)  # (the ramps alone: the step lifts the front wheels, and the tip watch would
    # stop the base; test_the_tip_watch_brings_a_rocking_base_to_rest_gently)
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


def test_contact_cut_takes_out_only_the_motion_into_the_contact_and_more_of_it_as_the_force_rises():
    f = np.array([-200.0, 0.0])  # the world pushes the robot back (-x): moving +x pushes into it
    v = np.array([0.3, 0.2])
    assert contact_cut(v, np.array([-100.0, 0.0]), 150.0, 250.0) is v  # below the soft bound: untouched
    np.testing.assert_allclose(contact_cut(v, f, 150.0, 250.0), [0.15, 0.2])  # half way: half of the x motion
    np.testing.assert_allclose(contact_cut(v, 1.5 * f, 150.0, 250.0), [0.0, 0.2])  # at and above the bound: none
    away = np.array([-0.3, 0.2])
    assert contact_cut(away, 1.5 * f, 150.0, 250.0) is away  # backing off and along it stay free
    diag = contact_cut(v, np.array([-300.0, -300.0]) / math.sqrt(2) * math.sqrt(2), 150.0, 250.0)
    u = np.array([1.0, 1.0]) / math.sqrt(2)  # into the contact
    assert abs(diag @ u) < 1e-12 and diag @ np.array([1.0, -1.0]) == pytest.approx(v @ np.array([1.0, -1.0]))


def test_support_margin_is_the_centre_of_pressure_s_distance_to_the_nearest_edge():
    sq = np.array([[0.3, 0.3], [0.3, -0.3], [-0.3, 0.3], [-0.3, -0.3]])  # in rm.LEGS order: FL, FR, HL, HR
    assert support_margin(sq, np.full(4, 100.0)) == pytest.approx(0.3)  # loads even: the centre
    assert support_margin(sq, np.array([100.0, 100.0, 0.0, 0.0])) == pytest.approx(0.0)  # on the front edge
    assert support_margin(sq, np.array([150.0, 150.0, 50.0, 50.0])) == pytest.approx(0.15)
    assert support_margin(sq, np.array([100.0, 0.0, 0.0, 100.0])) == pytest.approx(0.3)  # a diagonal: not tipping
    assert support_margin(sq, np.zeros(4)) == -math.inf  # off the floor


def test_the_tip_watch_latches_on_a_margin_held_low_and_lets_go_only_after_it_holds_again():
    cfg = SimConfig()  # tip_margin_m 0.05
    g = BaseGuard(DT)
    v, now = np.array([0.4, 0.0, 0.0]), np.array([0.4, 0.0, 0.0])
    for _ in range(round(0.04 / DT)):  # a hop off the floor (10-45 ms): no stop
        assert g.command(v, 0.5, 0.0, cfg, now, 0.5)[0] is v
    assert g.command(v, 0.5, 0.2, cfg, now, 0.5)[0] is v and not g.tipping
    for _ in range(round(BaseGuard.TIP_DETECT_S / DT) - 1):
        g.command(v, 0.5, 0.01, cfg, now, 0.5)
    assert not g.tipping
    out, wz = g.command(v, 0.5, 0.01, cfg, now, 0.5)  # held low TIP_DETECT_S: latched
    assert g.tipping and g.tip_stops == 1
    step = BaseGuard.TIP_DECEL * DT
    assert out[0] == pytest.approx(0.4 - step) and wz == pytest.approx(0.5 - step)
    for _ in range(round(2.0 / DT)):
        g.command(v, 0.5, 0.08, cfg, now, 0.5)  # above the bound, below the release (0.10): held
    assert g.tipping
    for _ in range(round(BaseGuard.TIP_HOLD_S / DT) - 1):
        g.command(v, 0.5, 0.2, cfg, now, 0.5)
    assert g.tipping  # not yet held long enough
    assert g.command(v, 0.5, 0.2, cfg, now, 0.5)[0] is v and not g.tipping and g.tip_stops == 1
    assert g.command(v, 0.5, None, cfg, now, 0.5)[0] is v  # the ideal base: no wheels, nothing to tip


def _push_into_the_wall(cfg: SimConfig, seconds: float = 6.0) -> tuple[np.ndarray, np.ndarray, SimCore]:
    """Drive the base at 0.3 m/s toward the wall (the arms held at home, the left hand ahead): each tick's net
    horizontal contact force [N] and tipping margin [m]."""
    c = SimCore(cfg, DT)
    force, load = [], []
    for k in range(round(seconds / DT)):
        c.set_base(np.array([0.3, 0.0, 0.0]), 0.0, c.stamp_ns, k)
        for a, r in c.arm.items():
            c.set_arm(a, r.q_ref.copy(), np.zeros(len(r.q_ref)), c.stamp_ns, k)
        c.step()
        force.append(math.hypot(*c.contact_force[:2]))
        load.append(c.tip_margin)
    return np.array(force), np.array(load), c


def _contacts_by_definition(c: SimCore) -> tuple[np.ndarray, np.ndarray]:
    """SimCore.contacts' two readouts straight from their definitions, every contact through mj_contactForce: the net
    force on the robot (pelvis frame) of its contacts with anything but the floor, and each wheel's normal load on
    the floor."""
    m, d = c.m, c.d
    robot_root = m.body_rootid[m.body("pelvis").id]
    wheel = {m.body(f"wheel_{i}").id: n for n, i in enumerate(rm.LEGS)}
    f, loads, cf = np.zeros(3), np.zeros(len(rm.LEGS)), np.zeros(6)
    for i in range(d.ncon):
        g = d.contact.geom[i]
        b = m.geom_bodyid[g]
        mine = [m.body_rootid[x] == robot_root for x in b]
        if mine[0] == mine[1]:
            continue
        r, w = (0, 1) if mine[0] else (1, 0)
        mujoco.mj_contactForce(m, d, i, cf)
        if b[w] == 0 and m.geom_type[g[w]] == mujoco.mjtGeom.mjGEOM_PLANE:  # the floor
            if b[r] in wheel:
                loads[wheel[b[r]]] += cf[0]
            continue
        on_b1 = d.contact.frame[i].reshape(3, 3).T @ cf[:3]  # world frame, on geom 1's body
        f += on_b1 if r == 1 else -on_b1
    return d.xmat[c.pelvis_body].reshape(3, 3).T @ f, loads


def test_the_contact_readout_is_the_sum_of_each_contact_s_force_by_its_definition():
    """Driven into the wall with its hands ahead, ticks with the hands in contact and without: the readout the
    guard and the tip watch use (a loop over plain lists) equals the sum over contacts through mj_contactForce."""
    c = SimCore(SimConfig(), DT)
    seen_wall = loaded = 0
    for k in range(round(4.5 / DT)):
        c.set_base(np.array([0.3, 0.0, 0.0]), 0.0, c.stamp_ns, k)
        c.step()
        if k % 25:
            continue
        f, loads = _contacts_by_definition(c)
        assert c.contact_force == pytest.approx(f, rel=1e-9, abs=1e-9)
        assert c.wheel_loads == pytest.approx(loads, rel=1e-12, abs=1e-12)
        loaded += bool(loads.min() > 0.0)
        seen_wall += bool(np.hypot(*f[:2]) > 10.0)
    assert seen_wall >= 5 and loaded >= 50  # the hands did press on the wall, the wheels did carry the robot


def test_the_base_pushes_into_the_wall_no_harder_than_the_bound_and_keeps_its_wheels_down():
    """The base told to drive on into the wall (the hands against it from about 3 s): the robot side cuts its
    motion into the contact, so the push settles below contact_force_max_n and the robot keeps its tipping
    margin; with the bound lifted out of reach the tip watch brings the base to rest; with both lifted the same
    command presses at twice the bound and lifts the front wheels (no margin left)."""
    cfg = SimConfig()
    force, load, c = _push_into_the_wall(cfg)
    late = slice(round(4.0 / DT), None)  # after the impact
    assert force.max() > cfg.contact_force_soft_n  # it did reach the wall
    assert force[late].max() < cfg.contact_force_max_n, force[late].max()
    assert load[late].min() > 2 * cfg.tip_margin_m, load[late].min()
    assert abs(c.v_applied[0]) < 0.05 and c.guard.cut_ticks > 0
    lifted = {"contact_force_soft_n": 4000.0, "contact_force_max_n": 5000.0}
    _, _, tip = _push_into_the_wall(SimConfig(**lifted))  # the contact bound lifted: the tip watch stops it
    assert tip.guard.tip_stops >= 1 and tip.guard.cut_ticks == 0
    free, free_load, _ = _push_into_the_wall(SimConfig(**lifted, tip_margin_m=0.0))  # both lifted
    assert np.median(free[late]) > 2 * cfg.contact_force_max_n, np.median(free[late])
    assert np.median(free_load[late]) < 0.01, np.median(free_load[late])
    print(f"pushed into the wall at 0.3 m/s: guarded, net contact force {force.max():.0f} N peak (impact), "
          f"{force[late].max():.0f} N after, tipping margin {load[late].min():.3f} m; unguarded, "
          f"{np.median(free[late]):.0f} N, margin {np.median(free_load[late]):.3f} m (median)")


def test_the_tip_watch_brings_a_rocking_base_to_rest_gently():
    """The base sent 1 m/s sideways at 4 m/s^2 (the sim's own clamps allow both): the robot rocks on its legs, and its
    tipping margin stays near 0 for over 0.1 s (with the watch off, for over 0.3 s at full speed). The tip watch
    latches and the base slows at TIP_DECEL, not at the drives' limit, until the margin has held again."""
    def run(cfg: SimConfig) -> tuple[SimCore, list[tuple[bool, float, float]]]:
        c = SimCore(cfg, DT)
        trace = []
        for k in range(round(1.2 / DT)):
            c.set_base(np.array([0.0, 1.0, 0.0]), 0.0, c.stamp_ns, k)
            c.step()
            trace.append((c.guard.tipping, math.hypot(*c.v_applied[:2]), c.tip_margin))
        return c, trace

    c, trace = run(SimConfig(base_a_max=4.0))
    assert c.guard.tip_stops >= 1
    held = np.array([sp for tipping, sp, _ in trace if tipping])
    assert len(held) > 0.2 / DT
    assert np.abs(np.diff(held)).max() / DT <= BaseGuard.TIP_DECEL * 1.0001
    assert held[-1] < held[0] - 0.15  # slowing down
    off, trace_off = run(SimConfig(base_a_max=4.0, tip_margin_m=0.0))
    assert off.guard.tip_stops == 0 and trace_off[-1][1] == pytest.approx(1.0)
    assert sum(m < SimConfig().tip_margin_m for *_, m in trace_off) * DT > 0.3


def _wind_up_the_elbow(cfg: SimConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray, SimCore]:
    """The base brought up to the wall (0.3 m/s for 3.5 s, the contact cut holds it there), then the left elbow's
    command run on into the wall at 1 rad/s for 1 s, as an admittance integrating a push into a wall winds its
    q_ref up: each tick's left-hand contact force [N], tipping margin [m] and the elbow reference's lead over the
    measured joint [rad], from 3.9 s."""
    c = SimCore(cfg, DT)
    q = {a: r.q_ref.copy() for a, r in c.arm.items()}
    elbow = rm.ARM_JOINTS["left"].index("j_arm1_4")
    hand, margin, lead = [], [], []
    for k in range(round(7.0 / DT)):
        t = k * DT
        c.set_base(np.array([0.3 if t < 3.5 else 0.0, 0.0, 0.0]), 0.0, c.stamp_ns, k)
        qd = np.zeros(6)
        if 4.0 < t < 5.0:
            q["left"][elbow] += 1.0 * DT
            qd[elbow] = 1.0
        c.set_arm("left", q["left"].copy(), qd, c.stamp_ns, k)
        c.set_arm("right", q["right"].copy(), np.zeros(6), c.stamp_ns, k)
        c.step()
        if t > 3.9:
            hand.append(c.hand_forces()["left"])
            margin.append(c.tip_margin)
            lead.append(c.drives.arm["left"].q[elbow] - c.d.qpos[c.arm_qadr["left"][elbow]])
    return np.array(hand), np.array(margin), np.array(lead), c


def test_an_arm_command_run_ahead_into_the_wall_presses_no_harder_than_the_following_error_bound_lets_it():
    """The robot side's following-error bound (sim.arm_lead_max_rad): the drives' reference leads the blocked elbow
    by at most the bound, so the hand presses less and the robot keeps its wheels down; with the bound lifted out of
    reach (1 rad: the servo saturates first) the same command presses the hand harder and tips the robot onto an
    edge of its support (no margin left)."""
    cfg = SimConfig()
    hand, margin, lead, c = _wind_up_the_elbow(cfg)
    step = rm.joint_limits(("j_arm1_4",))[2][0] * DT  # one tick at the joint's speed limit
    assert lead.max() <= cfg.arm_lead_max_rad + step, lead.max()
    assert c.drives.arm["left"].lead_ticks > 0
    assert margin.min() > 2 * cfg.tip_margin_m, margin.min()
    free_hand, free_margin, free_lead, _ = _wind_up_the_elbow(SimConfig(arm_lead_max_rad=1.0))
    assert free_lead.max() > 2 * cfg.arm_lead_max_rad, free_lead.max()
    assert free_margin.min() < 0.01, free_margin.min()
    assert free_hand.max() > 1.2 * hand.max(), (free_hand.max(), hand.max())
    print(f"elbow wound up into the wall: bounded, lead {lead.max():.3f} rad, hand {hand.max():.0f} N peak, margin "
          f"{margin.min():.3f} m; unbounded, lead {free_lead.max():.3f} rad, hand {free_hand.max():.0f} N, margin "
          f"{free_margin.min():.3f} m")


def test_while_the_robot_is_tipping_the_arm_drives_yield_instead_of_pushing():
    """yield_to (the tip watch holds): the drives' reference goes to the measured joints at the speed limit, whatever
    the command, and the feed-forward is dropped, so an arm pressing against the world stops pushing the robot over;
    once the watch lets go the reference moves toward the command again."""
    names = rm.ARM_JOINTS["left"]
    _, _, vmax = rm.joint_limits(names)
    drive = ArmDrive(names, np.zeros(6), DT)
    q_meas = np.full(6, -0.05)  # the joints held 0.05 rad behind (a hand pressed against a wall)
    drive.track(np.full(6, 0.1), np.full(6, 1.0), q_meas, 0.1)
    assert np.all(drive.q > 0.0) and np.all(drive.qd > 0.0)  # pressing on
    for _ in range(round(0.1 / DT)):
        drive.track(np.full(6, 0.5), np.full(6, 1.0), q_meas, 0.1, yield_to=True)
    np.testing.assert_allclose(drive.q, q_meas)
    assert np.all(drive.qd == 0.0) and drive.yield_ticks == round(0.1 / DT)
    before = drive.q.copy()
    drive.track(np.full(6, 0.5), np.full(6, 1.0), q_meas, 0.1)  # let go: on toward the command, at most one step
    assert np.all(drive.q > before) and np.all(drive.q - before <= vmax * DT + 1e-12)


def test_the_drive_of_both_arms_counts_the_following_error_bound_per_arm():
    """The arms share one drive (`Drives.arms`, one set of array operations a tick): the bound holding the left arm
    back counts for the left arm alone, and each arm's `q` and `qd` are its part of the shared arrays."""
    q0 = {a: np.zeros(len(rm.ARM_JOINTS[a])) for a in rm.ARMS}
    dr = Drives(q0, {a: np.arange(len(rm.ARM_JOINTS[a])) for a in rm.ARMS}, DT)
    n = len(rm.ARM_JOINTS["left"])
    q_ref = np.full(len(dr.arms.q), 0.01)
    q_meas = np.zeros(len(dr.arms.q))
    q_meas[:n] = -0.2  # the left arm held 0.2 rad behind its reference (beyond a 0.1 rad bound); the right free
    for _ in range(3):
        dr.arms.track(q_ref, np.ones(len(q_ref)), q_meas, 0.1)
        q_meas[n:] = dr.arms.q[n:]  # the right arm follows its reference
    assert dr.arm["left"].lead_ticks == 3 and dr.arm["right"].lead_ticks == 0
    np.testing.assert_array_equal(dr.arm["right"].q, dr.arms.q[n:])
    np.testing.assert_array_equal(dr.arm["left"].qd, 0.0)  # the bound drops the feed-forward that would carry it on
    assert np.all(dr.arm["right"].qd > 0.0)
