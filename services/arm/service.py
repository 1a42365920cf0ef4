"""The arm service, the arm admittance controller of both arms: on each tick's `vtr` (the arms' state; and, in
lockstep, that tick's operator input), publish `cmd/arm` with both arms' command (one message per tick)."""

from __future__ import annotations

import numpy as np

from locoman.schemas.keys import ARMS
from locoman.schemas.messages import ArmCmd, ArmsCommand, ArmsState, CartesianVelocity, OperatorForce
from locoman.shell.checks import check_arms_state
from locoman.shell.inputs import NONE, OPERATOR_SERVICE, OperatorInputs
from locoman.shell.service import Service

from .core import ArmController


class ArmService(Service):
    def setup(self) -> None:
        self.ctl = {a: ArmController(a, self.cfg, self.graph.dt) for a in ARMS}
        self.ops = OperatorInputs(self.cfg.input_timeout_s, self.graph.ingest.arms, self.graph.operator_tick_ns)
        self.vtr: ArmsState | None = None
        self.last_k = -1
        self.lockstep = self.graph.clock == "lockstep"
        self.pub = self.publisher(self.keys.cmd_arm)
        self.source_seen = False  # the operator source has been alive
        self.subscribe(self.keys.vtr, ArmsState, self._on_vtr, validate=check_arms_state)
        for a in ARMS:
            self.subscribe(self.keys.operator_force(a), OperatorForce, self._on_op,
                           validate=lambda m, a=a: None if m.arm == a else f"arm {m.arm} on the {a} key")
            self.subscribe(self.keys.operator_velocity(a), CartesianVelocity, lambda m, a=a: self._on_op(m, arm=a))
        self.subscribe(self.keys.operator_object_velocity, CartesianVelocity, lambda m: self._on_op(m, obj=True))

    def on_params(self, new) -> None:
        for c in self.ctl.values():
            c.set_cfg(new)
        self.ops.timeout_ns = int(new.input_timeout_s * 1e9)

    def on_alive(self, service: str, alive: bool) -> None:
        if service == OPERATOR_SERVICE:
            self.source_seen |= alive
            self.ops.on_source(alive)
            self._try()

    def on_new_clock(self, stamp_ns: int) -> None:
        for c in self.ctl.values():
            c.reset()  # from the posture the new clock measures, at rest
        self.ops.drop_ahead(stamp_ns)
        self.last_k = -1

    def _on_vtr(self, m: ArmsState) -> None:
        self.vtr = m
        self._try()

    def _on_op(self, m, arm: str | None = None, obj: bool = False) -> None:
        if obj:
            self.ops.on_object(m)
        elif arm is not None:
            self.ops.on_velocity(arm, m)
        else:
            self.ops.on_force(m)
        if self.lockstep:
            self._try()

    def _try(self) -> None:
        v = self.vtr
        if v is None or v.stamp_ns <= self.last_k:
            return
        k = v.stamp_ns
        if self.lockstep and not self.ops.ready(ARMS, k):
            return
        self.last_k = k
        self.stamp_ns = k
        arms = {}
        for a in ARMS:
            op = self.ops.tick(a, k)
            if self.ops.driven_but_stale(a, op):
                self.count("operator_stale")
            va = v.arms[a]
            w = np.asarray(v.w_obj if op.input == "object" else va.w)  # object: the worse arm's W
            # an operator source that died or went stale: hold the posture (zero velocity), not relax toward q_eq
            held = self.source_seen and op is NONE
            if held:
                self.count(f"held_ticks/{a}")
            out = self.ctl[a].step(np.asarray(va.q), np.asarray(va.J), w, op, self.estopped or held)
            arms[a] = ArmCmd(q_ref=out.q_ref.tolist(), qd_ref=out.qd_ref.tolist(), f_in=out.f_in.tolist(),
                             f_arm=out.f_arm.tolist(), xd_in=out.xd_in.tolist(), xd_arm=out.xd_arm.tolist(),
                             w=out.w.tolist(), input=out.input, limited=out.limited, origin_ns=op.origin_ns)
        self.pub.send(ArmsCommand, stamp_ns=k, arms=arms, estop=self.estopped)
