#!/usr/bin/env python3
"""Write `centauro.xml` (MJCF, robot only) from the public CENTAURO model facts.

Every number below is transcribed from the public CENTAURO description (ADVRHumanoids/iit-centauro-ros-pkg,
`centauro_urdf` / `centauro_srdf` / `centauro_mujoco`, branches devel / ros2 after commit 8d65285 of 2022-10-25:
6-DoF arms, big wheels r = 0.124 m; we use the ball hand on both arms) and the CartesI/O configurations
(ADVRHumanoids/CartesianInterface, ADVRHumanoids/centauro_cartesio). The "facts §N" marks below name the
sources in README.md's Provenance table, which says where each table comes from, at which version, and what
was derived. No upstream file is copied.

    python robot_models/centauro/generate.py          # rewrite centauro.xml
    python robot_models/centauro/generate.py --check  # exit 1 if centauro.xml is stale

tests/test_model.py fails if the committed centauro.xml differs from `build_xml()`.

Frames: URDF joint origin (xyz, rpy) -> MJCF child body pos/quat (quat wxyz, computed here from the URDF
fixed-axis roll-pitch-yaw, R = Rz(yaw) Ry(pitch) Rx(roll)); joint axes are in the child frame (same as URDF).
"""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import NamedTuple

import numpy as np

OUT = Path(__file__).with_name("centauro.xml")  # ideal base (planar slides), the kinematics' model
OUT_WHEELS = Path(__file__).with_name("centauro_wheels.xml")  # free-floating pelvis on driven wheels
SCENE = Path(__file__).with_name("scene.xml")  # hand-written scene, includes centauro.xml
SCENE_WHEELS = Path(__file__).with_name("scene_wheels.xml")  # generated: scene.xml including centauro_wheels.xml
BASES = ("ideal", "wheels")

PI = math.pi
# The facts table prints the xacro's exact angles rounded: 1.5708 = pi/2, 3.14159 = pi,
# 0.174533 = 10 deg = pi/18, 0.523599 = 30 deg = pi/6. We use the exact values.
R90, R180, D10, D30 = PI / 2, PI, PI / 18, PI / 6


class Joint(NamedTuple):
    name: str
    kind: str  # "hinge" | "fixed"
    parent: str
    child: str
    xyz: tuple[float, float, float]  # [m] child origin in parent frame
    rpy: tuple[float, float, float]  # [rad] URDF fixed-axis roll, pitch, yaw
    axis: tuple[float, float, float] | None = None  # in child frame
    range: tuple[float, float] | None = None  # [rad]; None: continuous (wheels) or fixed


def _arm(n: int, s: int, lim: list[tuple[float, float]]) -> list[Joint]:
    """Arm n (1 left, 2 right); s = +1 / -1 is the y sign of the per-joint table."""
    a = f"arm{n}_"
    return [
        Joint(f"j_{a}1", "hinge", "torso_2", f"{a}1", (0.0457475, s * 0.169137, 0.116626),
              (s * D10, 0, -s * D30), (0, 1, 0), lim[0]),
        Joint(f"j_{a}2", "hinge", f"{a}1", f"{a}2", (-0.09015, s * 0.062, 0), (-s * D10, 0, 0),
              (1, 0, 0), lim[1]),
        Joint(f"j_{a}3", "hinge", f"{a}2", f"{a}3", (0.09015, 0, -0.21815), (0, 0, 0), (0, 0, 1), lim[2]),
        Joint(f"j_{a}4", "hinge", f"{a}3", f"{a}4", (0.045, s * 0.05515, -0.074), (0, 0, 0),
              (0, 1, 0), lim[3]),
        Joint(f"j_{a}5", "hinge", f"{a}4", f"{a}5", (-0.015, -s * 0.05515, -0.095), (0, 0, 0),
              (0, 0, 1), lim[4]),
        Joint(f"j_{a}6", "hinge", f"{a}5", f"{a}6", (0, s * 0.049, -0.156), (0, 0, 0), (0, 1, 0), lim[5]),
        Joint(f"j_{a}8", "fixed", f"{a}6", f"ball{n}", (0, -s * 0.05, -0.105), (0, 0, 0)),
    ]


def _leg(i: int, hip_x: float, s: int, pitch_axis: float, lim: list[tuple[float, float]]) -> list[Joint]:
    """Leg i; s = +1 left (1, 3), -1 right (2, 4); pitch_axis = z sign of hip/knee/ankle pitch axes."""
    p = pitch_axis
    return [
        Joint(f"hip_yaw_{i}", "hinge", "pelvis", f"hip1_{i}", (hip_x, s * 0.125, -0.0566), (0, 0, 0),
              (0, 0, -1), lim[0]),
        Joint(f"hip_pitch_{i}", "hinge", f"hip1_{i}", f"hip2_{i}", (0, s * 0.1146, -0.0625), (R90, 0, 0),
              (0, 0, p), lim[1]),
        Joint(f"knee_pitch_{i}", "hinge", f"hip2_{i}", f"knee_{i}", (0, -0.3, s * 0.1182), (R180, 0, 0),
              (0, 0, p), lim[2]),
        Joint(f"ankle_pitch_{i}", "hinge", f"knee_{i}", f"ankle1_{i}", (0, 0.2, s * 0.10015), (R180, 0, 0),
              (0, 0, p), lim[3]),
        Joint(f"ankle_yaw_{i}", "hinge", f"ankle1_{i}", f"ankle2_{i}", (0, -0.139, -s * 0.00085),
              (-R90, 0, 0), (0, 0, -1), lim[4]),
        Joint(f"j_wheel_{i}", "hinge", f"ankle2_{i}", f"wheel_{i}", (0, 0, -0.14435), (R90, 0, 0),
              (0, 0, -s)),
    ]


# Per-joint table (facts §2). Limits per joint [rad]; the right side rows are the table's own numbers.
JOINTS: list[Joint] = [
    Joint("torso_yaw", "hinge", "pelvis", "torso_2", (0.2, 0, 0.256), (0, 0, 0), (0, 0, 1), (-2.618, 2.618)),
    *_arm(1, +1, [(-3.312, 1.615), (0.02, 3.431), (-2.552, 2.566), (-2.465, 0.28), (-2.569, 2.562),
                  (-1.529, 1.509)]),
    *_arm(2, -1, [(-3.3458, 1.6012), (-3.4258, -0.0138), (-2.5614, 2.5606), (-2.4794, 0.2886),
                  (-2.5394, 2.5546), (-1.5154, 1.5156)]),
    Joint("neck_base", "fixed", "torso_2", "neck_1", (0.0030637, 0.00616072, 0.158), (0, 0, 0)),
    # velodyne_joint and d435_head_joint are revolute upstream (+-1.1 rad); fixed at 0 here (home value).
    Joint("velodyne_joint", "fixed", "neck_1", "velodyne_motor", (0.0822724, 0, 0.242), (0, 0, 0)),
    Joint("d435_head_joint", "fixed", "neck_1", "d435_head_motor", (0.06, 0, 0.1375), (0, 0, 0)),
    *_leg(1, 0.25, +1, -1, [(-2.03, 2.51), (-2.0226, 2.02748), (-2.4056, 2.3994), (-2.4056, 2.3184),
                            (-2.5626, 2.5384)]),
    *_leg(2, 0.25, -1, +1, [(-2.51, 2.03), (-2.0156, 2.0354), (-2.4006, 2.4034), (-2.3266, 2.3914),
                            (-2.5546, 2.5484)]),
    *_leg(3, -0.25, +1, -1, [(-2.51, 2.03), (-2.0126, 2.0384), (-2.4056, 2.4064), (-2.4696, 2.4464),
                             (-2.5606, 2.5454)]),
    *_leg(4, -0.25, -1, +1, [(-2.03, 2.51), (-2.0326, 2.0524), (-2.4176, 2.3884), (-2.3426, 2.3934),
                             (-2.6046, 2.5514)]),
]

# Link inertials (facts §2.1): mass [kg], CoM [m], (Ixx, Iyy, Izz, Ixy, Ixz, Iyz) [kg m^2] in the link frame.
Inertial = tuple[float, tuple[float, float, float], tuple[float, float, float, float, float, float]]
INERTIALS: dict[str, Inertial] = {
    "pelvis": (26.5845, (-0.00163202, 0.0026534, 0.0791674),
               (0.391955, 1.00007, 1.068, 0.0247813, 0.0171086, 0.00526271)),
    "torso_2": (12.5537, (-0.0194978, 0.00453178, 0.137683),
                (0.0636434, 0.0268023, 0.0474301, 8.939e-05, -0.00086873, -4.657e-05)),
    "arm1_1": (1.96287, (-0.00744572, 0.034108, 0.000109781),
               (0.00535477, 0.00339233, 0.00689214, 0.000364289, 1.50896e-05, 5.56923e-05)),
    "arm1_2": (1.85958, (0.0581423, 5.74508e-05, -0.0774777),
               (0.0137766, 0.0156775, 0.00463177, 3.77887e-05, 0.00376902, -9.48935e-06)),
    "arm1_3": (1.66781, (0.0146252, 0.000817267, -0.0283335),
               (0.00644804, 0.00733721, 0.00367384, -0.000156391, 0.00122054, 8.99415e-05)),
    "arm1_4": (1.31573, (-0.00768331, -0.0403022, -0.0434928),
               (0.00433039, 0.00385399, 0.00175947, -0.000117374, -0.000419232, -0.00079573)),
    "arm1_5": (1.49085, (-0.000110796, 0.0115908, -0.0781603),
               (0.00856921, 0.00774542, 0.00274419, 1.78563e-05, 1.93794e-05, -0.000328601)),
    "arm1_6": (1.12636, (-4.65024e-06, -0.0380141, -0.0699269),
               (0.00518718, 0.00480378, 0.00127714, 2.72444e-05, 2.28335e-06, -0.000721657)),
    "ball1": (1.27, (-1.00725e-05, 3.75907e-05, 0.0197723),
              (0.00230611, 0.00230532, 0.00306756, 2.91818e-07, -2.12467e-07, 7.9291e-07)),
    "neck_1": (0.338787, (0, 0, 0),
               (0.000371857, 0.000188688, 0.000502344, -9.42983e-05, -2.80644e-05, -1.54534e-05)),
    "hip1_1": (2.33492, (0.000359586, 0.0333388, -0.0591903),
               (0.00684054, 0.00262618, 0.00669334, 1.85726e-05, -4.8326e-05, 0.000156427)),
    "hip2_1": (3.45721, (-4.6286e-06, -0.221402, 0.0331668),
               (0.0504699, 0.0081816, 0.0482138, -7.78494e-06, -9.22058e-06, 0.00597968)),
    "knee_1": (2.11993, (0.000120634, 0.146207, 0.0297407),
               (0.0184264, 0.00476856, 0.0177937, 2.82266e-05, -2.92043e-05, -0.00264077)),
    "ankle1_1": (1.40234, (0.000123601, -0.0627471, -0.00490685),
                 (0.00499288, 0.00176215, 0.00487063, 5.76236e-06, 1.96064e-05, 0.000453151)),
    "ankle2_1": (2.44093, (0.000185123, 0.00173694, -0.0913407),
                 (0.0177115, 0.0142635, 0.00807476, 1.07131e-05, -2.20947e-05, 0.000334267)),
    "wheel_1": (1.85694, (0, 0, 0.000154038), (0.00863736, 0.00863736, 0.0163766, 0, 0, 0)),
}
# Head + sensors weigh 3.05 kg in total (facts §2.2); neck_1, velodyne_motor and d435_head_motor are
# 0.338787 kg each, the rest (velodyne puck, camera, mounts; no per-link numbers given) is shared equally by
# the two sensor bodies, lumped at their origins with the d435_head_motor inertia scaled by mass (an estimate,
# README).
HEAD_TOTAL = 3.05  # [kg]
_sensor_mass = 0.338787 + (HEAD_TOTAL - 3 * 0.338787) / 2
_k = _sensor_mass / 0.338787
for _b in ("velodyne_motor", "d435_head_motor"):
    INERTIALS[_b] = (_sensor_mass, (0, 0, 0), tuple(_k * v for v in INERTIALS["neck_1"][2]))

# Right-side links take the left representative's inertial, mirrored through the pelvis x-z plane (the mirror
# map in link coordinates is computed from the zero-configuration frames below); legs 3/4 have the same link
# frames as legs 1/2 (identical rows apart from the hip x), so leg 3 copies leg 1 and leg 4 mirrors leg 1.
SOURCE: dict[str, str] = {
    **{f"arm2_{k}": f"arm1_{k}" for k in range(1, 7)},
    "ball2": "ball1",
    **{f"{link}_{i}": f"{link}_1" for link in ("hip1", "hip2", "knee", "ankle1", "ankle2", "wheel")
       for i in (2, 3, 4)},
}
MIRRORED_LEGS = (2, 4)

# Home (facts §3, SRDF group_state "home") [rad].
HOME: dict[str, float] = {
    "torso_yaw": 0.0,
    "j_arm1_1": 0.520149, "j_arm1_2": 0.320865, "j_arm1_3": 0.274669,
    "j_arm1_4": -2.23604, "j_arm1_5": 0.0500815, "j_arm1_6": -0.781461,
    "j_arm2_1": 0.520149, "j_arm2_2": -0.320865, "j_arm2_3": -0.274669,
    "j_arm2_4": -2.23604, "j_arm2_5": -0.0500815, "j_arm2_6": -0.781461,
}
for _i, (_hy, _hp, _kp, _ap, _ay) in enumerate([
    (-0.746874, -1.25409, -1.55576, -0.301666, 0.746874),
    (0.746874, 1.25409, 1.55576, 0.301666, -0.746874),
    (0.746874, 1.25409, 1.55576, 0.301667, -0.746874),
    (-0.746874, -1.25409, -1.55576, -0.301667, 0.746874),
], start=1):
    HOME.update({f"hip_yaw_{_i}": _hy, f"hip_pitch_{_i}": _hp, f"knee_pitch_{_i}": _kp,
                 f"ankle_pitch_{_i}": _ap, f"ankle_yaw_{_i}": _ay, f"j_wheel_{_i}": 0.0})

# Sites: (name, body, pos [m]). Facts §2.4 (EE frames), §2.2 (imu), kinematics notes (contact frames).
SITES: list[tuple[str, str, tuple[float, float, float]]] = [
    ("imu_link", "pelvis", (0.248316, 0, 0.015)),
    ("arm1_8", "ball1", (0, 0, 0)), ("ee_left", "ball1", (0, 0, -0.07)),
    ("arm2_8", "ball2", (0, 0, 0)), ("ee_right", "ball2", (0, 0, -0.07)),
    *[(f"contact_{i}", f"ankle2_{i}", (0, 0, -0.26835)) for i in range(1, 5)],
]

WHEEL_RADIUS = 0.124  # [m] Wheel23_radius (big wheels)

# Collision capsules (facts §2.3): link -> (r, L) [m], L = cylinder length. Placement (derived, README):
# centred on the segment from the link origin to its child joint origin, along it; pelvis/torso as given.
CAPSULES: dict[str, tuple[float, float]] = {
    "arm_1": (0.0699, 0.0374), "arm_2": (0.0701, 0.128), "arm_3": (0.0896, 0.0608), "arm_4": (0.0600, 0.0871),
    "arm_5": (0.0804, 0.0843), "arm_6": (0.0475, 0.0775),
    "hip1": (0.0747, 0.0307), "hip2": (0.0809, 0.292), "knee": (0.0664, 0.193), "ankle1": (0.0792, 0.0493),
    "ankle2": (0.0859, 0.131),
}
PELVIS_CAPSULE = (0.213204, 0.38594, (-0.005, 0, 0.0306), (1, 0, 0))  # r, L, centre, axis
TORSO_CAPSULE = (0.158224, 0.0954, (0, 0, 0.0747), (0, 1, 0))
NECK_CAPSULE = (0.100414, 0.1645)  # along neck_1 origin -> velodyne_motor origin
BALL_RADIUS = 0.0710

# Actuator gain classes (facts §4, centauro_mujoco/config/centauro.yaml): kp [N m/rad], kv [N m s/rad],
# force limit = URDF effort [N m] (facts §2 notes).
GAINS: dict[str, tuple[float, float, float]] = {
    "torso": (1000, 30, 147), "arm_1_4": (500, 10, 147), "arm_5_6": (100, 5, 55),
    "leg_a": (3000, 30, 304), "ankle_pitch": (1000, 10, 147), "ankle_yaw": (300, 10, 35),
}
WHEEL_KV, WHEEL_EFFORT = 30.0, 35.0  # [N m s/rad], [N m]
# Ideal base: velocity servos with time constant tau = M / kv; M = 118.02 kg (x, y) and 18.0 kg m^2 (yaw, at
# home) give tau = 9.8 ms and 9.0 ms (<= 20 ms asked). Command range: CartesI/O's default Cartesian limits,
# 1 m/s and 1 rad/s.
BASE_KV_LIN, BASE_KV_YAW = 12000.0, 2000.0  # [N s/m], [N m s/rad]
BASE_VMAX_LIN, BASE_VMAX_YAW = 1.0, 1.0  # [m/s], [rad/s]
# Wheels base (README, "Simulation choices"): rubber tyre on a hard floor, sliding friction only (condim 3: a
# sphere's contact point does not move when the wheel steers, so no torsional term is needed), elliptic cone
# with impratio 10 so that friction is hard (no creep) without a higher coefficient.
WHEEL_FRICTION = 1.0
WHEEL_CONDIM = 3
WHEELS_OPTION = 'timestep="0.001" integrator="implicitfast" cone="elliptic" impratio="10"'
FREE_JOINT = "reference"  # the upstream MJCF's name for the floating base joint


def gain_class(joint: str) -> str:
    if joint == "torso_yaw":
        return "torso"
    if joint.startswith("j_arm"):
        return "arm_1_4" if int(joint[-1]) <= 4 else "arm_5_6"
    if joint.startswith(("hip_", "knee_")):
        return "leg_a"
    return joint.rsplit("_", 1)[0]  # ankle_pitch / ankle_yaw


# ----------------------------------------------------------------------------------------------------------
# Geometry helpers


def rpy_to_R(rpy) -> np.ndarray:
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def R_to_quat(R: np.ndarray) -> np.ndarray:
    """Rotation matrix -> unit quaternion wxyz (MuJoCo order), w >= 0."""
    t = np.trace(R)
    if t > 0:
        s = 2 * math.sqrt(1 + t)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2 * math.sqrt(1 + R[i, i] - R[j, j] - R[k, k])
        q = [0.0, 0.0, 0.0, 0.0]
        q[0] = (R[k, j] - R[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (R[j, i] + R[i, j]) / s
        q[1 + k] = (R[k, i] + R[i, k]) / s
    q = np.array(q)
    q /= np.linalg.norm(q)
    q = np.round(-q if q[0] < 0 else q, 12) + 0.0  # + 0.0: no "-0"
    return q


def axis_R(axis, angle: float) -> np.ndarray:
    a = np.asarray(axis, float)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


JOINT_OF_CHILD = {j.child: j for j in JOINTS}
CHILDREN: dict[str, list[Joint]] = {}
for _j in JOINTS:
    CHILDREN.setdefault(_j.parent, []).append(_j)


def frames(q: dict[str, float] | None = None) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Link frames in the pelvis frame, (R (3, 3), p (3,)), at joint values q (default: all zero)."""
    q = q or {}
    out = {"pelvis": (np.eye(3), np.zeros(3))}
    for j in JOINTS:  # parents precede children in the table
        Rp, pp = out[j.parent]
        R = Rp @ rpy_to_R(j.rpy)
        if j.axis is not None:
            R = R @ axis_R(j.axis, q.get(j.name, 0.0))
        out[j.child] = (R, pp + Rp @ np.array(j.xyz, float))
    return out


def mirror_map(child: str, src: str) -> np.ndarray:
    """S with x_child = S x_src (link coordinates) for the pelvis x-z mirror (or identity for a copy)."""
    fr = frames()
    leg = child.rsplit("_", 1)[-1]
    if child.startswith(("arm2", "ball2")) or (leg.isdigit() and int(leg) in MIRRORED_LEGS):
        S = fr[child][0].T @ np.diag([1.0, -1.0, 1.0]) @ fr[src][0]
    else:
        S = fr[child][0].T @ fr[src][0]
    Sr = np.round(S)
    assert np.allclose(S, Sr, atol=1e-9) and np.allclose(np.abs(Sr), np.eye(3)), (child, S)
    return Sr


def inertial(body: str) -> Inertial:
    if body not in SOURCE:
        return INERTIALS[body]
    m, c, (ixx, iyy, izz, ixy, ixz, iyz) = INERTIALS[SOURCE[body]]
    S = mirror_map(body, SOURCE[body])
    Iw = S @ np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]]) @ S.T
    cm = S @ np.array(c, float)
    return m, tuple(cm), (Iw[0, 0], Iw[1, 1], Iw[2, 2], Iw[0, 1], Iw[0, 2], Iw[1, 2])


def check_mirror() -> None:
    """The per-joint table's right-side offsets must equal the mirrored left ones (facts' mirror rule)."""
    M = np.diag([1.0, -1.0, 1.0])
    for j in JOINTS:
        if j.child not in SOURCE:
            continue
        src = JOINT_OF_CHILD[SOURCE[j.child]]
        mirrored = not np.allclose(mirror_map(j.child, SOURCE[j.child]), np.eye(3))
        S = mirror_map(j.parent, SOURCE[j.parent]) if j.parent in SOURCE else M if mirrored else np.eye(3)
        err = S @ np.array(src.xyz, float) - j.xyz
        if j.parent == "pelvis":
            err[0] = 0.0  # hind legs sit at -x: only the lateral mirror is checked
        assert np.allclose(err, 0.0, atol=1e-12), (j.name, src.name)


def home_pelvis_height() -> float:
    """Pelvis height above flat ground at home [m]: minus the mean z of the four contact frames (FK)."""
    fr = frames(HOME)
    zs = [(fr[f"ankle2_{i}"][1] + fr[f"ankle2_{i}"][0] @ np.array([0, 0, -0.26835]))[2] for i in range(1, 5)]
    assert max(zs) - min(zs) < 1e-6, zs
    return -float(np.mean(zs))


# ----------------------------------------------------------------------------------------------------------
# XML writer


def f(v: float) -> str:
    s = f"{float(v):.12g}"
    return "0" if s in ("-0", "0") else s


def fv(vs) -> str:
    return " ".join(f(v) for v in vs)


def capsule_fromto(a, b, L) -> str:
    """Cylinder segment of length L [m], centred on the segment a-b and along it."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    return capsule_about((a + b) / 2, b - a, L)


def capsule_about(c, u, L) -> str:
    """Cylinder segment of length L [m] centred at c along direction u."""
    c, u = np.asarray(c, float), np.asarray(u, float) / np.linalg.norm(u)
    return fv([*(c - u * L / 2), *(c + u * L / 2)])


def geoms(body: str) -> list[str]:
    """Visual and collision geoms of one body."""
    out: list[str] = []

    def both(attrs: str, vis_extra: str = "") -> None:
        out.append(f'<geom class="visual" {attrs}{vis_extra}/>')
        out.append(f'<geom class="collision" {attrs}/>')

    kids = [j for j in CHILDREN.get(body, []) if j.kind == "hinge" or j.child.startswith("ball")]
    if body == "pelvis":
        r, L, c, u = PELVIS_CAPSULE
        both(f'type="capsule" size="{f(r)}" fromto="{capsule_about(c, u, L)}"')
    elif body == "torso_2":
        r, L, c, u = TORSO_CAPSULE
        both(f'type="capsule" size="{f(r)}" fromto="{capsule_about(c, u, L)}"')
    elif body == "neck_1":
        r, L = NECK_CAPSULE
        b = JOINT_OF_CHILD["velodyne_motor"].xyz
        both(f'type="capsule" size="{f(r)}" fromto="{capsule_fromto((0, 0, 0), b, L)}"')
    elif body.startswith("ball"):
        out.append(f'<geom class="visual" type="sphere" size="{f(BALL_RADIUS)}" material="ball"/>')
        out.append(f'<geom class="hand" type="sphere" size="{f(BALL_RADIUS)}"/>')
    elif body.startswith("wheel"):
        out.append(f'<geom class="visual" type="cylinder" size="{f(WHEEL_RADIUS)} 0.04" material="tyre"/>')
        # a spoke across both faces (visual only): shows the wheel turning, in the panel and MuJoCo's viewer
        out.append('<geom class="visual" type="box" size="0.1 0.015 0.041" material="spoke"/>')
        out.append(f'<geom class="wheel" type="sphere" size="{f(WHEEL_RADIUS)}"/>')
    elif body.startswith(("arm", "hip", "knee", "ankle")):
        key = body.split("_")[0]
        key = "arm_" + body[-1] if key.startswith("arm") else key
        r, L = CAPSULES[key]
        (kid,) = kids
        both(f'type="capsule" size="{f(r)}" fromto="{capsule_fromto((0, 0, 0), kid.xyz, L)}"')
    return out


def body_xml(body: str, depth: int, base: str = "ideal") -> list[str]:
    ind = "  " * depth
    lines: list[str] = []
    j = JOINT_OF_CHILD.get(body)
    attrs = f'name="{body}"'
    if j is not None:
        attrs += f' pos="{fv(j.xyz)}"'
        if any(j.rpy):
            attrs += f' quat="{fv(R_to_quat(rpy_to_R(j.rpy)))}"'
    if body == "pelvis":
        attrs += ' childclass="centauro"'
    lines.append(f"{ind}<body {attrs}>")
    inner = ind + "  "
    if body == "pelvis" and base == "wheels":
        lines.append(f'{inner}<freejoint name="{FREE_JOINT}"/>')
    elif body == "pelvis":
        lines += [
            f'{inner}<joint name="base_x" type="slide" axis="1 0 0"/>',
            f'{inner}<joint name="base_y" type="slide" axis="0 1 0"/>',
            f'{inner}<joint name="base_z" type="slide" axis="0 0 1"/>',
            f'{inner}<joint name="base_yaw" type="hinge" axis="0 0 1"/>',
        ]
    elif j is not None and j.kind == "hinge":
        rng = f' range="{fv(j.range)}"' if j.range else ""
        lines.append(f'{inner}<joint name="{j.name}" axis="{fv(j.axis)}"{rng}/>')
    m, c, inertia = inertial(body)
    lines.append(f'{inner}<inertial pos="{fv(c)}" mass="{f(m)}" fullinertia="{fv(inertia)}"/>')
    lines += [inner + g for g in geoms(body)]
    lines += [f'{inner}<site name="{n}" pos="{fv(p)}"/>' for n, b, p in SITES if b == body]
    for k in CHILDREN.get(body, []):
        lines += body_xml(k.child, depth + 1, base)
    lines.append(f"{ind}</body>")
    return lines


def actuated() -> list[Joint]:
    return [j for j in JOINTS if j.kind == "hinge"]


def build_xml(base: str = "ideal") -> str:
    """The robot MJCF on the ideal base (planar slides, velocity-servoed) or on its wheels (free joint)."""
    assert base in BASES, base
    wh = base == "wheels"
    check_mirror()
    z0 = home_pelvis_height()
    pos_joints = [j for j in actuated() if j.range is not None]
    wheels = [j for j in actuated() if j.range is None]
    L: list[str] = [
        "<!-- GENERATED by robot_models/centauro/generate.py from the public CENTAURO model facts:",
        "     do not edit by hand; edit the tables in generate.py and rerun it.",
        "     Provenance and conventions: README.md. -->",
        *(["<!-- Wheels base: the pelvis floats (free joint), the legs' servos carry it, the wheels drive it. -->"]
          if wh else []),
        '<mujoco model="centauro">',
        '  <compiler angle="radian" autolimits="true" inertiafromgeom="false"/>',
        "",
        "  <!-- 1 ms step: the 1 kHz control tick is exactly one mj_step. implicitfast treats the actuator",
        "       damping (kv, incl. the stiff base velocity servos and the wheel servos) implicitly. -->",
        *(["  <!-- Wheels: elliptic friction cone, impratio 10: hard friction, no creep of the tyres (README). -->",
           f"  <option {WHEELS_OPTION}/>"] if wh else ['  <option timestep="0.001" integrator="implicitfast"/>']),
        "",
        "  <default>",
        '    <default class="centauro">',
        '      <site group="4" size="0.01" rgba="1 0.5 0 0.6"/>',
        '      <default class="visual">',
        '        <geom group="2" contype="0" conaffinity="0" material="shell"/>',
        "      </default>",
        "      <!-- Robot geoms collide only with the world: contype 1 meets the world's default",
        "           conaffinity 1; conaffinity 0 keeps robot-robot pairs out (no self-collision). -->",
        '      <default class="collision">',
        '        <geom group="3" contype="1" conaffinity="0" rgba="0.6 0.6 0.9 0.4"/>',
        *([f"        <!-- Wheels: tyres, friction {f(WHEEL_FRICTION)}, condim {WHEEL_CONDIM} (priority 1: the wheel's",
           "             friction and condim win over the floor's). The wheels drive the robot (README). -->",
           '        <default class="wheel">',
           f'          <geom condim="{WHEEL_CONDIM}" friction="{f(WHEEL_FRICTION)} 0.005 0.0001" priority="1"/>',
           "        </default>"] if wh else [
            "        <!-- Wheels: frictionless support (condim 1; priority 1 so the wheel's condim wins over the",
            "             floor's). Planar motion comes from the base velocity actuators (centauro_wheels.xml:",
            "             the wheels drive). -->",
            '        <default class="wheel">',
            '          <geom condim="1" priority="1"/>',
            "        </default>"]),
        "        <!-- Ball hands: condim 4 (torsional friction), high friction: hold a box by squeezing. -->",
        '        <default class="hand">',
        '          <geom condim="4" friction="1.2 0.02 0.0001" priority="1"/>',
        "        </default>",
        "      </default>",
    ]
    for cls, (kp, kv, eff) in GAINS.items():
        L += [
            f'      <default class="{cls}">',
            f'        <position kp="{f(kp)}" kv="{f(kv)}" forcerange="{f(-eff)} {f(eff)}"/>',
            "      </default>",
        ]
    L += [
        '      <default class="wheel_servo">',
        f'        <velocity kv="{f(WHEEL_KV)}" forcerange="{f(-WHEEL_EFFORT)} {f(WHEEL_EFFORT)}"/>',
        "      </default>",
        "    </default>",
        "  </default>",
        "",
        "  <asset>",
        '    <material name="shell" rgba="0.82 0.82 0.8 1"/>',
        '    <material name="tyre" rgba="0.12 0.12 0.12 1"/>',
        '    <material name="spoke" rgba="0.9 0.75 0.1 1"/>',
        '    <material name="ball" rgba="0.75 0.1 0.1 1"/>',
        "  </asset>",
        "",
        "  <worldbody>",
        *(["    <!-- Wheels base: free joint `reference`; the legs carry the robot, the wheels roll it. qpos0 is",
           "         not a standing pose: start from the keyframe home. -->"] if wh else [
            "    <!-- Ideal base: base_x, base_y (slides) and base_yaw (hinge) are velocity-servoed; base_z is",
            "         passive, so the legs carry the robot on the floor. No roll/pitch. qpos0 is not a standing",
            "         pose (pelvis at z = 0, legs straight): start from the keyframe home. -->"]),
        *body_xml("pelvis", 2, base),
        "  </worldbody>",
        "",
        "  <actuator>",
        *([] if wh else [
            f'    <velocity name="base_x" joint="base_x" kv="{f(BASE_KV_LIN)}" '
            f'ctrlrange="{f(-BASE_VMAX_LIN)} {f(BASE_VMAX_LIN)}"/>',
            f'    <velocity name="base_y" joint="base_y" kv="{f(BASE_KV_LIN)}" '
            f'ctrlrange="{f(-BASE_VMAX_LIN)} {f(BASE_VMAX_LIN)}"/>',
            f'    <velocity name="base_yaw" joint="base_yaw" kv="{f(BASE_KV_YAW)}" '
            f'ctrlrange="{f(-BASE_VMAX_YAW)} {f(BASE_VMAX_YAW)}"/>']),
        *[f'    <position name="{j.name}" joint="{j.name}" class="{gain_class(j.name)}" '
          f'ctrlrange="{fv(j.range)}"/>' for j in pos_joints],
        *[f'    <velocity name="{j.name}" joint="{j.name}" class="wheel_servo"/>' for j in wheels],
        "  </actuator>",
        "",
        "  <keyframe>",
    ]
    qpos = ([0.0, 0.0, z0, 1.0, 0.0, 0.0, 0.0] if wh else [0.0, 0.0, z0, 0.0]) + [HOME[j.name] for j in actuated()]
    ctrl = ([] if wh else [0.0, 0.0, 0.0]) + [HOME[j.name] for j in pos_joints] + [0.0] * len(wheels)
    L += [
        f'    <key name="home" qpos="{fv(qpos)}"',
        f'         ctrl="{fv(ctrl)}"/>',
        "  </keyframe>",
        "</mujoco>",
        "",
    ]
    return "\n".join(L)


def build_scene_wheels() -> str:
    """scene_wheels.xml: scene.xml (the one hand-written scene) with the wheels robot included instead."""
    text = SCENE.read_text()
    inc = f'<include file="{OUT.name}"/>'
    assert text.count(inc) == 1, f"{SCENE.name} must include {OUT.name} once"
    head = (f"<!-- GENERATED by robot_models/centauro/generate.py: {SCENE.name} with the robot on its wheels\n"
            f"     ({OUT_WHEELS.name}). Edit {SCENE.name}, then rerun generate.py. -->\n")
    return head + text.replace(inc, f'<include file="{OUT_WHEELS.name}"/>')


def outputs() -> dict[Path, str]:
    """Every generated file and its text."""
    return {OUT: build_xml("ideal"), OUT_WHEELS: build_xml("wheels"), SCENE_WHEELS: build_scene_wheels()}


def main(argv: list[str]) -> int:
    files = outputs()
    if "--check" in argv:
        stale = [p for p, xml in files.items() if not p.exists() or p.read_text() != xml]
        for p in files:
            print(f"{p} is {'STALE' if p in stale else 'up to date'}")
        return int(bool(stale))
    for p, xml in files.items():
        p.write_text(xml)
        print(f"wrote {p}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
