"""Test harness: launch a real graph (real processes, real Zenoh on loopback with a free port, multicast
off) and observe it from a peer session. No mocks of our services."""

from __future__ import annotations

import io
import threading
import time
from collections.abc import Callable

import msgspec
import zenoh

from locoman.graph_client import HeadlessGraph
from locoman.schemas.config import merge
from locoman.schemas.messages import encode
from locoman.shell.session import free_port


def wait_for(cond: Callable[[], object], timeout: float, what: str | Callable[[], str] = "condition",
             poll: float = 0.01):
    """Poll `cond` until it returns a truthy value; fail with `what` (or what `what()` says then, for a state to
    report) after `timeout` seconds."""
    deadline = time.monotonic() + timeout
    while True:
        v = cond()
        if v:
            return v
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:.1f} s waiting for {what() if callable(what) else what}")
        time.sleep(poll)


class Collector:
    """Subscribes to a key and keeps every decoded message (or raw bytes if tp is None)."""

    def __init__(self, session: zenoh.Session, key: str, tp: type | None) -> None:
        self.items: list = []
        self.keys: list[str] = []
        self.lock = threading.Lock()
        dec = msgspec.json.Decoder(tp) if tp else None

        def cb(s: zenoh.Sample) -> None:
            b = s.payload.to_bytes()
            with self.lock:
                self.items.append(dec.decode(b) if dec else b)
                self.keys.append(str(s.key_expr))

        self.sub = session.declare_subscriber(key, cb)

    def __len__(self) -> int:
        return len(self.items)

    def snapshot(self) -> list:
        with self.lock:
            return list(self.items)

    def last(self):
        with self.lock:
            return self.items[-1] if self.items else None

    def clear(self) -> None:
        with self.lock:
            self.items.clear()
            self.keys.clear()


class Graph(HeadlessGraph):
    """A launched graph. `overrides` are merged into deploy/local.toml; the router gets a free port."""

    def __init__(self, overrides: dict | None = None, enable: tuple[str, ...] = (),
                 disable: tuple[str, ...] = ("recorder", "panel"), paused: bool = False) -> None:
        """paused: the sim holds its clock until `go()`, so observers miss nothing from tick 0."""
        port = free_port()
        ep = f"tcp/127.0.0.1:{port}"
        launch = {n: {"enabled": False} for n in disable} | {n: {"enabled": True} for n in enable}  # enable wins
        base = {"router": {"listen": [ep]}, "zenoh": {"connect": [ep]}, "launch": launch,
                "panel": {"port": free_port()}, "ingest": {"udp_port": 0}}
        if paused:
            base["sim"] = {"paused": True}
        self.overrides = merge(base, overrides or {})
        self.log = io.StringIO()
        super().__init__(None, self.overrides, out=self.log, peers_timeout=20.0)

    def __enter__(self) -> Graph:
        try:
            self.start()
        except Exception as e:
            self.close()
            raise AssertionError(f"graph did not start: {e}\n" + self.log.getvalue()) from None
        return self

    def collect(self, stream: str, tp: type | None) -> Collector:
        return Collector(self.session, f"{self.keys.prefix}/{stream}", tp)

    def put(self, stream: str, payload, express: bool = True) -> None:
        b = payload if isinstance(payload, bytes | bytearray) else encode(payload)
        self.session.put(f"{self.keys.prefix}/{stream}", b, congestion_control=zenoh.CongestionControl.BLOCK,
                         express=express)

    def proc(self, name: str):
        return self.launcher.procs[name].popen

    def logs(self) -> str:
        return self.log.getvalue()
