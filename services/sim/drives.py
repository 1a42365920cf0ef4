"""The robot side's own limits, without Zenoh: what the drives (and the locomotion layer under the base) do
whatever they are sent. The controllers limit their commands at the source; the robot limits them again
(a forged or stale command, a restarted controller, a base that resumes after its command expired).

- Arms: the joint position reference the servos track moves toward the commanded `q_ref` at no more than the
  model's joint velocity limit (`locoman.core.model.VELOCITY_LIMITS`), the velocity feed-forward `qd_ref`
  is clamped to it, and the joint velocity itself saturates at it (a drive's speed limit: the servo's
  transient on a reference moving at the limit, a contact, cannot push a joint beyond it). The reference runs no
  further than `sim.arm_lead_max_rad` ahead of the measured joint (a following-error bound): a command that runs on
  into a contact (an admittance winding up against a wall) presses with at most the servo's kp times it. While the
  base guard's tip watch holds, the arms yield: their references go to the measured joints, so they stop pushing
  the robot over.
- Base: the realised pelvis twist changes by at most `sim.base_a_max` [m/s^2] (planar norm),
  `sim.base_alpha_max` [rad/s^2] (yaw) and `sim.squat_a_max` [m/s^2] (pelvis height) per second, in both
  directions: a base resumed after expiry or after an e-stop clears ramps in from rest, and an expired base
  ramps out. Only the e-stop stops it at once (`stop_now`).
- Base guard (`BaseGuard`): the base does not drive the robot into the world harder than `sim.contact_force_max_n`
  (its motion into the net contact force is cut from `sim.contact_force_soft_n` on), and it comes to rest gently
  (at BaseGuard.TIP_DECEL: braking at the drives' limit would rock it further) while a wheel is nearly unloaded
  (`sim.tip_margin_m`, `support_margin`): the robot is close to tipping over an edge of its support polygon.
- Commands: a command stamped ahead of the sim clock, or older than the command TTL (`sim.cmd_timeout_s`),
  is rejected on arrival (`check_stamp`).
"""

from __future__ import annotations

import math

import numpy as np

from locoman.core import model as rm
from locoman.core.admittance import hold_lead
from locoman.core.fast import clip, index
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
    """Position servos of one arm (or of both, `Drives`): the reference tracked moves toward the commanded one at
    <= vmax [rad/s] per joint (the model's limits), and the velocity feed-forward is clamped to +-vmax.

    parts (name -> slice of the joints): the arms of a drive of both, each with its own `part_lead` count."""

    def __init__(self, names: tuple[str, ...], q0: np.ndarray, dt: float,
                 parts: dict[str, slice] | None = None) -> None:
        _, _, self.vmax = rm.joint_limits(names)  # (N,) [rad/s]
        self._vlo = -self.vmax
        self._step = self.vmax * dt  # (N,) [rad] the most the reference moves in a tick
        self._slo = -self._step
        self.q = np.array(q0, dtype=float)  # (N,) [rad] the reference the servos track (updated in place)
        self.qd = np.zeros(len(names))  # (N,) [rad/s] the feed-forward applied (updated in place)
        self.dt = dt
        self.lead_ticks = 0  # ticks the following-error bound held the reference back (any joint)
        self.yield_ticks = 0  # ticks the arm yielded while the robot was tipping
        self.parts = parts or {}
        self.part_lead = dict.fromkeys(self.parts, 0)  # per part: ticks the bound held one of its joints back

    def track(self, q_ref: np.ndarray, qd_ref: np.ndarray, q: np.ndarray | None = None,
              lead_max: float = 0.0, yield_to: bool = False) -> np.ndarray:
        """One control tick toward `q_ref` [rad] with feed-forward `qd_ref` [rad/s]; returns the reference.

        With the measured joint positions `q` [rad], the reference also moves no further than lead_max [rad]
        ahead of q (a drive's following-error bound; `locoman.core.admittance.hold_lead`), and the
        feed-forward that would carry it on is dropped: a joint held back by the world (a hand against a wall)
        is pushed with at most its servo's kp x lead_max, however far the command runs ahead. A joint pushed
        away from its reference by the world is not dragged along: the servo holds it as stiffly as before.

        yield_to (with q): the robot is tipping (`BaseGuard.tipping`): the reference goes to the measured q instead
        (at the speed limit) with no feed-forward, so the arm stops pushing on whatever it presses against."""
        if yield_to and q is not None:
            self.q += clip(q - self.q, self._slo, self._step)
            self.qd[:] = 0.0
            self.yield_ticks += 1
            return self.q
        prev = self.q.copy() if q is not None else None
        self.q += clip(q_ref - self.q, self._slo, self._step)
        clip(qd_ref, self._vlo, self.vmax, out=self.qd)
        if q is None:
            return self.q
        held = hold_lead(self.q, self.qd, prev, q, lead_max)
        if held is not None:
            self.lead_ticks += 1
            for name, sl in self.parts.items():
                if held[sl].any():
                    self.part_lead[name] += 1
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
        x, y, s = self.v.tolist()  # (plain floats: numpy's per-call cost on three numbers is most of the time)
        dx, dy = float(v[0]) - x, float(v[1]) - y
        n = math.hypot(dx, dy)
        if n > cfg.base_a_max * dt:
            k = cfg.base_a_max * dt / n
            dx, dy = dx * k, dy * k
        s += min(max(float(v[2]) - s, -cfg.squat_a_max * dt), cfg.squat_a_max * dt)
        s = min(max(s, (cfg.squat_min - dz) / dt), (cfg.squat_max - dz) / dt)
        self.v[:] = (x + dx, y + dy, s)
        self.wz += min(max(wz - self.wz, -cfg.base_alpha_max * dt), cfg.base_alpha_max * dt)
        return self.v.copy(), self.wz

    def stop_now(self) -> None:
        """E-stop: at rest at once."""
        self.v[:] = 0.0
        self.wz = 0.0


def arm_parts() -> dict[str, slice]:
    """Each arm's slice of an array over both arms' joints (rm.ARMS order, each arm's rm.ARM_JOINTS)."""
    n = np.cumsum([0] + [len(rm.ARM_JOINTS[a]) for a in rm.ARMS]).tolist()
    return {a: slice(n[i], n[i + 1]) for i, a in enumerate(rm.ARMS)}


class ArmPart:
    """One arm of `Drives.arms` (the drive of both): its joints' reference `q` [rad] and feed-forward `qd` [rad/s]
    (views), and its counts."""

    def __init__(self, drive: ArmDrive, name: str) -> None:
        self._drive, self._name = drive, name
        sl = drive.parts[name]
        self.q, self.qd = drive.q[sl], drive.qd[sl]

    @property
    def lead_ticks(self) -> int:
        """Ticks the following-error bound held one of this arm's joints back."""
        return self._drive.part_lead[self._name]

    @property
    def yield_ticks(self) -> int:
        """Ticks the arms yielded while the robot was tipping (both arms yield together)."""
        return self._drive.yield_ticks


class Drives:
    """Both arms' drives (one `ArmDrive` over both arms' joints, rm.ARMS order: one set of array operations a tick
    instead of one per arm; `arm[a]` is each arm's part) and the base's, for SimCore."""

    def __init__(self, q0: dict[str, np.ndarray], dof: dict[str, np.ndarray], dt: float) -> None:
        """q0: each arm's reference at start [rad]; dof: each arm's joints' indices in MuJoCo's qvel."""
        self.arms = ArmDrive(tuple(j for a in rm.ARMS for j in rm.ARM_JOINTS[a]),
                             np.concatenate([q0[a] for a in rm.ARMS]), dt, arm_parts())
        self.arm = {a: ArmPart(self.arms, a) for a in rm.ARMS}
        self.base = BaseDrive(dt)
        self._dof = index(np.concatenate([dof[a] for a in rm.ARMS]))
        self._vmax = self.arms.vmax
        self._vlo = -self._vmax

    def saturate(self, qvel: np.ndarray) -> None:
        """The arm drives' speed limit on the joint velocities (MuJoCo's qvel, in place), after a physics step."""
        qvel[self._dof] = clip(qvel[self._dof], self._vlo, self._vmax)


def contact_cut(v_xy: np.ndarray, f_xy: np.ndarray, f_soft: float, f_max: float) -> np.ndarray:
    """The planar base velocity v_xy [m/s] with its motion into a contact cut. f_xy [N] is the net horizontal
    force the world exerts on the robot (same frame as v_xy): moving along -f_xy pushes the robot further into what
    pushes back. At |f_xy| <= f_soft [N] v_xy passes; from there the component into the contact is scaled down
    linearly, to none at f_max [N] and above. The components along the contact and away from it are kept."""
    n = math.hypot(float(f_xy[0]), float(f_xy[1]))
    if n <= f_soft:
        return v_xy
    u = -np.asarray(f_xy[:2], dtype=float) / n  # into the contact
    inward = float(v_xy[0] * u[0] + v_xy[1] * u[1])
    if inward <= 0.0:
        return v_xy
    keep = min(max((f_max - n) / (f_max - f_soft), 0.0), 1.0)
    return v_xy - (1.0 - keep) * inward * u


def support_margin(points_xy: np.ndarray, loads_n: np.ndarray) -> float:
    """The tipping margin [m]: the signed distance from the centre of pressure of the wheels' normal loads
    loads_n (k,) [N] at their contact points points_xy (k, 2) [m] (on a flat floor) to the nearest edge of the
    polygon the points span (positive inside). It falls to 0 as the robot starts to tip over that edge (both of the
    edge's wheels then carry the whole load), whatever moves it there: the base's acceleration or a push. -inf
    when the wheels carry nothing (off the floor). (Plain floats: it runs every tick on four points, where numpy's
    per-call cost is most of the time.)"""
    pts = np.asarray(points_xy, dtype=float).tolist()
    w = np.asarray(loads_n, dtype=float).tolist()
    total = sum(w)
    if total <= 1e-9:
        return -math.inf
    px = sum(f * x for f, (x, _) in zip(w, pts, strict=True)) / total
    py = sum(f * y for f, (_, y) in zip(w, pts, strict=True)) / total
    cx, cy = sum(x for x, _ in pts) / len(pts), sum(y for _, y in pts) / len(pts)
    poly = sorted(pts, key=lambda p: math.atan2(p[1] - cy, p[0] - cx))  # counter-clockwise
    best = math.inf
    for (x0, y0), (x1, y1) in zip(poly, poly[1:] + poly[:1], strict=True):
        ex, ey = x1 - x0, y1 - y0
        best = min(best, ((px - x0) * -ey + (py - y0) * ex) / math.hypot(ex, ey))  # inward normal (-ey, ex)
    return best


class BaseGuard:
    """The robot side's guard on the base (sim.contact_force_*_n, sim.tip_margin_m), whatever the base is sent.

    `command` (before the drives' ramp) brings the base to rest at TIP_DECEL while the tip watch holds (the inertial
    load of a hard stop would take more of the margin left: on a forged step to 0.85 m/s the robot lifts its front
    wheels, and braking at the drives' 6 m/s^2 lifts the hind ones): the watch latches when the tipping margin
    (`support_margin`) has been below `tip_margin_m` for TIP_DETECT_S (the wheels hop off the floor for 10-45 ms
    on an ordinary start or stop; a robot tipping over stays there), and lets go once it has been RELEASE x
    tip_margin_m for TIP_HOLD_S (the base then ramps in from rest). `realised` (after the ramp) cuts the twist's
    motion into the net contact force (`contact_cut`). Counts what it did for the sim's diag."""

    TIP_DETECT_S = 0.1  # [s] the margin below the bound this long latches the tip watch
    RELEASE = 2.0  # the tip watch lets go at RELEASE x tip_margin_m ...
    TIP_HOLD_S = 0.5  # ... held this long [s]
    TIP_DECEL = 1.0  # [m/s^2] planar and squat, [rad/s^2] yaw: the rest the tip watch brings the base to

    def __init__(self, dt: float) -> None:
        self.dt = dt
        self.detect_ticks = max(1, round(self.TIP_DETECT_S / dt))
        self.hold_ticks = max(1, round(self.TIP_HOLD_S / dt))
        self.tipping = False
        self._low = 0  # ticks the margin has been below the bound, while not latched
        self._steady = 0  # ticks the margin has been RELEASE x the bound, while latched
        self.tip_stops = 0  # times the tip watch latched
        self.cut_ticks = 0  # ticks the contact cut changed the twist
        self.force_peak_n = 0.0  # [N] the largest net horizontal contact force seen
        self.margin_min = math.inf  # [m] the least tipping margin seen

    def command(self, v: np.ndarray, wz: float, margin_m: float | None, cfg: SimConfig, now_v: np.ndarray,
                now_wz: float) -> tuple[np.ndarray, float]:
        """The commanded twist (v (3,) [m/s] x, y, squat rate; wz [rad/s]); while the tip watch holds, the twist
        realised now (now_v, now_wz) one tick nearer rest at TIP_DECEL instead. margin_m: the tipping margin
        (`support_margin`) [m] (None: no wheels, nothing to tip)."""
        if margin_m is None or cfg.tip_margin_m <= 0.0:
            return v, wz
        self.margin_min = min(self.margin_min, margin_m)
        if not self.tipping:
            self._low = self._low + 1 if margin_m < cfg.tip_margin_m else 0
            if self._low >= self.detect_ticks:
                self.tipping, self._steady = True, 0
                self.tip_stops += 1
        else:
            self._steady = self._steady + 1 if margin_m >= self.RELEASE * cfg.tip_margin_m else 0
            if self._steady >= self.hold_ticks:
                self.tipping, self._low = False, 0
        if not self.tipping:
            return v, wz
        step = self.TIP_DECEL * self.dt
        out = np.array(now_v, dtype=float)
        sp = math.hypot(out[0], out[1])
        out[:2] *= max(sp - step, 0.0) / sp if sp > 0 else 0.0
        out[2] = math.copysign(max(abs(out[2]) - step, 0.0), out[2])
        return out, math.copysign(max(abs(now_wz) - step, 0.0), now_wz)

    def realised(self, v: np.ndarray, f_xy: np.ndarray, cfg: SimConfig) -> np.ndarray:
        """The realised twist v (3,) [m/s] with its planar motion into the net contact force f_xy [N] (pelvis
        frame) cut."""
        self.force_peak_n = max(self.force_peak_n, math.hypot(float(f_xy[0]), float(f_xy[1])))
        vin = v[:2]
        xy = contact_cut(vin, f_xy, cfg.contact_force_soft_n, cfg.contact_force_max_n)
        if xy is vin:
            return v
        self.cut_ticks += 1
        out = v.copy()
        out[:2] = xy
        return out

    def counters(self) -> dict[str, float]:
        return {"tip_stops": self.tip_stops, "tipping": float(self.tipping), "contact_cut_ticks": self.cut_ticks,
                "contact_force_peak_n": round(self.force_peak_n, 1),
                "tip_margin_min_m": round(self.margin_min, 3) if math.isfinite(self.margin_min) else -1.0}
