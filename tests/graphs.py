"""Test harness: launch a real graph (real processes, real Zenoh on loopback with a free port, multicast
off) and observe it from a peer session. No mocks of our services."""

from __future__ import annotations

import io
import threading
import time
from collections.abc import Callable, Iterable

import msgspec
import zenoh

from locoman.graph_client import HeadlessGraph
from locoman.schemas.config import merge
from locoman.schemas.keys import ARMS
from locoman.schemas.messages import PER_ARM, arm_views, encode, message_type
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


def stamp_at(states: Iterable, t_ns: int) -> int | None:
    """The sim's time [ns] at `t_ns` [ns, CLOCK_MONOTONIC]: the stamp of its last state in `states` published by
    then, by its `t_pub_ns` (None: none was). Not an observer's newest state at `t_ns`: on a loaded host it lagged
    the graph by 0.23 s, and a stop measured from it looked that much longer."""
    return max((s.stamp_ns for s in states if s.t_pub_ns <= t_ns), default=None)


def sim_time_at(states: Collector, t_ns: int, timeout: float = 30.0) -> int:
    """`stamp_at` over a collector of `state/joints`, once a state published after `t_ns` has come here."""
    wait_for(lambda: (s := states.last()) is not None and s.t_pub_ns > t_ns, timeout,
             "a state the sim published after the moment taken")
    snap = states.snapshot()
    k = stamp_at(snap, t_ns)
    return snap[0].stamp_ns if k is None else k


class Collector:
    """Subscribes to a key and keeps every decoded message (or raw bytes if tp is None)."""

    def __init__(self, session: zenoh.Session, key: str, tp: type | None, arm: str | None = None) -> None:
        """arm: keep that arm's view (`arm_views`) of each message of a stream that carries both arms."""
        self.items: list = []
        self.keys: list[str] = []
        self.t_last = 0  # the newest message's arrival [ns, CLOCK_MONOTONIC]; 0: none yet
        self.lock = threading.Lock()
        dec = msgspec.json.Decoder(tp) if tp else None

        def cb(s: zenoh.Sample) -> None:
            b = s.payload.to_bytes()
            m = dec.decode(b) if dec else b
            with self.lock:
                self.items.append(arm_views(m)[arm] if arm else m)
                self.keys.append(str(s.key_expr))
                self.t_last = time.monotonic_ns()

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
        """A collector of a stream; a per-arm name of a stream that carries both arms (`vtr/left`,
        `cmd/arm/left`) collects that arm's view of it (with tp given)."""
        for both, pat in PER_ARM.items():
            for a in ARMS:
                if tp is not None and stream == pat.format(arm=a):
                    return Collector(self.session, f"{self.keys.prefix}/{both}", message_type(both), arm=a)
        return Collector(self.session, f"{self.keys.prefix}/{stream}", tp)

    def put(self, stream: str, payload, express: bool = True) -> None:
        b = payload if isinstance(payload, bytes | bytearray) else encode(payload)
        self.session.put(f"{self.keys.prefix}/{stream}", b, congestion_control=zenoh.CongestionControl.BLOCK,
                         express=express)

    def proc(self, name: str):
        return self.launcher.procs[name].popen

    def logs(self) -> str:
        return self.log.getvalue()
