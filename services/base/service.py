"""The base service: on each tick's `vtr` (both arms; and, in lockstep, that tick's operator input), publish
`cmd/base`."""

from __future__ import annotations

import numpy as np

from locoman.schemas.graph import NODES
from locoman.schemas.keys import ARMS, CMD_ARM
from locoman.schemas.messages import ArmsState, BaseCommand, CartesianVelocity, OperatorForce
from locoman.shell.checks import check_arms_state
from locoman.shell.inputs import OPERATOR_SERVICE, OperatorInputs
from locoman.shell.service import Service

from .core import BaseLimiter, combine, command_dt, torso_to_pelvis

ARM_SERVICES = tuple(n.name for n in NODES if n.publishes(CMD_ARM))  # the arm controller(s) (schemas/graph.py)


class BaseService(Service):
    def setup(self) -> None:
        self.ops = OperatorInputs(self.cfg.input_timeout_s, self.graph.ingest.arms, self.graph.operator_tick_ns)
        self.limiter = BaseLimiter(self.cfg, self.graph.dt)
        self.vtr: ArmsState | None = None
        self.last_k = -1
        self.lockstep = self.graph.clock == "lockstep"
        self.pub = self.publisher(self.keys.cmd_base)
        self.arms_seen: set[str] = set()
        self.arms_dead: set[str] = set()
        self.subscribe(self.keys.vtr, ArmsState, self._on_vtr, validate=check_arms_state)
        for a in ARMS:
            self.subscribe(self.keys.operator_force(a), OperatorForce, self._on_force,
                           validate=lambda m, a=a: None if m.arm == a else f"arm {m.arm} on the {a} key")
            self.subscribe(self.keys.operator_velocity(a), CartesianVelocity,
                           lambda m, a=a: (self.ops.on_velocity(a, m), self._try()))
        self.subscribe(self.keys.operator_object_velocity, CartesianVelocity,
                       lambda m: (self.ops.on_object(m), self._try()))

    def on_params(self, new) -> None:
        self.limiter.set_cfg(new)
        self.ops.timeout_ns = int(new.input_timeout_s * 1e9)

    def on_alive(self, service: str, alive: bool) -> None:
        if service == OPERATOR_SERVICE:
            self.ops.on_source(alive)
            self._try()
        if service in ARM_SERVICES:  # an arm controller seen alive and gone: the base stops until it is back
            if alive:
                self.arms_seen.add(service)
            self.arms_dead = (self.arms_dead - {service}) if alive else (self.arms_dead | ({service} & self.arms_seen))

    def on_estop(self, engaged: bool) -> None:
        if engaged:
            self.limiter.stop_now()

    def on_new_clock(self, stamp_ns: int) -> None:
        self.limiter.stop_now()  # from rest
        self.ops.drop_ahead(stamp_ns)
        self.last_k = -1

    def _on_vtr(self, m: ArmsState) -> None:
        self.vtr = m
        self._try()

    def _on_force(self, m: OperatorForce) -> None:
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
        dt = command_dt(k, self.last_k, self.graph.dt, self.graph.sim.cmd_timeout_s)
        self.last_k = k
        self.stamp_ns = k
        ops = {a: self.ops.tick(a, k) for a in ARMS}
        for a, op in ops.items():
            if self.ops.driven_but_stale(a, op):
                self.count("operator_stale")
        w = {a: np.asarray(v.arms[a].w) for a in ARMS}
        nu, per = combine(ops, w, self.cfg)
        target = torso_to_pelvis(nu, v.torso_yaw)
        if self.arms_dead:  # the arm controller's share of the motion is gone: stop (within the limits) and hold
            target = np.zeros(3)
            self.count("held_ticks")
        if self.estopped:
            self.limiter.stop_now()
            v, limited = np.zeros(3), False
        else:
            v, limited = self.limiter.step(target, dt, stamp_ns=k)  # (after an input gap: from rest)
            self.counters["ramp_restarts"] = self.limiter.restarts
        origin = max((op.origin_ns for op in ops.values() if op.active), default=0)
        self.pub.send(BaseCommand, stamp_ns=k, v=v.tolist(), wz=0.0, nu=nu.tolist(),
                      nu_arm={a: x.tolist() for a, x in per.items()}, limited=limited, estop=self.estopped,
                      origin_ns=origin)
