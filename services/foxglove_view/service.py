"""The `foxglove` service: the live graph in Foxglove, through the Foxglove SDK's WebSocket server
(ws://<foxglove.host>:<foxglove.port>, Foxglove's "Foxglove WebSocket" connection, subprotocol
`foxglove.websocket.v1`).

It publishes the topics of `locoman.foxglove_view.entities` (the robot's and the scene's frames, their
geometry, the panel's overlays) at `foxglove.rate_hz`, built by the same code as `locoman export --foxglove`.
Like the panel it reads only the view mirrors (`@view/<stream>`, at most `view_rate_hz` each, DROP
congestion) through depth-1 rings (`locoman.panel.service.Latest`), and only while a client subscribes to one
of its topics: a connected Foxglove app costs the graph what a panel costs it, and none costs nothing. It
sends nothing into the graph. Messages are stamped with the wall clock (Foxglove's live time base).
"""

from __future__ import annotations

import logging
import time

import foxglove
from foxglove.channels import FrameTransformsChannel, SceneUpdateChannel

from locoman.core.errors import LocomanError
from locoman.panel.service import Latest
from locoman.schemas.config import FoxgloveConfig
from locoman.schemas.keys import ARMS
from locoman.schemas.messages import ArmsState, BaseCommand, JointState, OperatorForce, SceneState, arm_views
from locoman.shell.sched import lower_process
from locoman.shell.service import Service

from .entities import GEOMETRY, OVERLAYS, TRANSFORMS, FoxScene, Inputs, world_kinematics

log = logging.getLogger("locoman")
CHANNEL_OF = {TRANSFORMS: FrameTransformsChannel, GEOMETRY: SceneUpdateChannel, OVERLAYS: SceneUpdateChannel}


class FoxgloveError(LocomanError):
    """The Foxglove server cannot serve as configured."""


class FoxgloveService(Service):
    cfg: FoxgloveConfig

    def setup(self) -> None:
        cfg, k, g = self.cfg, self.keys, self.graph
        self.counters.update(lower_process(cfg.nice, cfg.idle))
        self.ctx = foxglove.Context()
        try:
            self.server = foxglove.start_server(name=f"locoman {g.robot}", host=cfg.host, port=cfg.port,
                                                context=self.ctx)
        except Exception as e:  # the SDK raises its own error type for a taken port
            raise FoxgloveError(f"foxglove: cannot serve on {cfg.host}:{cfg.port} ({e}): stop what holds the port, "
                                "or set foxglove.port to another port (0: a free one, printed in the log)") from e
        self.port = self.server.port
        self.counters["port"] = float(self.port)
        log.info("foxglove: ws://%s:%d", cfg.host, self.port)
        self.channels = {t: c(t, context=self.ctx) for t, c in CHANNEL_OF.items()}
        self.fox = FoxScene(world_kinematics(g.sim.scene, g.sim.base), g.panel, ARMS)
        self.st_joints = self._latest(k.state_joints, JointState)
        self.st_scene = self._latest(k.state_scene, SceneState)
        self.st_vtr = self._latest(k.vtr, ArmsState)  # (both arms)
        self.st_force = {a: self._latest(k.operator_force(a), OperatorForce) for a in ARMS}
        self.st_base = self._latest(k.cmd_base, BaseCommand)
        self._fast = (self.st_joints, self.st_scene, self.st_vtr, *self.st_force.values(), self.st_base)
        self._watching = False
        self.frames = 0

    def _per_arm(self) -> dict:
        """arm -> its view of the newest `vtr` (None before one came)."""
        views = arm_views(self.st_vtr.msg) if self.st_vtr.msg is not None else {}
        return {a: views.get(a) for a in ARMS}

    def _latest(self, key: str, tp: type) -> Latest:
        lt = Latest(self, key, tp)
        self._decl.append(lt)
        return lt

    def _watch(self) -> bool:
        """Subscribe the view mirrors while a client subscribes to a topic of ours (and only then)."""
        watch = any(c.has_sinks() for c in self.channels.values())
        if watch != self._watching:
            for lt in self._fast:
                lt.open() if watch else lt.close()
            self._watching = watch
            self.counters["watching"] = float(watch)
        return watch

    def main(self) -> None:
        t_next = time.perf_counter()
        while not self.stop_event.is_set():
            if self._watch():
                for lt in self._fast:
                    lt.take()
                if self.st_joints.fresh:
                    self.st_joints.fresh = False
                    self.stamp_ns = self.st_joints.msg.stamp_ns
                    now = time.time_ns()
                    inp = Inputs(joints=self.st_joints.msg, scene=self.st_scene.msg,
                                 vtr=self._per_arm(), force={a: f.msg for a, f in self.st_force.items()},
                                 base=self.st_base.msg)
                    for topic, msg in self.fox.frame(now, inp):
                        self.channels[topic].log(msg, log_time=now)
                    self.frames += 1
                    self.counters["frames"] = float(self.frames)
            t_next += 1.0 / self.cfg.rate_hz
            late = time.perf_counter() - t_next
            if late > 0:
                t_next = time.perf_counter()
            self.stop_event.wait(max(t_next - time.perf_counter(), 0.0))

    def close(self) -> None:
        if hasattr(self, "server"):
            self.server.stop()
