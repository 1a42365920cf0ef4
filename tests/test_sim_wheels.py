"""The sim on its wheels (sim.base = "wheels", locoman.sim.core.SimCore in-process, no Zenoh) on a flat floor:
the measured pelvis twist tracks forward / sideways / diagonal / turning commands, a squat does not roll the
wheels, a stop from full speed on command expiry does not tip the robot, a standing robot does not drift.
Each test prints what it measured (pytest -s)."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest

from locoman.core import model as rm
from locoman.robot_models import CENTAURO_WHEELS_XML
from locoman.schemas.config import SimConfig
from locoman.sim.core import SimCore
from locoman.sim.locomotion import SWAY_HZ, sway_range

DT = 0.004  # [s] control tick (250 Hz, the scenarios' rate): 4 model steps


@pytest.fixture(scope="module")
def floor(tmp_path_factory) -> str:
    """The wheels robot on an empty floor (scene_wheels.xml has a wall 1.45 m ahead)."""
    p = tmp_path_factory.mktemp("floor") / "floor.xml"
    p.write_text(f'<mujoco model="floor"><include file="{CENTAURO_WHEELS_XML}"/>'
                 '<worldbody><geom name="floor" size="0 0 0.05" type="plane"/></worldbody></mujoco>')
    return str(p)


def sim(floor: str, **cfg) -> SimCore:
    return SimCore(msgspec.convert({"base": "wheels", "scene": floor, **cfg}, SimConfig), DT)


def rpy(quat) -> tuple[float, float, float]:
    """(roll, pitch, yaw) [rad] of a wxyz quaternion (Z-Y-X Euler angles)."""
    w, x, y, z = quat
    return (math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y)),
            math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x)))),
            math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def twist(c: SimCore) -> np.ndarray:
    """Measured (vx, vy [m/s] in the pelvis heading frame, wz [rad/s])."""
    js = c.joint_state()
    yaw = rpy(js["pelvis_quat"])[2]
    vx, vy = js["pelvis_lin_vel"][:2]
    return np.array([math.cos(yaw) * vx + math.sin(yaw) * vy, -math.sin(yaw) * vx + math.cos(yaw) * vy,
                     js["pelvis_ang_vel"][2]])


def contacts(c: SimCore) -> np.ndarray:
    """(4, 2) [m] wheel contact points on the floor (world x, y)."""
    return np.array([c.d.site_xpos[c.m.site(s).id][:2] for s in rm.CONTACT_SITES])


def drive(c: SimCore, v, wz: float, seconds: float, every=None) -> None:
    """A fresh base command every tick for `seconds` of sim time; every(c) after each tick."""
    for _ in range(round(seconds / DT)):
        c.set_base(np.asarray(v, float), wz, c.stamp_ns, c.k)
        c.step()
        if every is not None:
            every(c)


@pytest.mark.parametrize(("name", "cmd"), [("forward", (0.4, 0.0, 0.0)), ("sideways", (0.0, 0.4, 0.0)),
                                           ("diagonal", (0.3, -0.3, 0.0)), ("turning", (0.0, 0.0, 0.5))])
def test_pelvis_twist_tracks_the_command_within_10_percent(floor, name, cmd):
    """From standing (wheels straight ahead), 3 s of a constant twist: in the last second the measured twist is
    within 10 % of the command (translation: |v - v_cmd| <= 0.1 |v_cmd|, yaw rate < 0.04 rad/s; turning:
    |wz - wz_cmd| <= 0.1 wz_cmd, drift < 0.04 m/s). Settling time: the last time it was outside."""
    c = sim(floor)
    v_cmd, wz_cmd = np.array(cmd[:2]), cmd[2]
    err: list[float] = []

    def rec(c: SimCore) -> None:
        t = twist(c)
        if wz_cmd:
            err.append(max(abs(t[2] - wz_cmd) / abs(wz_cmd), np.hypot(*t[:2]) / 0.4))
        else:
            err.append(max(np.hypot(*(t[:2] - v_cmd)) / np.hypot(*v_cmd), abs(t[2]) / 0.4))

    drive(c, [*v_cmd, 0.0], wz_cmd, 3.0, rec)
    e = np.array(err)
    out = np.flatnonzero(e > 0.1)
    settle = (out[-1] + 1) * DT if out.size else 0.0
    print(f"{name} {cmd}: settling (10 %, steering included) {settle:.3f} s; steady-state error "
          f"{e[-round(1 / DT):].max() * 100:.1f} %; steering {np.degrees(c.wheels.targets.delta).round(1)} deg")
    assert e[-round(1 / DT):].max() <= 0.1
    assert c.finite()


def test_stop_from_full_speed_on_command_expiry_does_not_tip(floor):
    """At the sim's speed limit (base_v_max, 1 m/s) forward, then no more commands: after cmd_timeout_s the
    base stops (the locomotion layer slews the twist at 3 m/s^2, below CENTAURO's tipping acceleration); peak
    roll and pitch stay small, the pelvis height stays up, the robot comes to rest. Once the wheels' twist is
    zero the pelvis only rocks on its legs: at SWAY_HZ (within 20 %, from the times its forward speed changes
    sign the first four times), over a range of at most 2 v / omega (a speed change of v gives the rocking a
    speed amplitude of at most v: what tests/test_two_host.py's link cut bounds the pelvis with)."""
    c = sim(floor)
    v0 = c.cfg.base_v_max
    drive(c, [v0, 0.0, 0.0], 0.0, 2.0)
    assert twist(c)[0] == pytest.approx(v0, rel=0.1)
    z0 = c.joint_state()["pelvis_pos"][2]
    peak, zmin, t_stop = 0.0, z0, None
    rocking: list[tuple[float, np.ndarray, float]] = []  # (t [s], pelvis x, y [m], forward speed [m/s])
    for k in range(round(2.0 / DT)):
        c.step()
        js = c.joint_state()
        r, p, _ = rpy(js["pelvis_quat"])
        peak, zmin = max(peak, abs(r), abs(p)), min(zmin, js["pelvis_pos"][2])
        if t_stop is None and np.hypot(*js["pelvis_lin_vel"][:2]) < 0.01:
            t_stop = (k + 1) * DT
        if not c.wheels.loco.twist.any():
            rocking.append(((k + 1) * DT, np.array(js["pelvis_pos"][:2]), twist(c)[0]))
    v_end = np.hypot(*c.joint_state()["pelvis_lin_vel"][:2])
    turns = [t for (t, _, a), (_, _, b) in zip(rocking, rocking[1:], strict=False) if a * b < 0]
    first = turns[:4]  # (later, near rest, the wheel contacts' jitter adds turns of their own)
    hz = (len(first) - 1) / (2 * (first[-1] - first[0])) if len(first) > 2 else 0.0
    pos = np.array([p for _, p, _ in rocking])
    span, bound = float(np.hypot(*(pos.max(0) - pos.min(0)))), sway_range(v0)
    print(f"stop from {v0} m/s: peak |roll|, |pitch| {math.degrees(peak):.2f} deg, pelvis dips "
          f"{(z0 - zmin) * 1e3:.1f} mm, below 0.01 m/s after {t_stop} s (incl. the {c.cfg.cmd_timeout_s} s time-out); "
          f"once the wheels' twist is zero ({rocking[0][0] if rocking else None} s) it rocks at {hz:.2f} Hz "
          f"({len(turns)} turns: {[round(t, 3) for t in turns]}) over {span * 1e3:.1f} mm (bound {bound * 1e3:.1f})")
    assert peak < math.radians(5.0)
    assert z0 - zmin < 0.03
    assert v_end < 0.01 and t_stop is not None
    assert rocking and abs(hz - SWAY_HZ) <= 0.2 * SWAY_HZ, f"the pelvis rocks at {hz:.2f} Hz, not {SWAY_HZ}"
    assert span <= bound


def test_squat_lowest_to_highest_and_back_keeps_the_wheels_in_place(floor):
    """Squat rate at its limit from home down to the lowest pelvis height the legs allow (SQUAT_DZ_RANGE),
    up to the highest, back to home: every wheel contact moves < 1 cm on the floor; the pelvis follows dz."""
    lo, hi = rm.SQUAT_DZ_RANGE
    c = sim(floor, squat_min=lo, squat_max=hi)
    c0, z0 = contacts(c), c.joint_state()["pelvis_pos"][2]
    worst = [0.0]

    def rec(c: SimCore) -> None:
        worst[0] = max(worst[0], float(np.abs(contacts(c) - c0).max()))

    rate = c.cfg.squat_rate_max
    for target, sign in ((lo, -1), (hi, 1)):
        drive(c, [0.0, 0.0, sign * rate], 0.0, abs(target - c.dz) / rate + 0.3, rec)
        assert c.dz == target
        assert c.joint_state()["pelvis_pos"][2] - z0 == pytest.approx(target, abs=5e-3)
    drive(c, [0.0, 0.0, -rate], 0.0, hi / rate, rec)
    drive(c, [0.0, 0.0, 0.0], 0.0, 0.5, rec)
    print(f"squat {lo} -> {hi} -> {c.dz:.3f} m: wheels moved at most {worst[0] * 1e3:.2f} mm on the floor")
    assert worst[0] < 0.01
    assert abs(c.dz) < 1e-9


def test_standing_robot_drifts_less_than_1_cm_in_60_s(floor):
    """No command for 60 s of sim time: the pelvis moves < 1 cm in the plane and turns < 0.01 rad."""
    c = sim(floor)
    js0 = c.joint_state()
    for _ in range(round(60.0 / DT)):
        c.step()
    js = c.joint_state()
    drift = np.hypot(*np.subtract(js["pelvis_pos"][:2], js0["pelvis_pos"][:2]))
    yaw = abs(rpy(js["pelvis_quat"])[2] - rpy(js0["pelvis_quat"])[2])
    print(f"standing 60 s: drift {drift * 1e3:.2f} mm, yaw {yaw:.2e} rad, "
          f"height {(js['pelvis_pos'][2] - js0['pelvis_pos'][2]) * 1e3:.2f} mm")
    assert drift < 0.01 and yaw < 0.01


def test_state_carries_steering_and_wheel_joints_and_the_measured_pelvis(floor):
    """state/joints names hold the ankle-yaw (steering) and wheel joints; the pelvis pose and twist come from
    the free joint (its measured state), and a clamped command (beyond base_v_max) moves it at the clamp."""
    c = sim(floor)
    names = c.joint_state()["names"]
    assert set(rm.WHEEL_JOINTS) <= set(names) and {f"ankle_yaw_{i}" for i in rm.LEGS} <= set(names)
    drive(c, [3.0, 0.0, 0.0], 0.0, 1.5)
    assert c.v_applied[0] == c.cfg.base_v_max
    js = c.joint_state()
    adr = c.m.joint("reference").qposadr[0]
    np.testing.assert_array_equal(js["pelvis_pos"], c.d.qpos[adr:adr + 3])
    np.testing.assert_array_equal(js["pelvis_quat"], c.d.qpos[adr + 3:adr + 7])
    assert js["pelvis_lin_vel"][0] == pytest.approx(c.cfg.base_v_max, rel=0.1)
    wheel = np.array([js["dq"][names.index(j)] for j in rm.WHEEL_JOINTS])
    np.testing.assert_allclose(np.abs(wheel), c.cfg.base_v_max / 0.124, rtol=0.1)



def test_a_push_that_turns_the_robot_is_undone_by_the_heading_hold(floor):
    """A 1 s yaw torque (300 N m, e.g. a hand shoved off a wall) turns the standing robot; once it stops the
    heading returns to the commanded one (the integral of wz, here 0) within 0.01 rad in 3 s."""
    c = sim(floor)
    b = c.m.body("pelvis").id
    for _ in range(round(1.0 / DT)):
        c.d.xfrc_applied[b, 5] = 300.0
        c.step()
    c.d.xfrc_applied[b, 5] = 0.0
    turned = rpy(c.joint_state()["pelvis_quat"])[2]
    for _ in range(round(3.0 / DT)):
        c.step()
    yaw = rpy(c.joint_state()["pelvis_quat"])[2]
    print(f"heading hold: pushed to {math.degrees(turned):.1f} deg, back to {math.degrees(yaw):.2f} deg in 3 s")
    assert abs(turned) > 0.05 and abs(yaw) < 0.01
