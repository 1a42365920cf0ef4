"""The wheels base in MuJoCo: the model's leg geometry for `locomotion`, its targets written to the servos, and
the free-floating pelvis measured (sim.base = "wheels"; robot_models/centauro/centauro_wheels.xml)."""

from __future__ import annotations

import math

import mujoco
import numpy as np

from locoman.core import model as rm

from .locomotion import LegGeometry, Locomotion, heading_correction

FREE_JOINT = "reference"  # the pelvis free joint of centauro_wheels.xml (the upstream MJCF's name)
PITCH_KINDS = ("hip_pitch", "knee_pitch", "ankle_pitch")
HOLD_WZ = 1e-3  # [rad/s] below this commanded yaw rate the heading is held


def leg_geometry(m: mujoco.MjModel) -> LegGeometry:
    """The four wheel-legs of model m at its `home` keyframe, in the pelvis frame (see LegGeometry)."""
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("home").id)
    mujoco.mj_kinematics(m, d)
    pel = m.body("pelvis").id
    R, p = d.xmat[pel].reshape(3, 3), d.xpos[pel].copy()

    def anchor(j: str) -> np.ndarray:
        return R.T @ (d.xanchor[m.joint(j).id] - p)

    def axis(j: str) -> np.ndarray:
        return R.T @ d.xaxis[m.joint(j).id]

    def q(j: str) -> float:
        return float(d.qpos[m.joint(j).qposadr[0]])

    legs = rm.LEGS
    contact = np.array([R.T @ (d.site_xpos[m.site(s).id] - p) for s in rm.CONTACT_SITES])
    pitch_axis = np.array([axis(f"hip_pitch_{i}") for i in legs])
    assert np.allclose(pitch_axis[:, 2], 0.0, atol=1e-9), "hip-pitch axes must be horizontal at home"
    pitch_dir = np.array([[round(float(axis(f"{k}_{i}") @ pitch_axis[n])) for k in PITCH_KINDS]
                          for n, i in enumerate(legs)], dtype=float)
    yaw_axis = np.array([axis(f"ankle_yaw_{i}") for i in legs])
    assert np.allclose(np.abs(yaw_axis[:, 2]), 1.0, atol=1e-9), "ankle-yaw axes must be vertical at home"
    wheel_axis = np.array([axis(f"j_wheel_{i}") for i in legs])
    # rolling without slip: v_centre = rate * r * (axis x e_z); at home the heading is pelvis x
    roll = np.cross(wheel_axis, [0.0, 0.0, 1.0])
    assert np.allclose(np.abs(roll[:, 0]), 1.0, atol=1e-9), "wheels must head along pelvis x at home"
    lo, hi, _ = rm.joint_limits([f"ankle_yaw_{i}" for i in legs])
    radius = float(m.geom_size[[g for g in range(m.ngeom) if m.geom_bodyid[g] == m.body("wheel_1").id
                                and m.geom_type[g] == mujoco.mjtGeom.mjGEOM_SPHERE][0], 0])
    return LegGeometry(
        contact=contact, radius=radius,
        yaw_home=np.array([q(f"ankle_yaw_{i}") for i in legs]), yaw_dir=np.round(yaw_axis[:, 2]),
        yaw_lo=lo, yaw_hi=hi, roll_dir=np.round(roll[:, 0]),
        pitch_axis=pitch_axis, pitch_dir=pitch_dir,
        pitch_home=np.array([[q(f"{k}_{i}") for k in PITCH_KINDS] for i in legs]),
        hip=np.array([anchor(f"hip_pitch_{i}") for i in legs]),
        knee=np.array([anchor(f"knee_pitch_{i}") for i in legs]),
        ankle=np.array([anchor(f"ankle_pitch_{i}") for i in legs]))


class WheelsBase:
    """Drives the wheels model: `apply` writes one tick's locomotion targets into d.ctrl; `pelvis` measures."""

    def __init__(self, m: mujoco.MjModel, d: mujoco.MjData) -> None:
        self.m, self.d = m, d
        self.geometry = leg_geometry(m)
        self.loco = Locomotion(self.geometry)
        act = lambda j: m.actuator(j).id  # noqa: E731
        self.yaw_act = np.array([act(f"ankle_yaw_{i}") for i in rm.LEGS])
        self.pitch_act = np.array([[act(f"{k}_{i}") for k in PITCH_KINDS] for i in rm.LEGS])
        self.wheel_act = np.array([act(j) for j in rm.WHEEL_JOINTS])
        j = m.joint(FREE_JOINT)
        self.qadr, self.vadr = int(j.qposadr[0]), int(j.dofadr[0])
        self.targets = None
        self.yaw_ref = self.yaw()  # [rad] the heading held while no yaw rate is commanded

    def apply(self, v: np.ndarray, wz: float, dz: float, dt: float) -> None:
        """One tick: pelvis twist v (2+,) [m/s], wz [rad/s] (pelvis frame), height offset dz [m], tick dt [s].
        Heading hold: while no yaw rate is commanded (|wz| < HOLD_WZ), the yaw rate gets a correction toward
        the heading the robot had when the last turn ended; while one is, that heading follows the robot."""
        yaw = self.yaw()
        if abs(wz) >= HOLD_WZ:
            self.yaw_ref = yaw
        t = self.targets = self.loco.step(v, wz + heading_correction(self.yaw_ref, yaw), dz, dt)
        d = self.d
        d.ctrl[self.yaw_act] = t.ankle_yaw
        d.ctrl[self.pitch_act] = t.pitch
        d.ctrl[self.wheel_act] = t.wheel_rate

    def pelvis(self) -> tuple[list[float], list[float], list[float], list[float]]:
        """Measured pelvis pose and twist, world: position [m], quaternion wxyz, linear velocity [m/s],
        angular velocity [rad/s] (MuJoCo's free-joint qvel holds the angular velocity in the body frame)."""
        d, a, b = self.d, self.qadr, self.vadr
        quat = d.qpos[a + 3:a + 7]
        w = np.zeros(3)
        mujoco.mju_rotVecQuat(w, d.qvel[b + 3:b + 6], quat)
        return d.qpos[a:a + 3].tolist(), quat.tolist(), d.qvel[b:b + 3].tolist(), w.tolist()

    def yaw(self) -> float:
        """Pelvis yaw [rad] (heading of its x axis in the world plane)."""
        w, x, y, z = self.d.qpos[self.qadr + 3:self.qadr + 7].tolist()
        return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
