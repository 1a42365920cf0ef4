"""Every service of a graph, as the launcher needs it: derived from the declaration in `locoman.schemas.graph`.

`SERVICES` (name -> "module:Class") is in start order. Stop order: `STOP_FIRST` (the operator side: no new
input), the rest in reverse start order, then `STOP_LAST` (the sim, the recorder and the router, so the
recording is complete)."""

from __future__ import annotations

import importlib

from locoman.schemas.graph import NODES

SERVICES: dict[str, str] = {n.name: n.impl for n in NODES}
# Services a graph runs unless its [launch.<name>] says enabled = false.
DEFAULT_ENABLED = tuple(n.name for n in NODES if n.enabled)
STOP_FIRST = tuple(n.name for n in NODES if n.stop == "first")
STOP_LAST = tuple(reversed([n.name for n in NODES if n.stop == "last"]))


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
