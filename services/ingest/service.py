"""The ingest service: on every `state/joints` tick, turn the operator source into `operator/<arm>/force`
(Eq. 9, f = k_cam s(r), expressed in torso_2) for every arm, and publish `mode`."""

from __future__ import annotations

import logging
import tomllib
from pathlib import Path

import numpy as np

from locoman.core.filters import OperatorForce as ForceFilter
from locoman.core.world import WorldKinematics
from locoman.schemas.keys import ARMS
from locoman.schemas.messages import JointState, ModeState, OperatorForce, OperatorRaw, SceneState
from locoman.shell.service import Service

from .operator import ModelledOperator
from .sources import LOST, FileSource, LatestSource, Raw, UdpSource

log = logging.getLogger("locoman")


def script_targets(path: str, wk: WorldKinematics, arms: list[str]) -> dict[str, list[np.ndarray]]:
    """Targets per arm [m, world]: from a TOML script (`[[targets]] arm=..., body=... | pos=[...]`), or by
    default the scene's buttons (`button_*` bodies) in order, for the first driven arm."""
    out: dict[str, list[np.ndarray]] = {a: [] for a in arms}
    if path:
        data = tomllib.loads(Path(path).read_text())
        for i, t in enumerate(data.get("targets", [])):
            arm = t.get("arm", arms[0])
            if arm not in out:
                raise ValueError(f"{path}: target {i} is for arm {arm!r}, not one the operator drives {arms}")
            if "pos" in t:
                out[arm].append(np.asarray(t["pos"], dtype=float))
            elif "body" in t:
                out[arm].append(wk.body_pose(t["body"])[0])
            else:
                raise ValueError(f"{path}: target {i} needs 'pos' or 'body'")
    else:
        m = wk.m
        names = sorted(m.body(i).name for i in range(m.nbody) if m.body(i).name.startswith("button_"))
        out[arms[0]] = [wk.body_pose(n)[0] for n in names]
    return out


class IngestService(Service):
    def setup(self) -> None:
        cfg = self.cfg
        self.wk = WorldKinematics()
        self.filters = {a: self._filter() for a in ARMS}
        self.pub = {a: self.publisher(self.keys.operator_force(a)) for a in ARMS}
        self.pub_mode = self.publisher(self.keys.mode, express=False)
        self.cp = {a: "ee" for a in ARMS}
        self.switches = 0
        self.pressed: list[bool] = []
        self.models: dict[str, ModelledOperator] = {}
        self.source = None
        if cfg.source == "script":
            targets = script_targets(cfg.script, self.wk, cfg.arms)
            self.models = {a: ModelledOperator(cfg.operator, ts, cfg.mode, cfg.seed + i, cfg.loop)
                           for i, (a, ts) in enumerate(targets.items()) if ts}
            self.subscribe(self.keys.state_scene, SceneState, self._on_scene)
        elif cfg.source == "file":
            self.source = FileSource(cfg.file, cfg.loop)
        elif cfg.source == "udp":
            self.source = UdpSource(cfg.udp_host, cfg.udp_port, cfg.tracking_timeout_s, self._udp_reject)
            self.counters["udp_port"] = self.source.port
        # `operator/<arm>/raw` (the panel's drag handle, other devices) is always accepted: while it is fresh
        # and tracking it overrides the configured source for that arm; with source = "zenoh" it is the source.
        self.live = LatestSource(cfg.tracking_timeout_s)
        if cfg.source == "zenoh":
            self.source = self.live
        for a in ARMS:
            self.subscribe(self.keys.operator_raw(a), OperatorRaw, lambda m, a=a: self._on_raw(a, m), locked=False)
        self.subscribe(self.keys.state_joints, JointState, self._on_state,
                       validate=lambda m: None if len(m.q) == len(m.names) else "names and q differ in length")

    def _filter(self) -> ForceFilter:
        fc = self.cfg.filter
        return ForceFilter(self.cfg.k_cam, self.graph.dt, fc.bandwidth_hz, fc.damping, fc.dead_zone_m)

    def on_params(self, new) -> None:
        old = self.cfg
        self.cfg = new
        if (new.k_cam, new.filter) != (old.k_cam, old.filter):
            self.filters = {a: self._filter() for a in ARMS}
        self._mode_dirty = new.mode != old.mode
        for m in self.models.values():
            m.mode = new.mode
            m.cfg = new.operator

    def _udp_reject(self, err: str) -> None:
        self.count("udp_rejected")
        self.last_error = f"udp: {err}"[:300]

    def _on_scene(self, m: SceneState) -> None:
        self.pressed = list(m.buttons)

    def _on_raw(self, arm: str, m: OperatorRaw) -> None:
        self.live.put(arm, Raw(np.asarray(m.r), m.tracking, m.control_point))

    def _raw(self, arm: str, t: float) -> Raw:
        live = self.live.get(arm, t)
        if live.tracking:
            self.count("live_ticks")
            return live
        if arm not in self.cfg.arms:
            return LOST
        if self.models:
            op = self.models.get(arm)
            if op is None:
                return LOST
            i = op.i
            pressed = bool(self.pressed[i]) if i < len(self.pressed) else False
            o = op.step(t, self.wk.ee_pos(arm), pressed)
            return Raw(o.r, o.tracking, o.control_point)
        if self.source is None:
            return LOST
        return self.source.get(arm, t)

    def _on_state(self, m: JointState) -> None:
        self.stamp_ns = k = m.stamp_ns
        self.wk.set_state(m.names, m.q, m.pelvis_pos, m.pelvis_quat)
        R = self.wk.R_world_torso()  # (3, 3) torso_2 -> world
        t = k / 1e9
        changed = False
        live = [a for a in ARMS if a not in self.cfg.arms and self.live.get(a, t).tracking]
        for a in (*self.cfg.arms, *live):  # the arms the operator drives (and any a device drives now)
            raw = self._raw(a, t)
            flt = self.filters[a]
            if raw.tracking:
                f = R.T @ flt.step(raw.r)  # Eq. 9 in world, expressed in torso_2 [N]
            else:
                flt.reset()
                f = np.zeros(3)
            if raw.control_point != self.cp[a]:
                self.cp[a] = raw.control_point
                self.switches += 1
                changed = True
            self.pub[a].send(OperatorForce, stamp_ns=k, arm=a, f=np.clip(f, -1000, 1000).tolist(),
                             tracking=raw.tracking, mode=self.cfg.mode, control_point=raw.control_point,
                             input="force")
        heartbeat = k % 100_000_000 < self.graph.dt * 1e9  # and at 10 Hz
        if changed or getattr(self, "_mode_dirty", False) or self.pub_mode.seq == 0 or heartbeat:
            self.pub_mode.send(ModeState, stamp_ns=k, mode=self.cfg.mode, control_point=dict(self.cp),
                               switches=self.switches)
            self._mode_dirty = False
        self.counters["switches"] = self.switches
        if self.models:
            self.counters["targets_reached"] = sum(op.reached for op in self.models.values())

    def close(self) -> None:
        if isinstance(self.source, UdpSource):
            self.source.close()
