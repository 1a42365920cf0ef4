"""Arm controller core, no Zenoh: one tick from (measured q, J, W, operator input) to the joint reference
actually sent, with the joint position and velocity limits enforced here, at the source of the command."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from locoman.core import model as rm
from locoman.core.admittance import AdmittanceParams, admittance_floats, hold_lead_floats
from locoman.core.allocation import arm_torque
from locoman.core.dls import DlsParams, cartesian_mode_step, held_rotation_rate
from locoman.schemas.config import ArmConfig
from locoman.shell.inputs import OperatorTick


@dataclass(frozen=True)
class ArmOut:
    q_ref: np.ndarray  # (N,) [rad]
    qd_ref: np.ndarray  # (N,) [rad/s]
    w: np.ndarray  # (3,) weight applied
    f_in: np.ndarray  # (3,) [N]
    f_arm: np.ndarray  # (3,) [N] W f (Eq. 10)
    xd_in: np.ndarray  # (3,) [m/s]
    xd_arm: np.ndarray  # (3,) [m/s] W xd* (Eq. 12)
    input: str
    limited: bool


def effective_weight(op: OperatorTick, w: np.ndarray) -> np.ndarray:
    """W used by the arm: the VTR weight in shared mode; in baseline mode all (control point on the hand)
    or nothing (control point on the base)."""
    if op.mode == "baseline":
        return np.ones(3) if op.control_point == "ee" else np.zeros(3)
    return w


def rest_posture(cfg: ArmConfig, arm: str) -> np.ndarray:
    """q_eq of Eq. 7 for `arm` (its joints in the model's order) [rad]: the graph's `arm.q_eq`, else the model's
    home pose, within the joint limits. ValueError for a wrong number of values."""
    names = rm.ARM_JOINTS[arm]
    lo, hi, _ = rm.joint_limits(names)
    home = rm.home_q()
    q_eq = cfg.q_eq.get(arm) or [home[j] for j in names]
    if len(q_eq) != len(names):
        raise ValueError(f"q_eq for {arm} needs {len(names)} values, got {len(q_eq)}")
    return np.clip(np.asarray(q_eq, dtype=float), lo, hi)


class ArmController:
    def __init__(self, arm: str, cfg: ArmConfig, dt: float) -> None:
        self.arm = arm
        self.names = rm.ARM_JOINTS[arm]
        lo, hi, vmax = rm.joint_limits(self.names)
        self.dt = dt
        self.lower, self.upper = lo, hi
        self.set_cfg(cfg, vmax)
        self.q_ref: np.ndarray | None = None
        self.qd_ref = np.zeros(len(self.names))
        self.kin: rm.ArmKinematics | None = None  # built on the first object input (cfg.object_hold_gain > 0)
        self.R_hold: np.ndarray | None = None  # the hand's rotation (torso_2) where its object hold began

    def reset(self) -> None:
        """Start over from the next measured posture (bumpless), at rest: a new sim clock."""
        self.q_ref = None
        self.qd_ref = np.zeros(len(self.names))
        self.R_hold = None

    def set_cfg(self, cfg: ArmConfig, vmax: np.ndarray | None = None) -> None:
        """Validate and take new gains (raises InvalidParameter, e.g. for an unstable dt)."""
        if vmax is None:
            vmax = rm.joint_limits(self.names)[2]
        n = len(self.names)
        self.params = AdmittanceParams(m=np.full(n, cfg.M), k=np.full(n, cfg.K), d=np.full(n, cfg.D), dt=self.dt,
                                       lower=self.lower, upper=self.upper, vmax=vmax * cfg.vel_scale, safety=0.5)
        self.q_eq = rest_posture(cfg, self.arm)
        self.q_eq_f = self.q_eq.tolist()
        self.dls = DlsParams(lambda_max=cfg.dls_damping, eps=cfg.dls_eps)
        self.cfg = cfg

    def _hold(self, holding: bool) -> tuple[np.ndarray, np.ndarray] | None:
        """Two hands holding an object (object input): the task rows that hold the hand's orientation where the
        hold began, at the commanded posture q_ref; None when not holding or with the hold off
        (arm.object_hold_gain 0)."""
        if not holding or self.cfg.object_hold_gain <= 0:
            self.R_hold = None
            return None
        if self.kin is None:
            self.kin = rm.ArmKinematics(self.arm)
        R, Jw = self.kin.rotation(self.q_ref)
        if self.R_hold is None:
            self.R_hold = R
        return Jw, held_rotation_rate(R, self.R_hold, self.cfg.object_hold_gain)

    def step(self, q: np.ndarray, J: np.ndarray, w: np.ndarray, op: OperatorTick, estop: bool) -> ArmOut:
        """One tick. With object input the hand's orientation is held (`_hold`); the hold starts over whenever
        the input is not an object."""
        if self.q_ref is None:  # bumpless start from the measured posture
            self.q_ref = np.clip(q, self.lower, self.upper)
        z3 = np.zeros(3)
        if estop:
            self.qd_ref[:] = 0.0
            return ArmOut(self.q_ref.copy(), self.qd_ref.copy(), np.asarray(w), z3, z3, z3, z3, "none", False)
        W = effective_weight(op, np.asarray(w))
        hold = self._hold(op.input == "object" and op.active)
        prev, q_f = self.q_ref.tolist(), q.tolist()
        if op.input in ("velocity", "object") and op.active:
            c = cartesian_mode_step(J, W, op.xd, self.q_ref, self.dt, self.params.lower, self.params.upper,
                                    self.params.vmax, self.dls, hold)  # Eq. 12 + DLS + limits (+ the hold)
            q_ref, qd_ref, limited = c.joints.q_ref.tolist(), c.joints.qd_ref.tolist(), c.joints.limited
            xd_arm = c.xdot
            f_in = f_arm = z3
            xd_in = op.xd
        else:
            f_in = op.f if op.active else z3
            f_arm = W * f_in  # Eq. 10: tau = J^T W f
            tau = arm_torque(J, W, f_in)
            # Eq. 7 with the limits, on floats (over arrays: about 20 numpy calls, most of the arm's tick)
            q_ref, qd_ref, lo, hi, vel = admittance_floats(self.params, prev, self.qd_ref.tolist(), q_f, self.q_eq_f,
                                                           tau.tolist())
            limited = any(lo) or any(hi) or any(vel)
            xd_in = xd_arm = z3
        held = hold_lead_floats(q_ref, qd_ref, prev, q_f, self.cfg.lead_max_rad)  # (no windup at a contact)
        self.q_ref, self.qd_ref = np.array(q_ref), np.array(qd_ref)
        return ArmOut(self.q_ref, self.qd_ref, W, f_in, f_arm, xd_in, xd_arm, op.input if op.active else "none",
                      limited or held is not None)
