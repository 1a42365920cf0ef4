"""The base service: on each tick's `vtr` (both arms; and, in lockstep, that tick's operator input), publish
`cmd/base`."""

from __future__ import annotations

import time

import numpy as np

from locoman.core.frames import torso_to_pelvis
from locoman.schemas.graph import BY_NAME, NODES
from locoman.schemas.keys import ARMS, CMD_ARM
from locoman.schemas.messages import BaseCommand, message_type
from locoman.shell.inputs import VtrTicks
from locoman.shell.service import Service

from .core import BaseLimiter, combine, command_dt

ARM_SERVICES = tuple(n.name for n in NODES if n.publishes(CMD_ARM))  # the arm controller(s) (schemas/graph.py)
# what each arm controller publishes (its outputs in schemas/graph.py): their freshness shows it is working
ARM_OUTPUTS = {svc: BY_NAME[svc].outputs for svc in ARM_SERVICES}


class BaseService(VtrTicks, Service):
    def setup(self) -> None:
        self.limiter = BaseLimiter(self.cfg, self.graph.dt)
        self.pub = self.publisher(self.keys.cmd_base)
        self.arms_seen: set[str] = set()
        self.arms_dead: set[str] = set()
        # An arm controller that is alive but does not work (SIGSTOPped, hung: its token stays) is seen by its
        # commands stopping: each one's newest command (its stamp [ns of sim time], when it came [ns, monotonic]).
        # (Before the first subscription: a handler may run before setup returns.)
        self.arm_stamp: dict[str, tuple[int, int]] = {}
        self.start_ticks()
        for svc, outs in ({} if self.lockstep else ARM_OUTPUTS).items():  # (`watch` inputs: real time only)
            for stream in outs:
                # (decoded whole, as its schema says, so what the sim rejects as malformed is rejected here too)
                self.subscribe(f"{self.keys.prefix}/{stream}", message_type(stream),
                               lambda m, s=svc: self._on_arm_cmd(s, m), locked=False)

    def on_params(self, new) -> None:
        self.limiter.set_cfg(new)
        super().on_params(new)

    def on_alive(self, service: str, alive: bool) -> None:
        super().on_alive(service, alive)
        if service in ARM_SERVICES:  # an arm controller seen alive and gone: the base stops until it is back
            if alive:
                self.arms_seen.add(service)
            self.arms_dead = (self.arms_dead - {service}) if alive else (self.arms_dead | ({service} & self.arms_seen))

    def on_estop(self, engaged: bool) -> None:
        if engaged:
            self.limiter.stop_now()

    def _on_arm_cmd(self, svc: str, m) -> None:
        # (the newest received, not the largest stamp: one forged stamp is overwritten by the next command)
        self.arm_stamp[svc] = (m.stamp_ns, time.monotonic_ns())

    def arms_stale(self, k: int) -> set[str]:
        """The arm controllers seen working that have stopped: none of their commands for input_timeout_s, both
        in sim time from tick `k` (either side) and in wall time (a controller that only lags behind the sim on
        a loaded machine still sends: the sim's command expiry deals with its old commands; in lockstep the sim
        waits for it, so the stamps alone would do)."""
        now, lim = time.monotonic_ns(), self.ops.timeout_ns
        return {s for s, (x, rx) in list(self.arm_stamp.items()) if abs(k - x) > lim and now - rx > lim}

    def on_new_clock(self, stamp_ns: int) -> None:
        self.arm_stamp.clear()  # (stamps of the old clock)
        self.limiter.stop_now()  # from rest
        super().on_new_clock(stamp_ns)

    def _try(self) -> None:
        if (t := self._begin()) is None:
            return
        (k, prev), v = t, self.vtr
        dt = command_dt(k, prev, self.graph.dt, self.graph.sim.cmd_timeout_s)
        ops = {a: self.ops.tick(a, k) for a in ARMS}
        for a, op in ops.items():
            if self.ops.driven_but_stale(a, op):
                self.count("operator_stale")
        w = {a: np.asarray(v.arms[a].w) for a in ARMS}
        nu, per = combine(ops, w, self.cfg)
        target = torso_to_pelvis(nu, v.torso_yaw)
        stale = self.arms_stale(k)
        if self.arms_dead or stale:  # the arm controller's share of the motion is gone: stop (within the limits)
            target = np.zeros(3)  # and hold
            self.count("held_ticks")
            if stale:
                self.count("arm_stale_ticks")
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
