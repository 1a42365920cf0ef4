"""What the panel draws over the robot, as plain arrays in the world frame (no Zenoh, no server).

Per arm, at the end-effector `p_ee` (world) with `R_wt` (3, 3) the rotation of torso_2 in world:

* the manipulability ellipsoid (Eq. 1; Fig. 3 and 5, yellow): radii and axes come in torso_2, so its
  world orientation is `R_wt @ axes`;
* the VTR (Eq. 4) along torso_2's x, y, z as red, green, blue arrows of length `scale * beta_i`
  (Fig. 3); the arrows lie along torso_2's axes (the columns of `R_wt`);
* markers at `scale * (d - Delta)`, `scale * d`, `scale * (d + Delta)` on each arrow's line, coloured by the
  axis state of Eq. 5: `arm` (beta >= d + Delta, w = 1: the arm moves alone), `shared` (in between,
  0 < w < 1) or `base` (beta <= d - Delta, w = 0: the base takes that axis);
* the operator's commanded direction (Eq. 9 force f in torso_2; Fig. 5, green) as an arrow;
* and, on the floor, the base velocity (`cmd/base` v, pelvis frame) as an arrow from the pelvis.

The arrows and markers use the value the weight was computed from (`beta_used`: raw beta, or beta/beta_max
when the thresholds are normalised), so a tip beyond a marker means the same as in Eq. 5.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from locoman.core.frames import quat_to_rotation

AXIS_RGB = np.array([[230, 30, 30], [30, 180, 30], [40, 80, 240]], dtype=np.uint8)  # x, y, z (Fig. 3)
ELLIPSOID_RGB = (240, 210, 0)  # Fig. 3 / 5 yellow
FORCE_RGB = (120, 255, 40)  # Fig. 5 green (lighter than the y arrow)
BASE_RGB = (200, 40, 200)
AxisState = Literal["arm", "shared", "base"]
STATE_RGB: dict[str, tuple[int, int, int]] = {"arm": (255, 255, 255), "shared": (255, 150, 0),
                                              "base": (20, 20, 20)}
_EPS = 1e-9


def rotation_to_wxyz(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z), w >= 0, of a rotation matrix (3, 3) (Shepperd's method)."""
    R = np.asarray(R, dtype=float)
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = np.array([0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s])
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = np.array([(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s])
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = np.array([(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s])
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = np.array([(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s])
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def ellipsoid_pose(radii, axes, R_wt: np.ndarray, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """(scale (3,) [m], wxyz (4,)) of a unit sphere stretched into the ellipsoid (Eq. 1) in world.

    `radii` (3,) [m/rad], `axes` (3, 3) columns = ellipsoid axes in torso_2 (made right-handed here if
    needed), `scale` [m per m/rad]. A zero radius is drawn as a 1 mm sliver."""
    A = np.asarray(axes, dtype=float)  # (3, 3)
    if np.linalg.det(A) < 0:
        A = A * np.array([1.0, 1.0, -1.0])
    return np.maximum(scale * np.asarray(radii, dtype=float), 1e-3), rotation_to_wxyz(R_wt @ A)


def vtr_arrows(p_ee, R_wt: np.ndarray, beta, scale: float) -> np.ndarray:
    """(3, 2, 3) [m] start/end points of the x, y, z VTR arrows: from p_ee along torso_2's axes, length
    scale * beta_i (Fig. 3)."""
    p = np.asarray(p_ee, dtype=float)
    tips = p + (R_wt * (scale * np.maximum(np.asarray(beta, dtype=float), _EPS))).T  # (3, 3) rows = tips
    return np.stack([np.broadcast_to(p, (3, 3)), tips], axis=1)


def axis_states(beta, d, delta) -> list[AxisState]:
    """Per axis, the region of Eq. 5 the VTR is in: arm (beta >= d + Delta: w = 1), base (beta <= d - Delta:
    w = 0) or shared (in between). d = Delta = 0 is always `arm` (Sec. IV-B)."""
    out: list[AxisState] = []
    for b, di, dl in zip(np.asarray(beta, float), np.asarray(d, float), np.asarray(delta, float), strict=True):
        out.append("arm" if b >= di + dl else "base" if b <= di - dl else "shared")
    return out


def threshold_markers(p_ee, R_wt: np.ndarray, d, delta, scale: float) -> np.ndarray:
    """(9, 3) [m] marker positions: for axis i = x, y, z (rows 3i .. 3i+2) the points at scale * (d - Delta),
    scale * d, scale * (d + Delta) along torso_2's axis i from p_ee."""
    p = np.asarray(p_ee, dtype=float)
    d, delta = np.asarray(d, dtype=float), np.asarray(delta, dtype=float)
    out = np.empty((9, 3))
    for i in range(3):
        for k, s in enumerate((-1.0, 0.0, 1.0)):
            out[3 * i + k] = p + R_wt[:, i] * scale * max(d[i] + s * delta[i], 0.0)
    return out


def marker_colors(states: list[AxisState]) -> np.ndarray:
    """(9, 3) uint8: the three markers of each axis in the colour of that axis's state."""
    return np.repeat(np.array([STATE_RGB[s] for s in states], dtype=np.uint8), 3, axis=0)


def force_arrow(p_ee, R_wt: np.ndarray, f_torso, scale: float, max_len: float) -> np.ndarray | None:
    """(1, 2, 3) [m] the operator's commanded direction at p_ee: world direction of f (torso_2, [N]), length
    scale * |f| [m per N] capped at max_len [m]; None when |f| is ~0 (nothing commanded)."""
    f = R_wt @ np.asarray(f_torso, dtype=float)  # (3,) [N] world
    n = float(np.linalg.norm(f))
    if n < 1e-6:
        return None
    p = np.asarray(p_ee, dtype=float)
    return np.stack([p, p + f / n * min(scale * n, max_len)])[None]


def base_arrow(pelvis_pos, pelvis_wxyz, v_pelvis, scale: float, height: float = 0.02) -> np.ndarray | None:
    """(1, 2, 3) [m] the commanded planar base velocity (pelvis frame v[0:2] [m/s]) as an arrow on the floor
    (z = height) from below the pelvis, length scale * |v| [m per m/s]; None when |v| is ~0."""
    R = quat_to_rotation(pelvis_wxyz)
    v = R @ np.array([v_pelvis[0], v_pelvis[1], 0.0])  # (3,) world
    v[2] = 0.0
    n = float(np.linalg.norm(v))
    if n < 1e-4:
        return None
    p = np.array([pelvis_pos[0], pelvis_pos[1], height])
    return np.stack([p, p + scale * v])[None]
