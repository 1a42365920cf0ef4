"""The robot side's own limits, without Zenoh: what the drives (and the locomotion layer under the base) do
whatever they are sent. The controllers limit their commands at the source; the robot limits them again
(a forged or stale command, a restarted controller, a base that resumes after its command expired).

- Arms: the joint position reference the servos track moves toward the commanded `q_ref` at no more than the
  model's joint velocity limit (`locoman.core.model.VELOCITY_LIMITS`), the velocity feed-forward `qd_ref`
  is clamped to it, and the joint velocity itself saturates at it (a drive's speed limit: the servo's
  transient on a reference moving at the limit, a contact, cannot push a joint beyond it).
- Base: the realised pelvis twist changes by at most `sim.base_a_max` [m/s^2] (planar norm),
  `sim.base_alpha_max` [rad/s^2] (yaw) and `sim.squat_a_max` [m/s^2] (pelvis height) per second, in both
  directions: a base resumed after expiry or after an e-stop clears ramps in from rest, and an expired base
  ramps out. Only the e-stop stops it at once (`stop_now`).
- Commands: a command stamped ahead of the sim clock, or older than the command TTL (`sim.cmd_timeout_s`),
  is rejected on arrival (`check_stamp`).
"""

from __future__ import annotations

import math

import numpy as np

from locoman.core import model as rm
from locoman.schemas.config import SimConfig


def check_stamp(stamp_ns: int, now_ns: int, ttl_ns: int) -> str | None:
    """Why a command stamped `stamp_ns` is refused at sim time `now_ns` [ns], or None. A command is computed
    from a state this sim published, so it is never stamped ahead of the clock (one that is: a recording
    replayed onto the live graph, a controller still answering a sim that restarted); one older than the TTL
    would expire at once, and an arm's would still move the arm to its `q_ref`."""
    if stamp_ns > now_ns:
        return f"stamped {stamp_ns / 1e9:.3f} s, ahead of the sim clock ({now_ns / 1e9:.3f} s)"
    if now_ns - stamp_ns > ttl_ns:
        return f"stamped {stamp_ns / 1e9:.3f} s, older than the command TTL at {now_ns / 1e9:.3f} s"
    return None


class ArmDrive:
    """One arm's position servos: the reference tracked moves toward the commanded one at <= vmax [rad/s]
    per joint (the model's limits), and the velocity feed-forward is clamped to +-vmax."""

    def __init__(self, names: tuple[str, ...], q0: np.ndarray, dt: float) -> None:
        _, _, self.vmax = rm.joint_limits(names)  # (N,) [rad/s]
        self.q = np.array(q0, dtype=float)  # (N,) [rad] the reference the servos track
        self.qd = np.zeros(len(names))  # (N,) [rad/s] the feed-forward applied
        self.dt = dt

    def track(self, q_ref: np.ndarray, qd_ref: np.ndarray) -> np.ndarray:
        """One control tick toward `q_ref` [rad] with feed-forward `qd_ref` [rad/s]; returns the reference."""
        step = self.vmax * self.dt
        self.q += np.clip(q_ref - self.q, -step, step)
        self.qd = np.clip(qd_ref, -self.vmax, self.vmax)
        return self.q


class BaseDrive:
    """The base's acceleration limits on the realised twist (pelvis frame)."""

    def __init__(self, dt: float) -> None:
        self.dt = dt
        self.v = np.zeros(3)  # [m/s] realised: x, y, squat rate
        self.wz = 0.0  # [rad/s]

    def step(self, v: np.ndarray, wz: float, cfg: SimConfig, dz: float = 0.0) -> tuple[np.ndarray, float]:
        """Move the realised twist toward (v [m/s], wz [rad/s]) within the acceleration limits of `cfg`; the squat
        rate also within what keeps the pelvis height `dz` [m] (around home) in [squat_min, squat_max] this tick
        (at the end of the legs' range the rate realised is 0, so it does not wind up there)."""
        dt = self.dt
        dxy = v[:2] - self.v[:2]
        n = math.hypot(dxy[0], dxy[1])
        if n > cfg.base_a_max * dt:
            dxy *= cfg.base_a_max * dt / n
        self.v[:2] += dxy
        self.v[2] += min(max(v[2] - self.v[2], -cfg.squat_a_max * dt), cfg.squat_a_max * dt)
        self.v[2] = min(max(self.v[2], (cfg.squat_min - dz) / dt), (cfg.squat_max - dz) / dt)
        self.wz += min(max(wz - self.wz, -cfg.base_alpha_max * dt), cfg.base_alpha_max * dt)
        return self.v.copy(), self.wz

    def stop_now(self) -> None:
        """E-stop: at rest at once."""
        self.v[:] = 0.0
        self.wz = 0.0


class Drives:
    """Both arms' drives and the base's, for SimCore."""

    def __init__(self, q0: dict[str, np.ndarray], dof: dict[str, np.ndarray], dt: float) -> None:
        """q0: each arm's reference at start [rad]; dof: each arm's joints' indices in MuJoCo's qvel."""
        self.arm = {a: ArmDrive(rm.ARM_JOINTS[a], q0[a], dt) for a in rm.ARMS}
        self.base = BaseDrive(dt)
        self._dof = np.concatenate([dof[a] for a in rm.ARMS])
        self._vmax = np.concatenate([self.arm[a].vmax for a in rm.ARMS])

    def saturate(self, qvel: np.ndarray) -> None:
        """The arm drives' speed limit on the joint velocities (MuJoCo's qvel, in place), after a physics step."""
        qvel[self._dof] = np.clip(qvel[self._dof], -self._vmax, self._vmax)
