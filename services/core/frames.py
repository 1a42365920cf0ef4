"""Frame conventions shared by every part: quaternions are wxyz (MuJoCo, viser), the robot's base only yaws.

Pure core: no Zenoh, no MuJoCo.
"""

from __future__ import annotations

import math


def quat_yaw(q) -> float:
    """Yaw [rad] (rotation about z, in (-pi, pi]) of a unit wxyz quaternion `q`; the z-y-x Euler yaw for a
    general rotation."""
    w, x, y, z = q
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
