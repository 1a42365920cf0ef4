"""The arm service, the arm admittance controller of both arms: on each tick's `vtr` (the arms' state; and, in
lockstep, that tick's operator input), publish `cmd/arm` with both arms' command (one message per tick)."""

from __future__ import annotations

import numpy as np

from locoman.schemas.keys import ARMS
from locoman.schemas.messages import ArmCmd, ArmsCommand
from locoman.shell.inputs import NONE, OPERATOR_SERVICE, VtrTicks
from locoman.shell.service import Service

from .core import ArmController


class ArmService(VtrTicks, Service):
    def setup(self) -> None:
        self.ctl = {a: ArmController(a, self.cfg, self.graph.dt) for a in ARMS}
        self.pub = self.publisher(self.keys.cmd_arm)
        self.source_seen = False  # the operator source has been alive
        self.start_ticks()

    def on_params(self, new) -> None:
        for c in self.ctl.values():
            c.set_cfg(new)
        super().on_params(new)

    def on_alive(self, service: str, alive: bool) -> None:
        if service == OPERATOR_SERVICE:
            self.source_seen |= alive
        super().on_alive(service, alive)

    def on_new_clock(self, stamp_ns: int) -> None:
        for c in self.ctl.values():
            c.reset()  # from the posture the new clock measures, at rest
        super().on_new_clock(stamp_ns)

    def _try(self) -> None:
        if (t := self._begin()) is None:
            return
        k, v = t[0], self.vtr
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
