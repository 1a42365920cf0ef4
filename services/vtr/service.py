"""The vtr service: on every `state/joints`, publish `vtr`, the arms' state (q, J, hand position) and their VTR and
weights, both arms in one message. With `vtr.blocked_arm`, Eq. 5 reads the VTR weighted by each joint's room to its
limit in the direction the operator commands (`core.vtr.limit_weighted_vtr`); vtr then reads the operator's input,
and in lockstep answers a tick only once that tick's operator input is in (as the controllers do)."""

from __future__ import annotations

import logging

import numpy as np

from locoman.arm.core import rest_posture
from locoman.core import model as rm
from locoman.core.allocation import bimanual_weights
from locoman.core.ellipsoid import manipulability_ellipsoid
from locoman.core.frames import quat_to_rotation, torso_to_pelvis
from locoman.core.vtr import (
    PushStall,
    commanded_sign,
    estimate_beta_max,
    limit_weighted_vtr,
    normalised_vtr,
    reach_weighted_vtr,
    vtr_axes,
)
from locoman.core.weights import VtrThresholds, weights
from locoman.schemas.config import VtrConfig
from locoman.schemas.messages import ArmsState, ArmState, JointState
from locoman.shell.checks import JointStateCheck
from locoman.shell.inputs import OPERATOR_SERVICE, OperatorInputs, OperatorTick, subscribe_operator
from locoman.shell.service import Service

log = logging.getLogger("locoman")

VELOCITY_MIN = 0.005  # [m/s] a velocity input's dead band (vtr.blocked_arm): slower along an axis is no command


class StateIndex:
    """Maps joint names of `state/joints` to indices; rebuilt only when the name list changes."""

    def __init__(self, wanted: dict[str, tuple[str, ...]]) -> None:
        self.wanted = wanted
        self.required = tuple(j for js in wanted.values() for j in js)
        self._names: list[str] | None = None
        self.idx: dict[str, np.ndarray] = {}

    def update(self, names: list[str]) -> str | None:
        if names == self._names:
            return None
        pos = {n: i for i, n in enumerate(names)}
        missing = [j for js in self.wanted.values() for j in js if j not in pos]
        if missing:
            return f"state/joints lacks joints {missing}"
        self.idx = {k: np.array([pos[j] for j in js]) for k, js in self.wanted.items()}
        self._names = list(names)
        return None


class VtrService(Service):
    def setup(self) -> None:
        self.kin = {a: rm.ArmKinematics(a) for a in rm.ARMS}
        self.index = StateIndex({**{a: rm.ARM_JOINTS[a] for a in rm.ARMS}, "torso": rm.TORSO_JOINTS})
        self.check_state = JointStateCheck(self.index.required)
        self.pub = self.publisher(self.keys.vtr)
        self.ell: dict[str, tuple[list, list]] = {}
        self.dt_ns = int(round(self.graph.dt * 1e9))
        self.on_params(self.cfg)
        self.lockstep = self.graph.clock == "lockstep"
        self.ops: OperatorInputs | None = None  # the operator's input (vtr.blocked_arm only)
        self.waiting: JointState | None = None  # lockstep: a state whose operator tick's input is not in yet
        self.stall: dict[str, PushStall] = {}  # per arm ("stall" only)
        # the arm's admittance as the arm controller runs it ("reach"; its launch values: `params/arm` is not followed)
        self.q_eq = {a: rest_posture(self.graph.arm, a) for a in rm.ARMS}
        self.k_arm = {a: np.full(len(rm.ARM_JOINTS[a]), self.graph.arm.K) for a in rm.ARMS}  # [Nm/rad] Eq. 7's K
        if self.cfg.blocked_arm != "off":
            # fresh as the arm controller counts it: the input the arm acts on is the one whose direction counts
            self.ops = OperatorInputs(self.graph.arm.input_timeout_s, self.graph.ingest.arms,
                                      self.graph.operator_tick_ns)
            subscribe_operator(self, self.ops, self._on_operator)
            if (c := self.cfg).blocked_arm == "stall":  # (its latch per arm)
                ing = self.graph.ingest
                f_max = max(ing.k_cam * ing.operator.r_max, 1e-6)  # [N] the operator's largest push (Eq. 9, r_max)
                self.stall = {a: PushStall(c.stall_on * f_max, c.stall_off * f_max, c.stall_speed_mps, c.stall_s,
                                           c.stall_base_s) for a in rm.ARMS}
                log.warning("vtr.blocked_arm = 'stall' is experimental: latched, the base takes the operator's "
                            "whole push and carries the hand on until they ease off; on the standard reaching task it "
                            "costs 11.6 s against 'off' (README, \"The blocked arm\")")
        self.subscribe(self.keys.state_joints, JointState, self._on_state, validate=self._check)

    def on_params(self, new: VtrConfig) -> None:
        self.th = {a: VtrThresholds(d=np.array(new.thresholds[a].d), delta=np.array(new.thresholds[a].delta))
                   for a in rm.ARMS}
        self.beta_max = {}
        if new.normalised:
            for a in rm.ARMS:
                if a in new.beta_max:
                    self.beta_max[a] = np.array(new.beta_max[a])
                else:
                    k = self.kin[a]
                    self.beta_max[a] = estimate_beta_max(lambda q, k=k: k.jacobian(q)[1], k.lower, k.upper,
                                                         n=2000, seed=0)
                    log.info("beta_max[%s] estimated: %s m/rad", a, np.round(self.beta_max[a], 4))

    def _check(self, m: JointState) -> str | None:
        return self.check_state(m) or self.index.update(m.names)

    def on_alive(self, service: str, alive: bool) -> None:
        if self.ops is not None and service == OPERATOR_SERVICE:
            self.ops.on_source(alive)
            self._on_operator()
        super().on_alive(service, alive)

    def on_new_clock(self, stamp_ns: int) -> None:
        if self.ops is not None:
            self.ops.drop_ahead(stamp_ns)
            self.waiting = None
            for x in self.stall.values():
                x.reset()
        super().on_new_clock(stamp_ns)

    def _on_operator(self) -> None:
        """Lockstep: the state waiting for its operator tick's input, answered once that is in."""
        m = self.waiting
        if m is not None and self.ops.ready(rm.ARMS, m.stamp_ns):
            self.waiting = None
            self._answer(m)

    def _blocked_vtr(self, arm: str, J: np.ndarray, beta: np.ndarray, q: np.ndarray, p: np.ndarray,
                     m: JointState, base: tuple[np.ndarray, np.ndarray] | None) -> np.ndarray:
        """The blocked-arm option's beta for `arm` at the tick of state `m` (vtr.blocked_arm), from the operator's
        input of that tick: its direction along x, y, z of torso_2, for "reach" its force, for "stall" its force
        and the hand's position p in torso_2 (where the arm's joints put it), and `base` (torso_2's rotation in world,
        the pelvis position in world: PushStall's base-blocked release). `beta` is Eq. 4's at q."""
        op: OperatorTick = self.ops.tick(arm, m.stamp_ns)
        k, cfg = self.kin[arm], self.cfg
        if cfg.blocked_arm == "stall":
            if op.input != "force":
                self.stall[arm].reset()
                return beta
            # (0 on every axis: an axis whose force passes through 0 does not flip W)
            return np.zeros(3) if self.stall[arm].step(m.stamp_ns / 1e9, op.f, p, base) else beta
        if not op.active or op.input == "none":
            sign = np.zeros(3)
        elif op.input == "force":
            sign = commanded_sign(op.f, cfg.command_min_n)
        else:
            sign = commanded_sign(op.xd, VELOCITY_MIN)
        if cfg.blocked_arm == "reach" and op.input == "force":
            return reach_weighted_vtr(J, q, k.lower, k.upper, op.f, self.q_eq[arm], self.k_arm[arm], sign,
                                      cfg.limit_margin_rad)
        return limit_weighted_vtr(J, q, k.lower, k.upper, sign, cfg.limit_margin_rad)

    def _on_state(self, m: JointState) -> None:
        if self.ops is not None and self.lockstep and not self.ops.ready(rm.ARMS, m.stamp_ns):
            self.waiting = m
            return
        self._answer(m)

    def _answer(self, m: JointState) -> None:
        self.stamp_ns = m.stamp_ns
        q = np.asarray(m.q)
        torso_yaw = float(q[self.index.idx["torso"][0]])
        cfg = self.cfg
        base = None  # torso_2 in world and the pelvis position, for "stall" (once a tick, both arms')
        if self.stall:
            base = (quat_to_rotation(m.pelvis_quat) @ torso_to_pelvis(np.eye(3), torso_yaw), np.asarray(m.pelvis_pos))
        res = {}
        for a in rm.ARMS:
            qa = q[self.index.idx[a]]
            p, J = self.kin[a].jacobian(qa)  # (3,), (3, N) in torso_2
            beta = vtr_axes(J)  # (3,) [m/rad], Eq. 4
            used = beta
            if self.ops is not None:  # the blocked-arm option: the room each joint has the way the hand must go
                used = self._blocked_vtr(a, J, beta, qa, p, m, base)
            used = normalised_vtr(used, self.beta_max[a]) if cfg.normalised else used
            w = weights(used, self.th[a])  # Eq. 5
            res[a] = (qa, p, J, beta, used, w)
        w_obj = bimanual_weights(*(res[a][5] for a in rm.ARMS)).tolist()
        tick = m.stamp_ns // self.dt_ns
        arms = {}
        for a, (qa, p, J, beta, used, w) in res.items():
            # display only: refreshed at a lower rate (on the first tick of each period: ticks may be skipped)
            if a not in self.ell or tick // cfg.ellipsoid_every != self.ell[a][2]:
                radii, axes = manipulability_ellipsoid(J)
                self.ell[a] = (radii.tolist(), axes.tolist(), tick // cfg.ellipsoid_every)
            radii, axes, _ = self.ell[a]
            th = cfg.thresholds[a]
            arms[a] = ArmState(beta=beta.tolist(), beta_used=used.tolist(), w=w.tolist(), d=th.d, delta=th.delta,
                               radii=radii, axes=axes, p_ee=p.tolist(), J=J.tolist(), q=qa.tolist())
        self.pub.send(ArmsState, stamp_ns=m.stamp_ns, arms=arms, w_obj=w_obj, normalised=cfg.normalised,
                      torso_yaw=torso_yaw)
