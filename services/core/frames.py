"""Frame conventions shared by every part: quaternions are wxyz (MuJoCo, viser), the robot's base only yaws.

Pure core: no Zenoh, no MuJoCo.
"""

from __future__ import annotations

import math

import numpy as np


def quat_yaw(q) -> float:
    """Yaw [rad] (rotation about z, in (-pi, pi]) of a unit wxyz quaternion `q`; the z-y-x Euler yaw for a
    general rotation."""
    w, x, y, z = q
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def yaw_rotation(q) -> np.ndarray:
    """Rotation matrix (3, 3) of a yaw-only unit wxyz quaternion (w, 0, 0, z), without trigonometry:
    cos(yaw) = w^2 - z^2, sin(yaw) = 2 w z."""
    w, _, _, z = q
    c, s = w * w - z * z, 2 * w * z
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def quat_to_rotation(wxyz) -> np.ndarray:
    """Rotation matrix (3, 3) of a unit quaternion (w, x, y, z)."""
    w, x, y, z = np.asarray(wxyz, dtype=float) / np.linalg.norm(wxyz)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def torso_to_pelvis(v: np.ndarray, torso_yaw: float) -> np.ndarray:
    """Rotate a torso_2 vector (3,) into the pelvis frame (torso_2 yaws about pelvis z by torso_yaw [rad]); given a
    (3, k) array, each column (np.eye(3): the rotation matrix itself)."""
    c, s = math.cos(torso_yaw), math.sin(torso_yaw)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]])
