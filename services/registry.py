"""Every service of a graph: its name, its class, and the order the launcher starts them in.

Stop order is the reverse of `STOP_FIRST` + the rest: the operator side stops first (no new input), the
recorder and the router last (so the file is complete)."""

from __future__ import annotations

import importlib

# name -> "module:Class"; the start order is this order.
SERVICES: dict[str, str] = {
    "router": "locoman.router:RouterService",
    "recorder": "locoman.recorder.service:RecorderService",
    "sim": "locoman.sim.service:SimService",
    "vtr": "locoman.vtr.service:VtrService",
    "arm_left": "locoman.arm.service:ArmService",
    "arm_right": "locoman.arm.service:ArmService",
    "base": "locoman.base.service:BaseService",
    "ingest": "locoman.ingest.service:IngestService",
    "panel": "locoman.panel.service:PanelService",
}
# Services a graph runs unless its [launch.<name>] says enabled = false.
DEFAULT_ENABLED = ("router", "sim", "vtr", "arm_left", "arm_right", "base", "ingest")
STOP_FIRST = ("ingest", "panel")
STOP_LAST = ("sim", "recorder", "router")


def service_class(name: str) -> type:
    if name not in SERVICES:
        raise ValueError(f"unknown service {name!r}; services: {', '.join(SERVICES)}")
    mod, cls = SERVICES[name].split(":")
    return getattr(importlib.import_module(mod), cls)


def stop_order(names: list[str]) -> list[str]:
    first = [n for n in STOP_FIRST if n in names]
    last = [n for n in STOP_LAST if n in names]
    mid = [n for n in reversed(names) if n not in first and n not in last]
    return first + mid + last
