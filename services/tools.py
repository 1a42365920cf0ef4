"""Small operator tools over a running graph: e-stop, params, echo."""

from __future__ import annotations

import sys
import time

import msgspec
import zenoh

from locoman.graph_client import ParamsError, request_params, wait_connected
from locoman.schemas.config import GraphConfig
from locoman.schemas.keys import Keys
from locoman.schemas.messages import EStop, encode
from locoman.shell.session import open_session


def send_estop(g: GraphConfig, engaged: bool, reason: str = "", operator: bool = False) -> int:
    k = Keys(g.robot)
    with open_session(g.zenoh) as s:
        wait_connected(s)
        m = EStop(engaged=engaged, source="cli", reason=reason, t_pub_ns=time.monotonic_ns())
        s.put(k.estop_operator if operator else k.estop, encode(m),
              congestion_control=zenoh.CongestionControl.BLOCK, express=True)
    print(f"e-stop {'ENGAGED' if engaged else 'cleared'}" + (" (as the operator: a clear counts only where the "
          "graph has operator_clears_estop)" if operator and not engaged else ""))
    return 0


def params(g: GraphConfig, service: str, change: str | None) -> int:
    try:
        payload = msgspec.json.decode(change) if change else None
    except msgspec.DecodeError as e:
        print(f"not a JSON object: {change!r} ({e})", file=sys.stderr)
        return 1
    with open_session(g.zenoh) as s:
        wait_connected(s)
        try:
            out = request_params(s, Keys(g.robot), service, payload, wait_s=5.0)
        except ParamsError as e:
            print(("rejected: " if e.replied else "") + str(e), file=sys.stderr)
            return 1
    print(msgspec.json.encode(out).decode())
    return 0


CONNECT_S = 5.0  # [s] echo: how long a fresh session may take to meet the graph's router or a peer


def unpublished(stream: str) -> str | None:
    """Why nothing of the graph would ever arrive on `stream` (no wildcard, and no service of schemas/graph.py
    publishes it), or None."""
    import fnmatch

    from locoman.schemas.graph import COMMON_OUTPUTS, NODES
    from locoman.schemas.keys import pattern
    from locoman.schemas.messages import PER_ARM

    if any(c in stream for c in "*$?"):
        return None
    stream = stream.removeprefix("@view/")  # (a view mirror: its stream's)
    outs = [o for n in NODES for o in n.outputs] + list(COMMON_OUTPUTS)
    if any(fnmatch.fnmatchcase(stream, pattern(o)) for o in outs):
        return None
    both = [c for c, per in PER_ARM.items() if fnmatch.fnmatchcase(stream, pattern(per))]
    hint = f" (both arms travel in one `{both[0]}` message now: echo that)" if both else ""
    return f"no service of the graph publishes {stream!r}{hint}"


def echo(g: GraphConfig, stream: str, count: int) -> int:
    k = Keys(g.robot)
    n = 0
    done = False
    with open_session(g.zenoh) as s:
        if not wait_connected(s, CONNECT_S):
            print(f"locoman echo: no graph answers at {', '.join(g.zenoh.connect)} (nothing there within "
                  f"{CONNECT_S:g} s). Start one with `locoman launch` (or deploy/launch.sh), or point at a running "
                  "graph's router with --graph FILE or --set 'zenoh.connect=[\"tcp/HOST:PORT\"]'", file=sys.stderr)
            return 1
        if (why := unpublished(stream)) is not None:
            print(f"locoman echo: {why}; waiting anyway (Ctrl-C stops)", file=sys.stderr)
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
