"""Frame helpers shared by every part (locoman.core.frames): the yaw of a wxyz quaternion, and the rotation of a
yaw-only one."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from locoman.core.frames import quat_yaw, yaw_rotation


@settings(max_examples=300, deadline=None)
@given(st.floats(-math.pi, math.pi), st.floats(-1.0, 1.0), st.floats(-1.0, 1.0))
def test_the_yaw_of_a_yaw_pitch_roll_rotation_is_its_yaw(yaw, pitch, roll):
    """q = qz(yaw) qy(pitch) qx(roll) (z-y-x, as MuJoCo composes a free body's attitude): quat_yaw gives yaw
    back, and for pitch = roll = 0 the yaw rotation is Rz(yaw)."""
    def axis(i, a):
        v = [math.cos(a / 2), 0.0, 0.0, 0.0]
        v[1 + i] = math.sin(a / 2)
        return np.array(v)

    def mul(p, q):
        w1, x1, y1, z1 = p
        w2, x2, y2, z2 = q
        return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                         w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])

    q = mul(mul(axis(2, yaw), axis(1, pitch)), axis(0, roll))
    assert abs(math.remainder(quat_yaw(q) - yaw, 2 * math.pi)) < 1e-9
    c, s = math.cos(yaw), math.sin(yaw)
    np.testing.assert_allclose(yaw_rotation(axis(2, yaw)), [[c, -s, 0], [s, c, 0], [0, 0, 1]], atol=1e-15)
