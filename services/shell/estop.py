"""The e-stop as a state, not a one-off put: every service answers queries on `estop` with its latch, and a
service that starts (or restarts after a crash) asks the others before it declares itself ready, so it
starts engaged when the graph is engaged.

A put on `estop` latches or clears every running service (the panel, `locoman estop`); the latch lives in
them all, so it survives any one of them dying. A service starts engaged and asks the services alive for
their latch (a query on `estop`): engaged if any answers engaged. It answers
queries itself only once it knows. With no other service alive (the first of a fresh graph), or only tokens
that are not services (the router, a replay or resim standing in for the operator: none answers within the
deadline), nothing is latched.

A running service asks again whenever another service's token appears (`joined_latch`), and engages if one
answers engaged. A service that starts is covered by its own ask; this is for services that were apart: two
hosts whose link was down past the routers' lease, where an e-stop pressed on the operator side reached only its
own services (and the routers do not store puts for a link that is gone). It only engages: a clear is a put.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

import msgspec
import zenoh

from locoman.schemas.graph import ROUTER
from locoman.schemas.keys import Keys
from locoman.schemas.messages import EStop

log = logging.getLogger("locoman")
ASK_TIMEOUT_S = 1.5  # [s] how long a starting service waits for the others' latch
ALONE_S = 0.3  # [s] ... and for another service's token to show up at all


def reply_state(q: zenoh.Query, keys: Keys, name: str, known: bool, engaged: bool) -> None:
    """Answer an `estop` query with this service's latch, once it knows it (before: no answer)."""
    if known:
        q.reply(keys.estop, msgspec.json.encode(EStop(engaged=engaged, source=name, reason="latched state")))


def answers(session: zenoh.Session, keys: Keys, timeout: float = 0.2) -> list[EStop]:
    """Every service's answer to one `estop` query (its latch, `source` its name); undecodable ones left out."""
    dec = msgspec.json.Decoder(EStop)
    got = []
    for r in session.get(keys.estop, target=zenoh.QueryTarget.ALL, consolidation=zenoh.ConsolidationMode.NONE,
                         timeout=timeout):
        if r.ok is not None:
            try:
                got.append(dec.decode(r.ok.payload.to_bytes()))
            except msgspec.DecodeError:
                continue
    return got


def latched(session: zenoh.Session, keys: Keys, timeout: float = 1.0) -> set[str]:
    """The services that answer an `estop` query engaged."""
    return {m.source for m in answers(session, keys, timeout) if m.engaged}


def _ask_until(session: zenoh.Session, keys: Keys, done: Callable[[list[EStop]], bool],
               timeout_s: Callable[[], float], stop: threading.Event) -> list[EStop]:
    """`estop` queries every 20 ms until `done(answers)`, `timeout_s()` [s] has passed since the first, or `stop` is
    set; the last answers."""
    t0 = time.monotonic()
    while True:
        got = answers(session, keys)
        if done(got) or time.monotonic() - t0 > timeout_s() or stop.wait(0.02):
            return got


def ask_state(session: zenoh.Session, keys: Keys, name: str, alive: Callable[[], set[str]]) -> bool:
    """Whether the graph's e-stop is engaged, from the other services' latches (see the module doc). `alive()`:
    the services whose tokens this session has seen (a new session learns tokens and queryables
    asynchronously: until then a get ends with no reply, so it asks again)."""
    # (a crashed instance of this service may still hold its token for a while; the router is no service)
    others = lambda: alive() - {name, ROUTER}  # noqa: E731
    got = _ask_until(session, keys, bool, lambda: ASK_TIMEOUT_S if others() else ALONE_S, threading.Event())
    if got:
        return any(m.engaged for m in got)
    if others():
        log.warning("e-stop state: no answer from %s within %.1f s: not latched", sorted(others()), ASK_TIMEOUT_S)
    return False


def joined_latch(session: zenoh.Session, keys: Keys, joined: str, stop: threading.Event) -> EStop | None:
    """An engaged answer to an `estop` query, asked when `joined`'s token appeared (see the module doc); None if
    none is engaged once `joined` has answered too, or after ASK_TIMEOUT_S (its queryable may come after its
    token; a token that is no service never answers), or on `stop`."""
    got = _ask_until(session, keys, lambda g: any(m.engaged for m in g) or joined in {m.source for m in g},
                     lambda: ASK_TIMEOUT_S, stop)
    return next((m for m in got if m.engaged), None)
