"""The wheels base's locomotion core (locoman.sim.locomotion), pure numpy, on the model's leg geometry: contact
velocities, steering (shortest way round, rate limit, dead zone, ankle-yaw limits), wheel rates, leg IK."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from locoman.core import model as rm
from locoman.robot_models import CENTAURO_WHEELS_XML
from locoman.sim import locomotion as lm
from locoman.sim.wheels import leg_geometry

DT = 0.004  # [s]


@pytest.fixture(scope="module")
def g() -> lm.LegGeometry:
    return leg_geometry(mujoco.MjModel.from_xml_path(str(CENTAURO_WHEELS_XML)))


def test_geometry_is_centauro_at_home(g):
    """Big wheels r = 0.124 m; contacts at (+-0.3494, +-0.3498) m; wheels head along x at the home ankle yaw."""
    assert g.radius == pytest.approx(0.124)
    np.testing.assert_allclose(np.abs(g.contact[:, :2]), [[0.3494, 0.3498]] * 4, atol=1e-4)
    np.testing.assert_allclose(g.yaw_home, [0.746874, -0.746874, -0.746874, 0.746874])


def test_contact_velocity_is_the_rigid_body_velocity(g):
    """v_i = v + wz e_z x r_i: pure yaw gives |v_i| = wz |r_i| perpendicular to r_i; pure translation is v."""
    vc = lm.contact_velocity(g, np.array([0.0, 0.0]), 0.5)
    r = g.contact[:, :2]
    np.testing.assert_allclose(np.hypot(*vc.T), 0.5 * np.hypot(*r.T))
    np.testing.assert_allclose(np.einsum("ij,ij->i", vc, r), 0.0, atol=1e-12)
    np.testing.assert_allclose(lm.contact_velocity(g, np.array([0.3, -0.2, 9.0]), 0.0), [[0.3, -0.2]] * 4)


def test_steering_takes_the_shortest_way_round_and_rolls_backwards(g):
    """From straight ahead: a command straight back keeps the angle and rolls backwards; 120 deg left turns
    the wheels -60 deg and rolls them backwards; the wheel rate is v / 0.124 m with the model's sign."""
    st = lm.Steering(g)
    d, v_roll = st.step(np.tile([-0.5, 0.0], (4, 1)), DT)
    np.testing.assert_array_equal(d, 0.0)
    np.testing.assert_allclose(v_roll, -0.5)
    np.testing.assert_allclose(lm.wheel_rate(g, v_roll), g.roll_dir * -0.5 / 0.124)
    a = math.radians(120)
    for _ in range(200):
        d, v_roll = st.step(np.tile([0.5 * math.cos(a), 0.5 * math.sin(a)], (4, 1)), DT)
    np.testing.assert_allclose(d, a - math.pi, atol=1e-12)
    np.testing.assert_allclose(v_roll, -0.5, atol=1e-12)


def test_steering_is_rate_limited_and_holds_in_the_dead_zone(g):
    """|d delta| <= 3 rad/s * dt per tick; below 0.01 m/s the angle is held (CentauroSteering defaults)."""
    st = lm.Steering(g)
    prev = st.delta.copy()
    for _ in range(50):
        d, _ = st.step(np.tile([0.0, 0.3], (4, 1)), DT)
        assert np.abs(d - prev).max() <= lm.STEER_RATE_MAX * DT + 1e-12
        prev = d
    assert np.abs(d).max() == pytest.approx(50 * lm.STEER_RATE_MAX * DT)
    held = d.copy()
    d, v_roll = st.step(np.tile([0.009 / math.sqrt(2), -0.009 / math.sqrt(2)], (4, 1)), DT)
    np.testing.assert_array_equal(d, held)
    d, _ = st.step(np.tile([0.011, 0.0], (4, 1)), DT)
    assert not np.array_equal(d, held)


def test_wheels_steer_first_then_drive(g):
    """While a wheel is more than STEER_ALIGN[1] (30 deg) from its direction no wheel rolls; once every wheel
    is within STEER_ALIGN[0] (10 deg) they roll at the full projected speed."""
    st = lm.Steering(g)
    v = np.tile([0.0, 0.4], (4, 1))  # sideways: 90 deg to steer
    rolled = []
    for _ in range(round(1.0 / DT)):
        d, v_roll = st.step(v, DT)
        err = np.abs(np.abs(d) - math.pi / 2).max()
        if err > lm.STEER_ALIGN[1]:
            np.testing.assert_array_equal(v_roll, 0.0)
        if err < lm.STEER_ALIGN[0]:
            np.testing.assert_allclose(np.abs(v_roll), 0.4 * np.abs(np.sin(d)))
        rolled.append(np.abs(v_roll).max() > 0)
    assert rolled[-1] and not rolled[0]


def test_steering_never_leaves_the_ankle_yaw_limits(g):
    """Random twists (incl. spins about points near each wheel): the commanded ankle yaw stays within the
    joint limits; the wheels roll the contact velocity's component along their heading."""
    lo, hi, _ = rm.joint_limits([f"ankle_yaw_{i}" for i in rm.LEGS])
    loco = lm.Locomotion(g)
    rng = np.random.default_rng(3)
    worst = np.inf
    for _ in range(300):
        v, wz = rng.uniform(-1, 1, 2), rng.uniform(-1, 1)
        for _ in range(rng.integers(1, 60)):
            t = loco.step(v, wz, 0.0, DT)
            assert np.all(t.ankle_yaw >= lo) and np.all(t.ankle_yaw <= hi), t.ankle_yaw
            worst = min(worst, (t.ankle_yaw - lo).min(), (hi - t.ankle_yaw).min())
    assert worst >= lm.STEER_MARGIN - 1e-12
    print(f"closest approach to an ankle-yaw limit: {worst:.3f} rad")


def test_twist_is_slewed_below_the_tipping_acceleration(g):
    """A step from 1 m/s to 0 (an expired command) decays at TWIST_ACCEL_MAX, not in one tick."""
    loco = lm.Locomotion(g)
    for _ in range(200):
        loco.step(np.array([1.0, 0.0]), 0.0, 0.0, DT)
    assert loco.twist[0] == pytest.approx(1.0)
    loco.step(np.zeros(2), 0.0, 0.0, DT)
    assert loco.twist[0] == pytest.approx(1.0 - lm.TWIST_ACCEL_MAX * DT)


@pytest.mark.parametrize("dz", [-0.2, -0.1234, 0.0, 0.05, 0.1])
def test_leg_ik_agrees_with_the_numeric_squat_ik_and_the_limits(g, dz):
    """The closed-form leg IK equals locoman.core.model's Gauss-Newton squat table (same goal: contact at its
    home x, y, pelvis dz higher, ankle-yaw axis vertical) over the legs' range, inside the joint limits."""
    q = lm.leg_ik(g, dz)
    ref = rm.leg_targets_for_height(dz)
    kinds = ("hip_pitch", "knee_pitch", "ankle_pitch")
    # (the table is interpolated linearly between 2.5 mm grid points: 1e-5 rad off the grid)
    np.testing.assert_allclose(q, [[ref[f"{k}_{i}"] for k in kinds] for i in rm.LEGS], atol=5e-5)
    lo, hi, _ = rm.joint_limits([f"{k}_{i}" for i in rm.LEGS for k in kinds])
    assert np.all(q.ravel() > lo) and np.all(q.ravel() < hi)
