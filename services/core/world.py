"""World-frame kinematics of the robot from a `state/joints` message, with MuJoCo (no Zenoh).

Used by the operator side (where is the hand in the world?) and the panel (where is every geom?).
"""

from __future__ import annotations

import mujoco
import numpy as np

from locoman.core import model as rm
from locoman.core.frames import quat_yaw


class WorldKinematics:
    def __init__(self, m: mujoco.MjModel | None = None) -> None:
        self.m = m if m is not None else rm.load_mujoco(scene=True)
        self.d = mujoco.MjData(self.m)
        key = mujoco.mj_name2id(self.m, mujoco.mjtObj.mjOBJ_KEY, "home")
        if key >= 0:
            mujoco.mj_resetDataKeyframe(self.m, self.d, key)
        mujoco.mj_kinematics(self.m, self.d)
        self._names: list[str] | None = None
        self._qadr = np.zeros(0, dtype=int)
        # The pelvis: a free joint (the wheels model, its pose as measured) or the ideal base joints (x, y, z, yaw).
        free = [j for j in range(self.m.njnt) if self.m.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE
                and self.m.body(int(self.m.jnt_bodyid[j])).name == "pelvis"]
        self.free_qadr = int(self.m.jnt_qposadr[free[0]]) if free else -1
        self.base_qadr = (np.arange(self.free_qadr, self.free_qadr + 3) if free else  # [:3]: the pelvis position
                          np.array([self.m.jnt_qposadr[self.m.joint(j).id] for j in rm.BASE_JOINTS]))
        self.ee_site = {a: self.m.site(rm.EE_SITE[a]).id for a in rm.ARMS}

    def set_state(self, names: list[str], q, pelvis_pos, pelvis_quat) -> None:
        """Set the robot's joints (by name) and its pelvis pose (world, wxyz quaternion) and run FK. On the ideal
        base the pelvis keeps only its yaw; on a free pelvis (the wheels model) its whole pose."""
        if names != self._names:
            self._qadr = np.array([self.m.jnt_qposadr[self.m.joint(n).id] for n in names], dtype=int)
            self._names = list(names)
        self.d.qpos[self._qadr] = q
        if self.free_qadr >= 0:
            self.d.qpos[self.free_qadr:self.free_qadr + 3] = pelvis_pos
            self.d.qpos[self.free_qadr + 3:self.free_qadr + 7] = pelvis_quat
        else:
            self.d.qpos[self.base_qadr] = (pelvis_pos[0], pelvis_pos[1], pelvis_pos[2], quat_yaw(pelvis_quat))
        mujoco.mj_kinematics(self.m, self.d)

    def ee_pos(self, arm: str) -> np.ndarray:
        """End-effector site position [m], world."""
        return self.d.site_xpos[self.ee_site[arm]].copy()

    def body_pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """(position [m], rotation matrix (3, 3)) of a body, world."""
        b = self.m.body(name).id
        return self.d.xpos[b].copy(), self.d.xmat[b].reshape(3, 3).copy()

    def R_world_torso(self) -> np.ndarray:
        """Rotation of torso_2 in world (3, 3): maps torso_2 vectors to world."""
        return self.body_pose(rm.REFERENCE_BODY)[1]
