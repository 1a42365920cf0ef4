"""The CENTAURO model (robot_models/centauro) and its kinematics helper (locoman.core.model).

Facts quoted below are from the public CENTAURO description (ADVRHumanoids/iit-centauro-ros-pkg) and CartesI/O
configurations; the § numbers in the comments name the sources in robot_models/centauro/README.md (Provenance).
"""

from __future__ import annotations

import importlib.util

import mujoco
import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from locoman.core import model as M
from locoman.core.errors import InvalidParameter, LocomanError
from locoman.robot_models import CENTAURO_DIR, CENTAURO_XML, MODELS_DIR

SCENES = sorted(MODELS_DIR.glob("**/scene*.xml"))
RNG_SEED = 20240611
BALL_RADIUS = 0.071  # [m] ball hand collision sphere (§2.3)


@pytest.fixture(scope="module")
def mj_robot():
    return M.load_mujoco(scene=False)


@pytest.fixture(scope="module")
def pin_robot():
    return M.load_pinocchio()


def mj_home(m: mujoco.MjModel) -> mujoco.MjData:
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("home").id)
    mujoco.mj_forward(m, d)
    return d


def qadr(m, name: str) -> int:
    return int(m.joint(name).qposadr[0])


def pelvis_z(m, d) -> float:
    """The pelvis height: the ideal base's base_z slide, or the wheels base's free joint (its z)."""
    if mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "base_z") >= 0:
        return float(d.qpos[qadr(m, "base_z")])
    return float(d.qpos[qadr(m, "reference") + 2])


def dadr(m, name: str) -> int:
    return int(m.joint(name).dofadr[0])


def pin_q_from_mj(pm: pin.Model, m: mujoco.MjModel, qpos: np.ndarray) -> np.ndarray:
    """pinocchio q from a MuJoCo qpos, by joint name (the four base joints are one composite joint)."""
    q = pin.neutral(pm)
    for j in range(m.njnt):
        name = m.joint(j).name
        if name in M.BASE_JOINTS:
            q[M.BASE_JOINTS.index(name)] = qpos[m.jnt_qposadr[j]]
        else:
            q[pm.joints[pm.getJointId(name)].idx_q] = qpos[m.jnt_qposadr[j]]
    return q


def vtr(J: np.ndarray) -> np.ndarray:
    """beta_i = ((J J^T)^-1)_ii^(-1/2), paper Eq. 3-4."""
    return np.diag(np.linalg.inv(J @ J.T)) ** -0.5


def random_upper_body(m, rng, d) -> None:
    """Torso and both arms uniform within their limits; base x, y, yaw random; legs at home."""
    for n in M.TORSO_JOINTS + M.ARM_JOINTS["left"] + M.ARM_JOINTS["right"]:
        d.qpos[qadr(m, n)] = rng.uniform(*m.joint(n).range)
    d.qpos[qadr(m, "base_x")], d.qpos[qadr(m, "base_y")] = rng.uniform(-2, 2, 2)
    d.qpos[qadr(m, "base_yaw")] = rng.uniform(-np.pi, np.pi)


# ------------------------------------------------------------------------------------------------------------
# The file itself


def test_committed_xml_is_the_generated_one():
    spec = importlib.util.spec_from_file_location("centauro_generate", CENTAURO_DIR / "generate.py")
    gen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen)
    assert CENTAURO_XML.read_text() == gen.build_xml(), "run: python robot_models/centauro/generate.py"
    for path, text in gen.outputs().items():  # and the wheels variant, and its scene (scene.xml + it)
        assert path.read_text() == text, f"{path.name} is stale: run python robot_models/centauro/generate.py"


def test_names_masses_and_actuators_follow_the_facts(mj_robot):
    m = mj_robot
    # §2.2: current model with two ball hands ~ 118.03 kg.
    assert m.body_subtreemass[m.body("pelvis").id] == pytest.approx(118.03, abs=0.02)
    # One actuator per joint, named after it: base x/y/yaw, torso, arms, legs, wheels.
    assert [m.actuator(i).name for i in range(m.nu)] == list(M.BASE_ACTUATORS + M.POSITION_JOINTS
                                                            + M.WHEEL_JOINTS)
    gains = {"torso_yaw": (1000, 30), "j_arm1_1": (500, 10), "j_arm2_4": (500, 10), "j_arm1_5": (100, 5),
             "j_arm2_6": (100, 5), "hip_yaw_3": (3000, 30), "hip_pitch_2": (3000, 30),
             "knee_pitch_4": (3000, 30), "ankle_pitch_1": (1000, 10), "ankle_yaw_2": (300, 10)}  # §4
    for n, (kp, kv) in gains.items():
        a = m.actuator(n)
        assert (a.gainprm[0], -a.biasprm[1], -a.biasprm[2]) == (kp, kp, kv), n
    for n in M.POSITION_JOINTS:  # position servos: ctrlrange = joint range
        np.testing.assert_array_equal(m.actuator(n).ctrlrange, m.joint(n).range)
    for n in M.WHEEL_JOINTS:
        assert m.actuator(n).gainprm[0] == 30 and not m.jnt_limited[m.joint(n).id]
    # No body gravity compensation: the sim feeds qfrc_bias forward instead.
    assert not np.any(m.body_gravcomp)
    # The 1 kHz tick is an integer number of steps.
    assert (1e-3 / m.opt.timestep) == pytest.approx(round(1e-3 / m.opt.timestep))


def test_joint_limits_and_home_q():
    lo, hi, vmax = M.joint_limits(["j_arm2_2", "knee_pitch_1", "ankle_yaw_4", "j_wheel_3", "torso_yaw"])
    np.testing.assert_array_equal(lo, [-3.4258, -2.4056, -2.6046, -np.inf, -2.618])  # §2 table
    np.testing.assert_array_equal(hi, [-0.0138, 2.3994, 2.5514, np.inf, 2.618])
    np.testing.assert_array_equal(vmax, [3.86, 8.8, 20.0, 20.0, 5.7])
    q = M.home_q()
    assert tuple(q) == M.POSITION_JOINTS
    assert (q["j_arm1_4"], q["j_arm2_2"], q["hip_pitch_3"], q["ankle_pitch_4"]) == (
        -2.23604, -0.320865, 1.25409, -0.301667)  # §3


def test_unknown_names_are_rejected_with_the_valid_options():
    with pytest.raises(M.UnknownNameError, match="valid arms: left, right"):
        M.ArmKinematics("middle")
    assert issubclass(M.UnknownNameError, LocomanError) and issubclass(M.UnknownNameError, ValueError)
    with pytest.raises(M.UnknownNameError, match=r"unknown joint 'j_arm1_7'.*j_arm1_6.*j_wheel_4"):
        M.joint_limits(["j_arm1_1", "j_arm1_7"])
    with pytest.raises(InvalidParameter, match="base_x"):  # base joints have no joint limits
        M.joint_limits(["base_x"])
    with pytest.raises(InvalidParameter, match=r"torso_yaw 3.0 rad is outside its limits \[-2.618, 2.618\]"):
        M.ArmKinematics("left", torso_yaw=3.0)


# ------------------------------------------------------------------------------------------------------------
# pinocchio and MuJoCo read the same model


def test_pinocchio_fk_and_jacobians_match_mujoco(mj_robot, pin_robot):
    m, pm = mj_robot, pin_robot
    d, pd = mj_home(m), pm.createData()
    rng = np.random.default_rng(RNG_SEED)
    sites = [*M.EE_SITE.values(), *M.BALL_SITE.values()]
    cols = {s: [dadr(m, n) for n in M.TORSO_JOINTS + M.ARM_JOINTS[a]]
            for a in M.ARMS for s in (M.EE_SITE[a], M.BALL_SITE[a])}
    jacp = np.zeros((3, m.nv))
    for _ in range(120):
        random_upper_body(m, rng, d)
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        q = pin_q_from_mj(pm, m, d.qpos)
        pin.computeJointJacobians(pm, pd, q)
        pin.updateFramePlacements(pm, pd)
        for s in sites:
            fid = pm.getFrameId(s)
            np.testing.assert_allclose(pd.oMf[fid].translation, d.site(s).xpos, atol=1e-9, rtol=0)
            mujoco.mj_jacSite(m, d, jacp, None, m.site(s).id)
            Jp = pin.getFrameJacobian(pm, pd, fid, pin.LOCAL_WORLD_ALIGNED)[:3]
            pin_cols = [pm.joints[pm.getJointId(n)].idx_v for n in M.TORSO_JOINTS + M.ARM_JOINTS[
                "left" if s in ("ee_left", "arm1_8") else "right"]]
            np.testing.assert_allclose(Jp[:, pin_cols], jacp[:, cols[s]], atol=1e-9, rtol=0)


def test_pinocchio_inertias_match_mujoco(mj_robot, pin_robot):
    """Same masses, CoM and joint-space mass matrix: pinocchio parsed every inertial as MuJoCo did."""
    m, pm = mj_robot, pin_robot
    d, pd = mj_home(m), pm.createData()
    rng = np.random.default_rng(RNG_SEED + 1)
    perm = [0, 1, 2, 3] + [pm.joints[pm.getJointId(m.joint(j).name)].idx_v for j in range(4, m.njnt)]
    Mm = np.zeros((m.nv, m.nv))
    assert pin.computeTotalMass(pm) == pytest.approx(m.body_subtreemass[1], abs=1e-12)
    for _ in range(10):
        random_upper_body(m, rng, d)
        for n in M.LEG_JOINTS:
            d.qpos[qadr(m, n)] = rng.uniform(*m.joint(n).range)
        mujoco.mj_forward(m, d)
        mujoco.mj_fullM(m, d, Mm)
        q = pin_q_from_mj(pm, m, d.qpos)
        Mp = pin.crba(pm, pd, q)
        Mp = np.triu(Mp) + np.triu(Mp, 1).T
        np.testing.assert_allclose(Mp[np.ix_(perm, perm)], Mm, atol=1e-9, rtol=0)
        np.testing.assert_allclose(pin.centerOfMass(pm, pd, q), d.subtree_com[1], atol=1e-12, rtol=0)


# ------------------------------------------------------------------------------------------------------------
# ArmKinematics


@pytest.mark.parametrize("arm", M.ARMS)
def test_arm_kinematics_matches_finite_differences_and_mujoco(arm, mj_robot):
    m = mj_robot
    d = mj_home(m)
    rng = np.random.default_rng(RNG_SEED + 2)
    torso_id, site_id = m.body(M.REFERENCE_BODY).id, m.site(M.EE_SITE[arm]).id
    cols = [dadr(m, n) for n in M.ARM_JOINTS[arm]]
    jacp = np.zeros((3, m.nv))
    for torso_yaw in (0.0, rng.uniform(-2.5, 2.5)):
        ak = M.ArmKinematics(arm, torso_yaw=torso_yaw)
        assert ak.joint_names == M.ARM_JOINTS[arm] and ak.lower.shape == ak.vmax.shape == (6,)
        d.qpos[qadr(m, "torso_yaw")] = torso_yaw
        for _ in range(30):
            q = rng.uniform(ak.lower, ak.upper)
            p, J = ak.jacobian(q)
            assert p.shape == (3,) and J.shape == (3, 6)
            # Finite differences of its own FK (central, h = 1e-6 rad).
            h = 1e-6
            J_fd = np.column_stack([(ak.jacobian(q + h * e)[0] - ak.jacobian(q - h * e)[0]) / (2 * h)
                                    for e in np.eye(6)])
            np.testing.assert_allclose(J, J_fd, atol=1e-8, rtol=0)
            # MuJoCo, rotated into torso_2.
            for n, v in zip(M.ARM_JOINTS[arm], q, strict=True):
                d.qpos[qadr(m, n)] = v
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            mujoco.mj_jacSite(m, d, jacp, None, site_id)
            R = d.xmat[torso_id].reshape(3, 3)
            np.testing.assert_allclose(p, R.T @ (d.site_xpos[site_id] - d.xpos[torso_id]), atol=1e-9, rtol=0)
            np.testing.assert_allclose(J, R.T @ jacp[:, cols], atol=1e-9, rtol=0)
        # torso_2 in the pelvis frame (base at the origin): the torso yaw about the torso axis (§2).
        np.testing.assert_allclose(ak.p_pelvis_torso, [0.2, 0.0, 0.256], atol=1e-12)
        c, s = np.cos(torso_yaw), np.sin(torso_yaw)
        np.testing.assert_allclose(ak.R_pelvis_torso, [[c, -s, 0], [s, c, 0], [0, 0, 1]], atol=1e-12)


def test_arm_kinematics_returns_fresh_arrays():
    ak = M.ArmKinematics("left")
    q = np.array([M.home_q()[n] for n in ak.joint_names])
    p1, J1 = ak.jacobian(q)
    p1c, J1c = p1.copy(), J1.copy()
    ak.jacobian(q + 0.3)
    np.testing.assert_array_equal(p1, p1c)
    np.testing.assert_array_equal(J1, J1c)


# ------------------------------------------------------------------------------------------------------------
# Home pose (§3 FK sanity values)


def test_home_pose_matches_the_facts(mj_robot):
    m = mj_robot
    d = mj_home(m)
    pelvis = d.body("pelvis").xpos
    assert pelvis[2] == pytest.approx(0.8108, abs=2e-3)  # pelvis height above the floor
    assert M.home_pelvis_height() == pelvis[2]
    for i, s in enumerate(M.CONTACT_SITES):
        sx, sy = (1 if i < 2 else -1), (1 if i % 2 == 0 else -1)  # 1 FL, 2 FR, 3 HL, 4 HR
        np.testing.assert_allclose(d.site(s).xpos - pelvis, [sx * 0.3494, sy * 0.3498, -0.8108], atol=2e-3)
        assert d.site(s).xpos[2] == pytest.approx(0.0, abs=1e-9)  # on the floor
    np.testing.assert_allclose(d.body("torso_2").xpos - pelvis, [0.2, 0, 0.256], atol=1e-12)
    np.testing.assert_allclose(d.site("arm1_8").xpos - pelvis, [0.5058, 0.2118, 0.2443], atol=2e-3)
    np.testing.assert_allclose(d.site("ee_left").xpos - pelvis, [0.5338, 0.1781, 0.2988], atol=2e-3)
    np.testing.assert_allclose(d.site("ee_right").xpos - pelvis, [0.5338, -0.1781, 0.2988], atol=2e-3)
    for arm in M.ARMS:
        ak = M.ArmKinematics(arm)
        _, J = ak.jacobian(np.array([M.home_q()[n] for n in ak.joint_names]))
        np.testing.assert_allclose(vtr(J), [0.2435, 0.2685, 0.3795], atol=0.01)  # [m/rad]


# ------------------------------------------------------------------------------------------------------------
# Simulation


def arm_ff_dofs(m) -> np.ndarray:
    return np.array([dadr(m, n) for n in M.TORSO_JOINTS + M.ARM_JOINTS["left"] + M.ARM_JOINTS["right"]])


def assert_no_warnings(d) -> None:
    counts = {mujoco.mjtWarning(i).name: d.warning[i].number for i in range(len(d.warning))}
    assert not any(counts.values()), counts


@pytest.mark.parametrize("leg_ff", [False, True], ids=["arm_ff", "arm_and_leg_ff"])
@pytest.mark.parametrize("scene", SCENES, ids=lambda p: str(p.relative_to(MODELS_DIR)))
def test_scene_holds_home_for_10s(scene, leg_ff):
    """From `home` with ctrl = home and the arm/torso gravity feedforward, 10 s: no warning, no NaN, the
    pelvis stays within 1 cm of its start height (4 mm sag on the facts' leg gains alone; with the static
    leg-load feedforward the pelvis only settles into the soft floor contact, < 1.5 mm)."""
    m = mujoco.MjModel.from_xml_path(str(scene))
    d = mj_home(m)
    np.testing.assert_array_equal(d.ctrl, m.key("home").ctrl)
    ff_dofs, legs = arm_ff_dofs(m), M.LegLoadFeedforward(m)
    z0, zmin, zmax = pelvis_z(m, d), np.inf, -np.inf
    for _ in range(round(10.0 / m.opt.timestep)):
        d.qfrc_applied[ff_dofs] = M.gravity_feedforward(m, d, ff_dofs)
        if leg_ff:
            d.qfrc_applied[legs.dof_ids] = legs(d)
        mujoco.mj_step(m, d)
        z = pelvis_z(m, d)
        zmin, zmax = min(zmin, z), max(zmax, z)
    assert_no_warnings(d)
    assert np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))
    assert max(z0 - zmin, zmax - z0) < (1.5e-3 if leg_ff else 1e-2)


def solve_ball_ik(m, d, arm: str, goal: np.ndarray) -> np.ndarray:
    """Damped least squares on one arm: ball centre (arm*_8 site) to goal (world). Returns the arm qpos."""
    dofs = [dadr(m, n) for n in M.ARM_JOINTS[arm]]
    adr = [qadr(m, n) for n in M.ARM_JOINTS[arm]]
    lo, hi, _ = M.joint_limits(M.ARM_JOINTS[arm])
    sid, jacp = m.site(M.BALL_SITE[arm]).id, np.zeros((3, m.nv))
    for _ in range(100):
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        e = goal - d.site_xpos[sid]
        if np.linalg.norm(e) < 1e-7:
            return d.qpos[adr].copy()
        mujoco.mj_jacSite(m, d, jacp, None, sid)
        J = jacp[:, dofs]
        d.qpos[adr] = np.clip(d.qpos[adr] + J.T @ np.linalg.solve(J @ J.T + 1e-4 * np.eye(3), e), lo, hi)
    raise AssertionError(f"IK did not reach {goal} (|e| = {np.linalg.norm(e):.1e})")


def run(m, d, seconds: float, legs: M.LegLoadFeedforward | None = None) -> None:
    ff_dofs = arm_ff_dofs(m)
    for _ in range(round(seconds / m.opt.timestep)):
        d.qfrc_applied[ff_dofs] = M.gravity_feedforward(m, d, ff_dofs)
        if legs is not None:
            d.qfrc_applied[legs.dof_ids] = legs(d)
        mujoco.mj_step(m, d)


def set_arm_ctrl(m, d, arm: str, q: np.ndarray) -> None:
    for n, v in zip(M.ARM_JOINTS[arm], q, strict=True):
        d.ctrl[m.actuator(n).id] = v


@pytest.mark.parametrize("button", [1, 2, 3])
def test_button_fires_when_the_left_ball_presses_it(button):
    """With the base on the floor, the left ball reaches each button (after driving the base) and presses
    it: its touch sensor reads > 0 and the other two read 0; away from it every sensor reads 0."""
    m = M.load_mujoco(scene=True)
    d = mj_home(m)
    sensors = [m.sensor(f"button_{k}").adr[0] for k in (1, 2, 3)]
    assert not np.any(d.sensordata[sensors])  # at home: far from the wall
    body = m.body(f"button_{button}")
    face_x = body.pos[0] - m.geom(f"button_{button}").size[0]
    reach = 0.60  # [m] ball centre ahead of the pelvis: the base has to move
    for press in (-0.02, 0.005):  # ball surface 2 cm before the face, then 5 mm into it
        d = mj_home(m)
        goal = np.array([face_x - BALL_RADIUS + press, body.pos[1], body.pos[2]])
        d.qpos[qadr(m, "base_x")], d.qpos[qadr(m, "base_y")] = goal[0] - reach, goal[1] - 0.21
        set_arm_ctrl(m, d, "left", solve_ball_ik(m, d, "left", goal))
        mujoco.mj_forward(m, d)
        run(m, d, 0.3)
        readings = d.sensordata[sensors]  # [N]
        assert (readings[button - 1] > 1.0) if press > 0 else readings[button - 1] == 0.0, readings
        assert not np.any(np.delete(readings, button - 1)), readings
        assert_no_warnings(d)


def test_box_can_be_squeezed_and_lifted_by_squatting_up():
    """The scene's box task is feasible: drive to the table, squat 9 cm, squeeze the box between the balls,
    stand up; the box leaves the table with the hands."""
    m = M.load_mujoco(scene=True)
    d = mj_home(m)
    legs = M.LegLoadFeedforward(m)
    dz = -0.09
    d.qpos[qadr(m, "base_x")], d.qpos[qadr(m, "base_y")] = 0.43, -2.6
    d.qpos[qadr(m, "base_z")] = M.home_pelvis_height() + dz
    for n, v in M.leg_targets_for_height(dz).items():
        d.qpos[qadr(m, n)] = d.ctrl[m.actuator(n).id] = v
    box = m.body("box")
    half_y = m.geom("box").size[1]

    def hands(gap: float) -> None:
        """Arm targets: ball surfaces `gap` [m] outside the box sides, 6 cm above the box centre."""
        q0 = d.qpos.copy()
        for arm, s in (("left", 1), ("right", -1)):
            goal = box.pos + [0.0, s * (half_y + BALL_RADIUS + gap), 0.06]
            set_arm_ctrl(m, d, arm, solve_ball_ik(m, d, arm, goal))
        d.qpos[:] = q0
        mujoco.mj_forward(m, d)

    def touching(body_a: set[int], body_b: set[int]) -> bool:
        b1, b2 = m.geom_bodyid[d.contact.geom1], m.geom_bodyid[d.contact.geom2]
        return bool(np.any((np.isin(b1, list(body_a)) & np.isin(b2, list(body_b)))
                           | (np.isin(b2, list(body_a)) & np.isin(b1, list(body_b)))))

    robot = {b for b in range(m.nbody) if m.body_rootid[b] == m.body("pelvis").id}
    table = {m.body("table").id}
    arms = [qadr(m, n) for n in M.ARM_JOINTS["left"] + M.ARM_JOINTS["right"]]
    hands(0.01)
    d.qpos[arms] = d.ctrl[[m.actuator(n).id for n in M.ARM_JOINTS["left"] + M.ARM_JOINTS["right"]]]
    run(m, d, 0.5, legs)
    z_box0 = d.xpos[box.id][2]
    assert not touching(robot, table), "the arms must stay off the table"
    assert not touching(robot, {box.id})
    hands(-0.015)  # squeeze: targets 1.5 cm inside the box sides
    run(m, d, 0.5, legs)
    for k in range(1, 1001):  # stand up in 1 s
        for n, v in M.leg_targets_for_height(dz * (1 - k / 1000)).items():
            d.ctrl[m.actuator(n).id] = v
        run(m, d, 0.001, legs)
    run(m, d, 0.5, legs)
    assert_no_warnings(d)
    assert d.xpos[box.id][2] - z_box0 > 0.05  # lifted 5+ cm (pelvis rose 9 cm; arms are compliant)
    assert not touching({box.id}, table) and touching({box.id}, robot)


# ------------------------------------------------------------------------------------------------------------
# Squatting


@pytest.fixture(scope="module")
def squat_fk():
    m = M.load_mujoco(scene=False)
    d = mj_home(m)
    c0 = np.array([d.site(s).xpos - d.body("pelvis").xpos for s in M.CONTACT_SITES])  # (4, 3)

    def contacts(dz: float) -> np.ndarray:
        for n, v in M.leg_targets_for_height(dz).items():
            d.qpos[qadr(m, n)] = v
        mujoco.mj_kinematics(m, d)
        return np.array([d.site(s).xpos - d.body("pelvis").xpos for s in M.CONTACT_SITES]) - c0

    return contacts


@settings(max_examples=60, deadline=None)
@given(dz=st.floats(*M.SQUAT_DZ_RANGE))
def test_leg_targets_move_the_pelvis_by_dz_with_wheels_in_place(squat_fk, dz):
    delta = squat_fk(dz)  # contact displacement in the pelvis frame: (0, 0, -dz)
    np.testing.assert_allclose(delta[:, 2], -dz, atol=1e-3)
    np.testing.assert_allclose(delta[:, :2], 0.0, atol=2e-3)


def test_leg_targets_are_home_at_zero_clamped_outside_and_within_limits():
    home = M.home_q()
    t0 = M.leg_targets_for_height(0.0)
    assert tuple(t0) == M.LEG_JOINTS
    np.testing.assert_allclose([t0[n] for n in M.LEG_JOINTS], [home[n] for n in M.LEG_JOINTS], atol=1e-12)
    lo_dz, hi_dz = M.SQUAT_DZ_RANGE
    assert M.leg_targets_for_height(lo_dz - 1.0) == M.leg_targets_for_height(lo_dz)
    assert M.leg_targets_for_height(hi_dz + 1.0) == M.leg_targets_for_height(hi_dz)
    lo, hi, _ = M.joint_limits(M.LEG_JOINTS)
    for dz in np.linspace(lo_dz, hi_dz, 25):
        q = np.array(list(M.leg_targets_for_height(dz).values()))
        assert np.all(q > lo) and np.all(q < hi)
