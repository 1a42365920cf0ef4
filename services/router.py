"""The graph's Zenoh router: a zenoh session in router mode. Services meet here (then talk peer to peer);
any Zenoh client connecting to its endpoint (default tcp/127.0.0.1:7447) sees the whole graph."""

from __future__ import annotations

import logging
import threading

import zenoh

from locoman.schemas.config import GraphConfig
from locoman.schemas.keys import Keys
from locoman.shell.session import router_config
from locoman.shell.signals import on_stop_signals, wait_set

log = logging.getLogger("locoman")


class RouterService:
    def __init__(self, name: str, graph: GraphConfig) -> None:
        self.name, self.graph = name, graph
        self.stop_event = threading.Event()

    def run(self) -> int:
        zenoh.init_log_from_env_or("error")
        s = zenoh.open(router_config(self.graph.router, self.graph.zenoh))
        tok = s.liveliness().declare_token(Keys(self.graph.robot).alive(self.name))
        log.info("router listening on %s", ", ".join(self.graph.router.listen))
        on_stop_signals(self.stop_event.set)
        wait_set(self.stop_event)
        tok.undeclare()
        s.close()
        return 0
