"""The arm service (one per arm): on each tick's `vtr/<arm>` (and, in lockstep, that tick's operator input),
publish `cmd/arm/<arm>`."""

from __future__ import annotations

import numpy as np

from locoman.schemas.graph import NODES
from locoman.schemas.keys import ARMS
from locoman.schemas.messages import ArmCommand, CartesianVelocity, OperatorForce, VtrState
from locoman.shell.checks import check_vtr
from locoman.shell.inputs import NONE, OPERATOR_SERVICE, OperatorInputs
from locoman.shell.service import Service

from .core import ArmController


class ArmService(Service):
    def __init__(self, name: str, graph) -> None:
        super().__init__(name, graph)
        self.arm = self.node.arm if self.node is not None else None  # (schemas/graph.py: one service per arm)
        if self.arm not in ARMS:
            raise ValueError(f"{name!r} is not an arm service of schemas/graph.py (one per arm: "
                             f"{', '.join(n.name for n in NODES if n.arm)})")

    def setup(self) -> None:
        a = self.arm
        self.ctl = ArmController(a, self.cfg, self.graph.dt)
        self.ops = OperatorInputs(self.cfg.input_timeout_s, self.graph.ingest.arms, self.graph.operator_tick_ns)
        self.vtr: VtrState | None = None
        self.last_k = -1
        self.lockstep = self.graph.clock == "lockstep"
        self.pub = self.publisher(self.keys.cmd_arm(a))
        self.source_seen = False  # the operator source has been alive
        self.subscribe(self.keys.vtr(a), VtrState, self._on_vtr, validate=lambda m: check_vtr(m, a))
        self.subscribe(self.keys.operator_force(a), OperatorForce, self._on_op,
                       validate=lambda m: None if m.arm == a else f"arm {m.arm} on the {a} key")
        self.subscribe(self.keys.operator_velocity(a), CartesianVelocity,
                       lambda m: self._on_op(m, velocity=True))
        self.subscribe(self.keys.operator_object_velocity, CartesianVelocity,
                       lambda m: self._on_op(m, obj=True))

    def on_params(self, new) -> None:
        self.ctl.set_cfg(new)
        self.ops.timeout_ns = int(new.input_timeout_s * 1e9)

    def on_alive(self, service: str, alive: bool) -> None:
        if service == OPERATOR_SERVICE:
            self.source_seen |= alive
            self.ops.on_source(alive)
            self._try()

    def on_new_clock(self, stamp_ns: int) -> None:
        self.ctl.reset()  # from the posture the new clock measures, at rest
        self.ops.drop_ahead(stamp_ns)
        self.last_k = -1

    def _on_vtr(self, m: VtrState) -> None:
        self.vtr = m
        self._try()

    def _on_op(self, m, velocity: bool = False, obj: bool = False) -> None:
        if obj:
            self.ops.on_object(m)
        elif velocity:
            self.ops.on_velocity(self.arm, m)
        else:
            self.ops.on_force(m)
        if self.lockstep:
            self._try()

    def _try(self) -> None:
        v = self.vtr
        if v is None or v.stamp_ns <= self.last_k:
            return
        k = v.stamp_ns
        if self.lockstep and not self.ops.ready((self.arm,), k):
            return
        op = self.ops.tick(self.arm, k)
        w = np.asarray(v.w_obj if op.input == "object" else v.w)  # object: the worse arm's W
        self.last_k = k
        self.stamp_ns = k
        # an operator source that died or went stale: hold the posture (zero velocity), not relax toward q_eq
        held = self.source_seen and op is NONE
        if held:
            self.count("held_ticks")
        out = self.ctl.step(np.asarray(v.q), np.asarray(v.J), w, op, self.estopped or held)
        self.pub.send(ArmCommand, stamp_ns=k, arm=self.arm, names=list(self.ctl.names), q_ref=out.q_ref.tolist(),
                      qd_ref=out.qd_ref.tolist(), f_in=out.f_in.tolist(), f_arm=out.f_arm.tolist(),
                      xd_in=out.xd_in.tolist(), xd_arm=out.xd_arm.tolist(), w=out.w.tolist(), input=out.input,
                      limited=out.limited, estop=self.estopped, origin_ns=op.origin_ns)
