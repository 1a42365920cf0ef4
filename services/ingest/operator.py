"""A modelled operator: a person driving the hand toward targets through a displacement r (Eq. 9 input).

The person sees the hand with a reaction delay, holds a displacement proportional to the remaining error
but never more than `r_max`, with tracking noise; the random stream is seeded. In baseline mode (the paper's
comparison, Fig. 6) the person must switch the control point by hand: when the hand stalls short of the
target (`switch_rule = "stall"`), or as soon as they see the target beyond the arm's reach (`"anticipate"`: the
best case for the baseline), they switch to locomotion (taking `switch_s` with no input), drive the base
toward the target until it is within `base_reach_m`, and switch back. Pure: no Zenoh, no I/O.

The displacement, with e the perceived error (target - delayed hand; planar while driving the base)::

    r_i(t) = r_i(t - dt) + dt * rate_gain * dz(e)            (the person keeps moving toward the goal)
    r      = sat(gain * e + r_i, r_max)                      (driving the base: base_gain * e, no r_i)
    |r(t) - r(t - dt)| <= speed_max * dt                     (a person's hand has a limited speed)
    out    = r + N(0, noise_m^2 I)

with dz the radial dead zone of `dead_band_m` (an error a person does not see is not corrected: no limit
cycle smaller than that). With `rate_gain = 0` and `speed_max = 0` (the defaults) this is the plain
proportional operator. The integral part is how a person drags a spring-loaded "marionette" (TPO, Eq. 7:
the arm springs back toward q_eq, so a held displacement holds an offset): they move their own hand until the
robot's hand is where they want it and hold it there; it is anti-windup clipped to r_max, and reset when the
control point changes (a new grab).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from locoman.core.filters import dead_zone
from locoman.schemas.config import OperatorModelConfig

SPEED_WINDOW_S = 0.1  # [s] the person judges the hand's speed over this much of what they see


@dataclass(frozen=True)
class OperatorOutput:
    r: np.ndarray  # (3,) [m] world frame displacement
    control_point: str  # "ee" | "base"
    tracking: bool
    target: int  # index of the current target
    reached: int  # targets reached so far


class ModelledOperator:
    def __init__(self, cfg: OperatorModelConfig, targets: list[np.ndarray], mode: str, seed: int,
                 loop: bool = True, dwell_s: list[float | None] | None = None,
                 tolerance_m: list[float | None] | None = None) -> None:
        """dwell_s, tolerance_m: per target (None: the config's), e.g. a via point passed without a dwell."""
        if not targets:
            raise ValueError("the modelled operator needs at least one target")
        self.cfg = cfg
        self.targets = [np.asarray(t, dtype=float) for t in targets]
        self.dwell = list(dwell_s) if dwell_s is not None else [None] * len(self.targets)
        self.tol = list(tolerance_m) if tolerance_m is not None else [None] * len(self.targets)
        if len(self.dwell) != len(self.targets) or len(self.tol) != len(self.targets):
            raise ValueError("dwell_s and tolerance_m need one value (or None) per target")
        self.mode = mode
        self.loop = loop
        self.rng = np.random.default_rng(seed)
        self.pending: deque[tuple[float, np.ndarray]] = deque()  # samples not perceived yet (t, hand)
        self.seen: deque[tuple[float, np.ndarray]] = deque()  # perceived samples, the last SPEED_WINDOW_S
        self.i = 0
        self.reached = 0
        self.control_point = "ee"
        self.switches = 0
        self._dwell_since: float | None = None
        self._stall_since: float | None = None
        self._switch_until: float | None = None
        self._switch_to = "ee"
        self.done = False
        self.r_i = np.zeros(3)  # [m] integral part of the displacement
        self.r_prev = np.zeros(3)  # [m] the displacement held at the previous step (before noise)
        self._t_prev: float | None = None

    def _observed(self, t: float, hand: np.ndarray, rest: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """The hand (and rest) positions the person perceives, reaction_s late, and the hand's perceived speed
        [m/s] over the last SPEED_WINDOW_S of what is perceived (never from samples not yet perceived)."""
        self.pending.append((t, np.stack([hand, rest])))
        t_seen = t - self.cfg.reaction_s + 1e-9  # (the tolerance absorbs rounding of t)
        while self.pending and self.pending[0][0] <= t_seen:
            self.seen.append(self.pending.popleft())
        if not self.seen:  # before the first reaction time: the hand as it was at the start
            p = self.pending[0][1]
            return p[0], p[1], 0.0
        while len(self.seen) > 1 and self.seen[1][0] <= t_seen - SPEED_WINDOW_S:
            self.seen.popleft()
        (t0, p0), (t1, p1) = self.seen[0], self.seen[-1]
        speed = float(np.linalg.norm(p1[0] - p0[0]) / (t1 - t0)) if t1 > t0 else 0.0
        return p1[0], p1[1], speed

    def step(self, t: float, hand: np.ndarray, pressed: bool = False, rest: np.ndarray | None = None
             ) -> OperatorOutput:
        """t [s] sim time, hand (3,) [m] world; pressed: the current target reports a press; rest (3,) [m] world:
        where the hand would be at rest with the base where it is (None: the hand). Driving the base, the person
        steers the rest point toward the target (they judge how far the robot is from it, not the stretched
        hand)."""
        c = self.cfg
        obs, rest_obs, speed = self._observed(t, hand, hand if rest is None else rest)
        dt = 0.0 if self._t_prev is None else max(t - self._t_prev, 0.0)
        self._t_prev = t
        if self.done:
            self._hold_still()
            return OperatorOutput(np.zeros(3), self.control_point, True, self.i, self.reached)
        tgt = self.targets[self.i]
        err = tgt - obs
        dist = float(np.linalg.norm(err))
        # target handling: reached (or pressed) -> dwell -> next
        tol = c.tolerance_m if self.tol[self.i] is None else self.tol[self.i]
        dwell = c.dwell_s if self.dwell[self.i] is None else self.dwell[self.i]
        if dist < tol or pressed:
            if self._dwell_since is None:
                self._dwell_since = t
            if t - self._dwell_since >= dwell:
                self.reached += 1
                self._dwell_since = None
                self._stall_since = None
                if self.i + 1 < len(self.targets) or self.loop:
                    self.i = (self.i + 1) % len(self.targets)
                else:
                    self.done = True
                if self.control_point != "ee":
                    self._begin_switch(t, "ee")
        else:
            self._dwell_since = None
        # switching the control point takes time, with no input meanwhile
        if self._switch_until is not None:
            if t < self._switch_until:
                self._hold_still()
                return OperatorOutput(np.zeros(3), self.control_point, True, self.i, self.reached)
            self.control_point = self._switch_to
            self._switch_until = None
            self.switches += 1
        err_rest = self.targets[self.i] - rest_obs
        if self.control_point == "base":
            err = err_rest
        if self.mode == "baseline":
            self._baseline_rule(t, err, dist, speed, err_rest)
            if self._switch_until is not None and t < self._switch_until:  # just began switching: let go
                self._hold_still()
                return OperatorOutput(np.zeros(3), self.control_point, True, self.i, self.reached)
        r = self.displacement(err, dt)
        r = r + self.rng.normal(0.0, c.noise_m, 3) if c.noise_m > 0 else r
        return OperatorOutput(r, self.control_point, True, self.i, self.reached)

    def displacement(self, err: np.ndarray, dt: float) -> np.ndarray:
        """The displacement the person holds for a perceived error `err` (3,) [m] (module docstring), before
        noise; `dt` [s] since the previous step."""
        c = self.cfg
        e = err.copy()
        if self.control_point == "base":
            e[2] = 0.0  # the base drives in the plane
            r = (c.base_gain or c.gain) * e
        else:
            if c.rate_gain > 0:
                self.r_i += dt * c.rate_gain * dead_zone(e, c.dead_band_m)
            r = c.gain * e + self.r_i
        n = float(np.linalg.norm(r))
        if n > c.r_max:
            r *= c.r_max / n
            if self.control_point != "base" and c.rate_gain > 0:
                self.r_i = r - c.gain * e  # anti-windup: the integral part holds at the bound
        if c.speed_max > 0 and dt > 0:
            dr = r - self.r_prev
            m = float(np.linalg.norm(dr))
            if m > c.speed_max * dt:
                r = self.r_prev + dr * (c.speed_max * dt / m)
                if self.control_point != "base" and c.rate_gain > 0:
                    self.r_i = r - c.gain * e
        self.r_prev = r
        return r

    def _hold_still(self) -> None:
        """No input (switching, done): the person lets go; the next grab starts from r = 0."""
        self.r_i = np.zeros(3)
        self.r_prev = np.zeros(3)

    def _begin_switch(self, t: float, to: str) -> None:
        self._switch_until = t + self.cfg.switch_s
        self._switch_to = to

    def _baseline_rule(self, t: float, err: np.ndarray, dist: float, speed: float, err_rest: np.ndarray) -> None:
        """When the person switches the control point: to the base on a stall (and, with switch_rule "anticipate",
        as soon as the target is seen farther than reach_m from the hand's rest point in the floor plane); back
        to the hand once the target is within base_reach_m of the rest point."""
        c = self.cfg
        if self._switch_until is not None:
            return
        if self.control_point == "ee" and c.switch_rule == "anticipate" and \
                float(np.linalg.norm(err_rest[:2])) > c.reach_m:
            self._stall_since = None
            self._begin_switch(t, "base")
        elif self.control_point == "ee":
            pushing = float(np.linalg.norm(self.r_prev)) >= c.stall_push * c.r_max * (1 - 1e-9)
            tol = c.tolerance_m if self.tol[self.i] is None else self.tol[self.i]
            stalled = speed < c.stall_speed and dist > tol and pushing
            if stalled:
                self._stall_since = t if self._stall_since is None else self._stall_since
                if t - self._stall_since >= c.stall_s:
                    self._stall_since = None
                    self._begin_switch(t, "base")
            else:
                self._stall_since = None
        elif float(np.linalg.norm(err[:2])) < c.base_reach_m:
            self._begin_switch(t, "ee")
