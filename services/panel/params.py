"""GUI inputs bound to services' live params (`params/<service>` queries), no Zenoh here.

A slider moves only what the service confirms: a change made in a browser is sent (latest value per group,
from one worker thread, so a dragged slider never queues a backlog); on the reply the inputs are set to the
applied values; on an error they go back to the last applied ones and the error is reported. Changes made
elsewhere (CLI, another panel) arrive as `params/<service>/applied` and are shown too.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from locoman.graph_client import ParamsError

log = logging.getLogger("locoman")
READ_ATTEMPTS = 20
READ_RETRY_S = 0.5  # [s]


@dataclass(eq=False)
class ParamGroup:
    """Inputs that together form one change of one service's params.

    `read(params) -> values` picks the inputs' values out of the service's params;
    `change(values) -> dict` builds the partial change sent when one of them is moved."""

    service: str
    handles: list[Any]  # viser GUI input handles (`.value`, `.on_update`)
    read: Callable[[dict], list]
    change: Callable[[list], dict]

    def values(self) -> list:
        return [h.value for h in self.handles]

    def show(self, params: dict) -> None:
        """Set the inputs to what `params` hold (server-side set: no request is triggered)."""
        try:
            vals = self.read(params)
        except (KeyError, IndexError, TypeError):
            return
        for h, v in zip(self.handles, vals, strict=True):
            h.value = type(h.value)(v)


class ParamsLink:
    """Sends changes of bound groups with `request(service, change_or_None) -> applied params` (raises
    ParamsError) and reports each outcome with `report(service, text, ok, client_id)`."""

    def __init__(self, request: Callable[[str, dict | None], dict],
                 report: Callable[[str, str, bool, int | None], None]) -> None:
        self.request = request
        self.report = report
        self.groups: list[ParamGroup] = []
        self.applied: dict[str, dict] = {}
        self._pending: dict[int, tuple[ParamGroup, int | None]] = {}  # id(group) -> (group, client)
        self._reads: dict[str, int] = {}  # service -> read attempts left
        self._cv = threading.Condition()
        self._stop = False
        self.sent = 0
        self.errors = 0
        self._thread = threading.Thread(target=self._run, name="panel-params", daemon=True)
        self._thread.start()

    def bind(self, group: ParamGroup) -> ParamGroup:
        self.groups.append(group)
        for h in group.handles:
            h.on_update(lambda ev, g=group: self._on_input(g, ev))
        return group

    def _on_input(self, group: ParamGroup, ev) -> None:
        if ev.client_id is None:  # set by the server (showing applied params): not a request
            return
        with self._cv:
            self._pending[id(group)] = (group, ev.client_id)
            self._cv.notify()

    def refresh(self, service: str, attempts: int = READ_ATTEMPTS) -> None:
        """Read a service's params (no change) in the worker and show them; a read without a reply (the
        service is not up, or this session has not learnt its queryable yet) is retried `attempts` times,
        READ_RETRY_S apart."""
        with self._cv:
            self._reads[service] = attempts
            self._cv.notify()

    def on_applied(self, service: str, params: dict) -> None:
        """The service announced its params (`params/<service>/applied`): show them, except in groups with
        a change in flight (their reply will)."""
        with self._cv:
            self.applied[service] = params
            busy = {id(g) for g, _ in self._pending.values()}
        for g in self.groups:
            if g.service == service and id(g) not in busy:
                g.show(params)

    def close(self) -> None:
        with self._cv:
            self._stop = True
            self._cv.notify()
        self._thread.join(2.0)

    def _run(self) -> None:
        while True:
            with self._cv:
                while not (self._stop or self._pending or self._reads):
                    self._cv.wait()
                if self._stop:
                    return
                if self._reads and not self._pending:
                    service, job = next(iter(self._reads)), None
                    left = self._reads.pop(service) - 1
                else:
                    _, job = self._pending.popitem()
                    service = job[0].service
            if job is None:
                try:
                    self.on_applied(service, self.request(service, None))
                except ParamsError as e:
                    if left > 0:
                        t = threading.Timer(READ_RETRY_S, self.refresh, (service, left))
                        t.daemon = True
                        t.start()
                    else:
                        log.warning("params/%s not readable: %s", service, e)
                continue
            group, client = job
            change = group.change(group.values())
            self.sent += 1
            try:
                applied = self.request(service, change)
            except ParamsError as e:
                self.errors += 1
                with self._cv:
                    again = id(group) in self._pending
                    last = self.applied.get(service)
                if not again and last is not None:
                    group.show(last)  # revert to what is in force
                self.report(service, f"rejected {change}: {e}", False, client)
                continue
            self.on_applied(service, applied)
            self.report(service, f"applied {change}", True, client)
