"""Test harness: launch a real graph (real processes, real Zenoh on loopback with a free port, multicast
off) and observe it from a peer session. No mocks of our services."""

from __future__ import annotations

import io
import threading
import time
from collections.abc import Callable

import msgspec
import zenoh

from locoman.launch import Launcher
from locoman.schemas.config import merge
from locoman.schemas.keys import Keys
from locoman.schemas.messages import encode
from locoman.shell.session import free_port, open_session


def wait_for(cond: Callable[[], object], timeout: float, what: str = "condition", poll: float = 0.01):
    """Poll `cond` until it returns a truthy value; fail with `what` after `timeout` seconds."""
    deadline = time.monotonic() + timeout
    while True:
        v = cond()
        if v:
            return v
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:.1f} s waiting for {what}")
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


class Graph:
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
        self.launcher = Launcher(None, self.overrides, out=self.log)
        self.graph = self.launcher.graph
        self.keys = Keys(self.graph.robot)
        self.session: zenoh.Session | None = None
        self._thread: threading.Thread | None = None

    def __enter__(self) -> Graph:
        try:
            self.launcher.start()
        except Exception as e:
            self.launcher.stop()
            raise AssertionError(f"graph did not start: {e}\n" + self.log.getvalue()) from None
        self._thread = threading.Thread(target=self.launcher.supervise, daemon=True)
        self._thread.start()
        self.session = open_session(self.graph.zenoh)
        n_peers = len([n for n in self.launcher.names if n != "router"]) + 1  # + the launcher's own session
        wait_for(lambda: len(list(self.session.info.peers_zid())) >= n_peers, 20,
                 f"the test session to meet the graph's {n_peers} peers")
        return self

    def __exit__(self, *exc) -> None:
        if self.session is not None:
            self.session.close()
        self.launcher.stop_event.set()
        if self._thread is not None:
            self._thread.join(5)
        self.launcher.stop()

    def collect(self, stream: str, tp: type | None) -> Collector:
        return Collector(self.session, f"{self.keys.prefix}/{stream}", tp)

    def put(self, stream: str, payload, express: bool = True) -> None:
        b = payload if isinstance(payload, bytes | bytearray) else encode(payload)
        self.session.put(f"{self.keys.prefix}/{stream}", b, congestion_control=zenoh.CongestionControl.BLOCK,
                         express=express)

    def params(self, service: str, change: dict | None = None) -> dict:
        """Query (or change) a service's params; returns the reply object or raises with the error."""
        payload = msgspec.json.encode(change) if change is not None else None
        # A new session learns the graph's queryables asynchronously; until it has, a get returns no reply at
        # once (nothing was sent anywhere), so asking again is safe.
        replies = wait_for(lambda: list(self.session.get(self.keys.params(service), payload=payload, timeout=5.0)),
                           10, f"a reply from params/{service}", poll=0.05)
        r = replies[0]
        if r.ok is None:
            raise ValueError(r.err.payload.to_string())
        return msgspec.json.decode(r.ok.payload.to_bytes())

    def sync(self) -> None:
        """Round-trip a query to every service: a service answers after it has processed everything this
        session declared before (same link, in order), so subscriptions declared before sync() see all."""
        for n in self.launcher.names:
            if n != "router":
                self.params(n)

    def go(self) -> None:
        """Start the sim's clock (graphs made with paused=True), after the observers are known everywhere."""
        self.sync()
        assert self.params("sim", {"paused": False})["paused"] is False

    def proc(self, name: str):
        return self.launcher.procs[name].popen

    def logs(self) -> str:
        return self.log.getvalue()
