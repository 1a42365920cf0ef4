"""The wheels base's locomotion layer: pelvis twist -> steering, wheel speeds and leg joints (numpy only).

This is the robot-side layer that CartesI/O's omnisteering is on the real CENTAURO
(ADVRHumanoids/centauro_cartesio: `CentauroSteering` in src/cartesio_addon.cpp, `omnisteering_controller_node`):
from the pelvis twist of `cmd/base` (vx, vy [m/s], wz [rad/s], pelvis frame; squat rate [m/s] integrated by
the sim into a height offset dz [m]) it computes, for each of the four wheel-legs:

* the contact-point velocity (rigid body: v_i = v + wz e_z x r_i);
* the steering angle that points the wheel along v_i, rate-limited, the shortest way round (a wheel rolls
  backwards rather than turn by pi), held below a dead zone of speed, never beyond the ankle-yaw limits;
* the wheel speed that rolls the contact point along the wheel's current heading;
* the leg's pitch joints (hip pitch, knee, ankle pitch) that keep the wheel under its hip (its home x, y in
  the pelvis frame) with the pelvis at height h_home + dz, the ankle-yaw axis keeping its home (vertical)
  direction, so a squat does not roll the wheels.

Frames: pelvis (x forward, y left, z up). Angles [rad], lengths [m], speeds [m/s] and [rad/s]. Leg order:
1 front-left, 2 front-right, 3 hind-left, 4 hind-right. The geometry comes from the model (see
`locoman.sim.wheels.leg_geometry`); nothing here knows MuJoCo.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# CentauroSteering defaults (centauro_cartesio, src/cartesio_addon.cpp): max_steering_speed 3.0 rad/s,
# deadzone 0.01 m/s.
STEER_RATE_MAX = 3.0  # [rad/s]
STEER_DEADZONE = 0.01  # [m/s]
STEER_MARGIN = 0.02  # [rad] kept from each ankle-yaw limit (the servo's overshoot stays inside the range)
# Steer first, then drive: the wheels roll at full speed once every wheel is within 10 deg of its direction,
# not at all while one is more than 30 deg off (linear in the cosine between). Wheels rolling along headings
# that no rigid motion of the body fits would push against each other, and the tyres would scrub sideways.
STEER_ALIGN = (math.radians(10.0), math.radians(30.0))  # [rad]
# Heading hold (sim/wheels.py): while no yaw rate is commanded, the yaw rate realised is K (yaw_ref - yaw),
# yaw_ref the heading at the end of the last turn, yaw the measured one (an IMU's on the robot), at most
# HEADING_RATE_MAX, none inside HEADING_DEADBAND: a push that turns the robot (a hand shoved off a wall) is
# undone, as CartesI/O's pelvis task, which tracks the integrated velocity reference, does on the real robot.
HEADING_GAIN = 2.0  # [1/s]
HEADING_RATE_MAX = 0.3  # [rad/s]
HEADING_DEADBAND = 2e-3  # [rad]
# The twist the wheels realise is slewed at these rates, below CENTAURO's tipping threshold: at home the CoM is
# 0.755 m above the floor and 0.265 m behind the front wheels, so braking harder than g 0.265 / 0.755 =
# 3.4 m/s^2 lifts the hind wheels; the wheels' torque (35 N m at r 0.124 m, 4 wheels: 9.6 m/s^2) could.
# It also makes a command that expires (sim time-out: zero) decay instead of jump.
TWIST_ACCEL_MAX = 3.0  # [m/s^2] planar
YAW_ACCEL_MAX = 3.0  # [rad/s^2]
# What the layer drives: the pelvis rides on the legs' position servos (the facts' kp, kv), which let it rock
# fore and aft, lightly damped, at about this frequency after a change of speed (measured and checked against
# the model by tests/test_sim_wheels.py's stop test). Nothing here uses it; tests bound the rocking with it.
SWAY_HZ = 2.5  # [Hz]


def sway_range(dv: float) -> float:
    """The most ground the pelvis covers rocking at SWAY_HZ after a change of speed of dv [m/s]: the change gives the
    rocking a speed amplitude of at most dv, so a position amplitude of dv / omega and a range of twice that [m]."""
    return 2.0 * dv / (2.0 * math.pi * SWAY_HZ)


@dataclass(frozen=True)
class LegGeometry:
    """The four wheel-legs at home, pelvis frame. Arrays have one row per leg.

    contact (4, 3) [m]: wheel contact points. radius [m]: wheel radius.
    yaw_home (4,) [rad]: ankle yaw at home, where the wheel heads along the pelvis x axis.
    yaw_dir (4,) [+-1]: steering angle delta (CCW about pelvis z) = yaw_dir (q_ankle_yaw - yaw_home).
    yaw_lo, yaw_hi (4,) [rad]: ankle-yaw joint limits.
    roll_dir (4,) [+-1]: speed of the contact point along the heading = roll_dir * radius * wheel rate.
    pitch_axis (4, 3) [-]: unit, horizontal: the hip-pitch axis (knee and ankle pitch are parallel to it).
    pitch_dir (4, 3) [+-1]: a rotation dq of hip pitch, knee, ankle pitch turns the chain by pitch_dir dq
        about pitch_axis.
    pitch_home (4, 3) [rad]: hip pitch, knee, ankle pitch at home.
    hip, knee, ankle (4, 3) [m]: the hip-pitch, knee and ankle-pitch joint anchors at home.
    """

    contact: np.ndarray
    radius: float
    yaw_home: np.ndarray
    yaw_dir: np.ndarray
    yaw_lo: np.ndarray
    yaw_hi: np.ndarray
    roll_dir: np.ndarray
    pitch_axis: np.ndarray
    pitch_dir: np.ndarray
    pitch_home: np.ndarray
    hip: np.ndarray
    knee: np.ndarray
    ankle: np.ndarray

    def steer_range(self, margin: float = STEER_MARGIN) -> tuple[np.ndarray, np.ndarray]:
        """(lo (4,), hi (4,)) [rad]: the steering angles the ankle-yaw limits allow, less `margin` each side."""
        a = self.yaw_dir * (self.yaw_lo - self.yaw_home)
        b = self.yaw_dir * (self.yaw_hi - self.yaw_home)
        return np.minimum(a, b) + margin, np.maximum(a, b) - margin

    def ankle_yaw(self, delta: np.ndarray) -> np.ndarray:
        """(4,) [rad] ankle-yaw joint angles for steering angles delta (4,) [rad]."""
        return self.yaw_home + self.yaw_dir * delta


def contact_velocity(g: LegGeometry, v: np.ndarray, wz: float) -> np.ndarray:
    """(4, 2) [m/s]: planar velocity of each wheel's contact point (pelvis frame) for a pelvis twist of planar
    velocity v (2,) [m/s] and yaw rate wz [rad/s]: v_i = v + wz e_z x r_i, r_i the contact (4, 3) [m]."""
    return np.array(_contact_velocity(g.contact[:, :2].tolist(), float(v[0]), float(v[1]), float(wz)))


def _contact_velocity(r_xy: list, vx: float, vy: float, wz: float) -> list[tuple[float, float]]:
    """`contact_velocity` on plain floats: r_xy the contacts' (x, y) [m] per leg; [(vx_i, vy_i)] [m/s]. (The
    per-tick path: on four legs numpy's per-call cost is most of the time.)"""
    return [(vx - wz * y, vy + wz * x) for x, y in r_xy]


def _wrap(a: np.ndarray) -> np.ndarray:
    """Angles to (-pi, pi] [rad]."""
    return np.pi - np.mod(np.pi - a, 2 * np.pi)


def steering_target(delta: float, heading: float, lo: float, hi: float) -> float:
    """[rad]: the steering angle, among heading + k pi (k integer; an odd k rolls the wheel backwards), that lies
    in [lo, hi] and is nearest the current angle delta [rad] (one wheel). [lo, hi] must be wider than pi (then, if
    the nearest one is outside, the next one, pi further toward the range, is inside)."""
    b = delta + (heading - delta + math.pi / 2) % math.pi - math.pi / 2  # nearest: |b - delta| <= pi / 2
    return b - (math.pi if b > hi else 0.0) + (math.pi if b < lo else 0.0)


class Steering:
    """Rate-limited, shortest-way-round steering with a dead zone (CentauroSteering's behaviour).

    State: the commanded steering angles delta (4,) [rad] (0: wheel along pelvis x; CCW about z).
    """

    def __init__(self, g: LegGeometry, rate_max: float = STEER_RATE_MAX, deadzone: float = STEER_DEADZONE,
                 margin: float = STEER_MARGIN) -> None:
        self.g = g
        self.rate_max = float(rate_max)  # [rad/s]
        self.deadzone = float(deadzone)  # [m/s]
        self.lo, self.hi = g.steer_range(margin)
        if np.any(self.hi - self.lo <= np.pi):
            raise ValueError("ankle-yaw ranges narrower than pi: a wheel could not point along every line")
        self.delta = np.clip(np.zeros(len(g.yaw_home)), self.lo, self.hi)
        self._range = list(zip(self.lo.tolist(), self.hi.tolist(), strict=True))
        a0, a1 = STEER_ALIGN
        self._align = (math.cos(a1), math.cos(a0) - math.cos(a1))
        self.moved = True  # whether the last step turned a wheel

    def step(self, v_contact, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Advance by dt [s] toward contact velocities v_contact (4, 2) [m/s] (an array, or per leg (vx, vy)).

        Returns (delta (4,) [rad] steering angles, always within the ankle-yaw limits less the margin;
        v_roll (4,) [m/s] rolling speed of each wheel: s times the contact velocity's component along the
        wheel's current heading, s = 1 once every wheel is within STEER_ALIGN[0] of its target angle, 0 while
        one is more than STEER_ALIGN[1] off, linear in cos(largest error) between: steer first, then drive).
        Below the dead zone (|v_i| < deadzone) a wheel holds its angle (and counts as aligned). (Per wheel on
        plain floats: on four wheels numpy's per-call cost is most of the time.)
        """
        vc = v_contact.tolist() if isinstance(v_contact, np.ndarray) else v_contact
        r, dz2 = self.rate_max * dt, self.deadzone**2
        before = self.delta.tolist()
        delta, err = [], 0.0
        for (vx, vy), d0, (lo, hi) in zip(vc, before, self._range, strict=True):
            target = steering_target(d0, math.atan2(vy, vx), lo, hi) if vx * vx + vy * vy >= dz2 else d0
            d1 = min(max(d0 + min(max(target - d0, -r), r), lo), hi)
            delta.append(d1)
            err = max(err, abs(target - d1))
        self.moved = delta != before
        self.delta = np.array(delta)
        c0, c1 = self._align
        s = min(max((math.cos(err) - c0) / c1, 0.0), 1.0)
        v_roll = [s * (vx * math.cos(d) + vy * math.sin(d)) for (vx, vy), d in zip(vc, delta, strict=True)]
        return self.delta, np.array(v_roll)


def heading_correction(yaw_ref: float, yaw: float, gain: float = HEADING_GAIN,
                       rate_max: float = HEADING_RATE_MAX, deadband: float = HEADING_DEADBAND) -> float:
    """[rad/s] yaw-rate correction gain * (yaw_ref - yaw) (wrapped to (-pi, pi]), within +-rate_max, 0 for
    errors inside the deadband [rad]. yaw_ref, yaw [rad]; gain [1/s]."""
    e = math.remainder(yaw_ref - yaw, 2 * math.pi)
    return 0.0 if abs(e) < deadband else min(max(gain * e, -rate_max), rate_max)


def leg_ik(g: LegGeometry, dz: float) -> np.ndarray:
    """(4, 3) [rad]: hip pitch, knee, ankle pitch that put each wheel contact at its home x, y (pelvis frame)
    and at height -(h_home + dz) below the pelvis, i.e. the pelvis raised by dz [m] over its wheels.

    The three pitch joints are parallel (hip yaw stays at home), so the chain is planar in the plane normal to
    the pitch axis a, with coordinates (u, z), u = e_z x a. The foot (ankle pitch -> contact) keeps its home
    direction (sum of the chain's rotations = 0, so the ankle-yaw axis stays vertical and the wheel does not
    roll); the ankle-pitch joint then sits at A' = C' - (C - A) and thigh (l1) and shank (l2) reach it by the
    law of cosines, knee bent the home way:
        cos beta = (|A' - H|^2 - l1^2 - l2^2) / (2 l1 l2),
        phi_1 = angle(A' - H) - atan2(l2 sin beta, l1 + l2 cos beta) - angle(K - H),
        phi_2 = beta - beta_home, phi_3 = -(phi_1 + phi_2), dq_j = phi_j / pitch_dir_j.
    A height the legs cannot reach is clamped to the stretched / folded leg (|A' - H| within [|l1 - l2|, l1 + l2]).
    """
    a = g.pitch_axis
    ez = np.array([0.0, 0.0, 1.0])
    e1 = np.cross(ez, a)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)

    def plane(p: np.ndarray) -> np.ndarray:  # (4, 3) -> (4, 2) in-plane coordinates (u, z)
        return np.stack([np.einsum("ij,ij->i", p, e1), p[:, 2]], axis=1)

    H, K, A, C = plane(g.hip), plane(g.knee), plane(g.ankle), plane(g.contact)
    T, S = K - H, A - K
    l1, l2 = np.hypot(*T.T), np.hypot(*S.T)
    beta0 = np.arctan2(T[:, 0] * S[:, 1] - T[:, 1] * S[:, 0], np.einsum("ij,ij->i", T, S))
    D = (C - np.array([0.0, dz])) - (C - A) - H
    d = np.clip(np.hypot(*D.T), np.abs(l1 - l2) + 1e-9, l1 + l2 - 1e-9)
    beta = np.sign(beta0) * np.arccos(np.clip((d**2 - l1**2 - l2**2) / (2 * l1 * l2), -1.0, 1.0))
    ang_t = np.arctan2(D[:, 1], D[:, 0]) - np.arctan2(l2 * np.sin(beta), l1 + l2 * np.cos(beta))
    phi1 = _wrap(ang_t - np.arctan2(T[:, 1], T[:, 0]))
    phi2 = beta - beta0
    phi = np.stack([phi1, phi2, -(phi1 + phi2)], axis=1)
    return g.pitch_home + phi / g.pitch_dir


@dataclass(frozen=True)
class LegTargets:
    """One tick's commands of the four wheel-legs."""

    v_contact: np.ndarray  # (4, 2) [m/s] contact-point velocities, pelvis frame
    delta: np.ndarray  # (4,) [rad] steering angles (0 = pelvis x, CCW)
    ankle_yaw: np.ndarray  # (4,) [rad] ankle-yaw joint targets
    wheel_rate: np.ndarray  # (4,) [rad/s] wheel joint velocity targets
    pitch: np.ndarray  # (4, 3) [rad] hip pitch, knee, ankle pitch targets


class Locomotion:
    """Pelvis twist + height offset -> the wheel-legs' joint targets, each tick (the sim's robot-side layer)."""

    def __init__(self, g: LegGeometry, rate_max: float = STEER_RATE_MAX, deadzone: float = STEER_DEADZONE,
                 accel_max: float = TWIST_ACCEL_MAX, yaw_accel_max: float = YAW_ACCEL_MAX) -> None:
        self.g = g
        self.accel_max, self.yaw_accel_max = float(accel_max), float(yaw_accel_max)  # [m/s^2], [rad/s^2]
        self.twist = np.zeros(3)  # (vx [m/s], vy [m/s], wz [rad/s]) realised, after the slew limit
        self.steering = Steering(g, rate_max, deadzone)
        self._dz: float | None = None
        self._pitch = g.pitch_home.copy()
        self._last: tuple[tuple[float, float, float, float], LegTargets] | None = None
        self._r_xy = g.contact[:, :2].tolist()  # the contacts' (x, y) [m] per leg, for the per-tick floats

    def step(self, v: np.ndarray, wz: float, dz: float, dt: float) -> LegTargets:
        """v (2+,) [m/s] planar pelvis velocity (pelvis frame; a third entry, the squat rate, is ignored: the
        caller integrates it into dz), wz [rad/s] yaw rate, dz [m] pelvis height over home, dt [s] tick.
        The twist is first slewed: planar velocity at most accel_max dt per tick (along the change), yaw rate
        at most yaw_accel_max dt."""
        key = (float(v[0]), float(v[1]), float(wz), float(dz))
        if self._last is not None and self._last[0] == key:  # same command, steering settled: same targets
            return self._last[1]
        tw = self.twist
        t0, t1, t2 = tw.tolist()
        dvx, dvy = key[0] - t0, key[1] - t1
        n, lim = float(np.hypot(dvx, dvy)), self.accel_max * dt
        if n > lim:
            dvx, dvy = dvx * (lim / n), dvy * (lim / n)
        a = self.yaw_accel_max * dt
        t0, t1, t2 = t0 + dvx, t1 + dvy, t2 + min(max(key[2] - t2, -a), a)
        tw[:] = (t0, t1, t2)
        vc = _contact_velocity(self._r_xy, t0, t1, t2)
        delta, v_roll = self.steering.step(vc, dt)
        if dz != self._dz:  # the IK only when the height changes
            self._pitch, self._dz = leg_ik(self.g, dz), dz
        t = LegTargets(v_contact=np.array(vc), delta=delta, ankle_yaw=self.g.ankle_yaw(delta),
                       wheel_rate=wheel_rate(self.g, v_roll), pitch=self._pitch)
        settled = not self.steering.moved and (t0, t1, t2) == key[:3]
        self._last = (key, t) if settled else None
        return t


def wheel_rate(g: LegGeometry, v_roll: np.ndarray) -> np.ndarray:
    """(4,) [rad/s] wheel joint rates rolling the contact points at v_roll (4,) [m/s] along their headings."""
    return g.roll_dir * np.asarray(v_roll, float) / g.radius

