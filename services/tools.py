"""Small operator tools over a running graph: e-stop, params, echo."""

from __future__ import annotations

import sys
import time

import zenoh

from locoman.schemas.config import GraphConfig
from locoman.schemas.keys import Keys
from locoman.schemas.messages import EStop, encode
from locoman.shell.session import open_session


def _wait_connected(s: zenoh.Session, timeout: float = 5.0) -> None:
    """Give a fresh session a moment to meet its router/peers (condition: it has one)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if list(s.info.routers_zid()) or list(s.info.peers_zid()):
            return
        time.sleep(0.02)


def send_estop(g: GraphConfig, engaged: bool, reason: str = "") -> int:
    k = Keys(g.robot)
    with open_session(g.zenoh) as s:
        _wait_connected(s)
        s.put(k.estop, encode(EStop(engaged=engaged, source="cli", reason=reason, t_pub_ns=time.monotonic_ns())),
              congestion_control=zenoh.CongestionControl.BLOCK, express=True)
    print("e-stop", "ENGAGED" if engaged else "cleared")
    return 0


def params(g: GraphConfig, service: str, change: str | None) -> int:
    k = Keys(g.robot)
    with open_session(g.zenoh) as s:
        _wait_connected(s)
        replies: list = []
        deadline = time.monotonic() + 5.0
        while not replies and time.monotonic() < deadline:  # a new session learns queryables asynchronously
            replies = list(s.get(k.params(service), payload=change.encode() if change else None, timeout=5.0))
            if not replies:
                time.sleep(0.05)
    if not replies:
        print(f"no reply from {k.params(service)}: is the service running?", file=sys.stderr)
        return 1
    r = replies[0]
    if r.ok is None:
        print("rejected:", r.err.payload.to_string(), file=sys.stderr)
        return 1
    print(r.ok.payload.to_string())
    return 0


def echo(g: GraphConfig, stream: str, count: int) -> int:
    k = Keys(g.robot)
    n = 0
    done = False
    with open_session(g.zenoh) as s:
        sub = s.declare_subscriber(f"{k.prefix}/{stream}", zenoh.handlers.FifoChannel(1024))
        try:
            while not done:
                smp = sub.recv()
                print(f"{smp.key_expr}: {smp.payload.to_string()}", flush=True)
                n += 1
                done = count > 0 and n >= count
        except KeyboardInterrupt:
            pass
    return 0
