"""Base command core: Eq. 11 / 12 per arm, the average over active arms (Sec. IV-B), the rotation from
torso_2 into the pelvis frame, and velocity and acceleration limits. No Zenoh."""

from __future__ import annotations

import numpy as np

from locoman.core.allocation import (
    average_base,
    base_velocity_from_force,
    bimanual_weights,
    object_velocity,
    split_velocity,
)
from locoman.schemas.config import BaseConfig
from locoman.shell.inputs import OperatorTick


def arm_nu(op: OperatorTick, w: np.ndarray, w_obj: np.ndarray, cfg: BaseConfig) -> np.ndarray:
    """The base velocity one arm asks for [m/s], torso_2 frame.

    shared mode: force input -> Eq. 11, nu = K_nu (I - W) f; velocity input -> Eq. 12, nu = (I - W) xd*;
    object input -> Eq. 12 with W of the worse arm (`w_obj`).
    baseline mode: the operator drives the base only with the control point on 'base': x_dot = K_cart f
    (or the commanded velocity), else 0.
    """
    if not op.active:
        return np.zeros(3)
    if op.mode == "baseline":
        if op.control_point != "base":
            return np.zeros(3)
        return object_velocity(op.f, np.asarray(cfg.K_cart)) if op.input == "force" else op.xd.copy()
    if op.input == "force":
        return base_velocity_from_force(w, op.f, np.asarray(cfg.K_nu))
    return split_velocity(w_obj if op.input == "object" else w, op.xd)[1]


def combine(ops: dict[str, OperatorTick], w: dict[str, np.ndarray], cfg: BaseConfig) -> tuple[np.ndarray, dict]:
    """Average of the active arms' nu (Sec. IV-B) [m/s], torso_2; and the per-arm nu. `w` per arm (3,)."""
    w_obj = bimanual_weights(*(w[a] for a in sorted(w)))  # the worse arm, per axis
    per = {a: arm_nu(op, w[a], w_obj, cfg) for a, op in ops.items()}
    active = [per[a] for a, op in ops.items() if op.active]
    if not active:
        return np.zeros(3), per
    if len(active) == 1 or all(op.input == "object" for op in ops.values() if op.active):
        return active[0], per  # one arm; or one object, one velocity: every arm asks the same
    return average_base(*active), per  # both arms (Sec. IV-B)


def command_dt(k_ns: int, last_k_ns: int, dt: float, dt_max: float) -> float:
    """The sim time [s] one base command stands for: from the previous command's tick `last_k_ns` to this one's
    `k_ns` [ns]. Ticks the base skipped (it takes the newest VTR pair; under load it misses some) count, so the
    rate limit a_max holds per second of sim time, not per command: stepped with the tick period instead, a
    base that saw every 6th tick took 6 times as long to stop. At least one tick `dt`, at most `dt_max` [s]
    (the sim's command expiry: after a longer gap the sim has stopped the base itself). The first command
    (last_k_ns < 0): one tick."""
    if last_k_ns < 0:
        return dt
    return min(max((k_ns - last_k_ns) * 1e-9, dt), dt_max)


class BaseLimiter:
    """Per-axis velocity clamp and acceleration (rate) limit, pelvis frame. The output is the command
    actually sent. After an input gap longer than `input_timeout_s` (no command sent for that long: the sim
    has stopped the base), the ramp restarts from rest."""

    def __init__(self, cfg: BaseConfig, dt: float) -> None:
        self.set_cfg(cfg)
        self.dt = dt
        self.v = np.zeros(3)  # [m/s] last command sent
        self.last_ns = -1  # [ns] stamp of the last command sent
        self.restarts = 0  # ramps restarted from rest after a gap

    def set_cfg(self, cfg: BaseConfig) -> None:
        self.v_max = tuple(np.asarray(cfg.v_max, dtype=float).tolist())  # [m/s] per axis
        self.a_max = tuple(np.asarray(cfg.a_max, dtype=float).tolist())  # [m/s^2] per axis
        self.gap_ns = int(cfg.input_timeout_s * 1e9)

    def step(self, target: np.ndarray, dt: float | None = None, stamp_ns: int | None = None) -> tuple[np.ndarray, bool]:
        """The command for `target` [m/s]; `stamp_ns`: the tick it is for (a gap beyond the timeout: from rest).
        On floats, axis by axis (three axes: numpy's per-call cost was most of the time), as numpy's clip would
        compute it: a NaN target gives a NaN command, flagged as limited."""
        dt = self.dt if dt is None else dt
        v = self.v.tolist()
        if stamp_ns is not None:
            if self.last_ns >= 0 and stamp_ns - self.last_ns > self.gap_ns and any(x != 0.0 for x in v):
                v = [0.0, 0.0, 0.0]
                self.restarts += 1
            self.last_ns = stamp_ns
        out, limited = [], False
        for x, vi, hi, am in zip(np.asarray(target, dtype=float).tolist(), v, self.v_max, self.a_max,
                                 strict=True):
            t = -hi if x < -hi else (hi if x > hi else x)
            a = am * dt
            dv = t - vi
            dv = -a if dv < -a else (a if dv > a else dv)
            # the clamp also applies at once to a command above a just-lowered v_max (slowing down is always safe)
            w = vi + dv
            w = -hi if w < -hi else (hi if w > hi else w)
            limited = limited or t != x or w != t
            out.append(w)
        self.v = np.array(out)
        return self.v.copy(), limited

    def stop_now(self) -> None:
        """E-stop, a new clock: zero at once (not rate limited)."""
        self.v = np.zeros(3)
        self.last_ns = -1
