"""The graph's services as their liveliness tokens come and go (the launcher's monitor, replay's pre-flight,
the recorder and the sim joining a running graph)."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import zenoh

from locoman.schemas.graph import ROUTER
from locoman.schemas.keys import PARAMS, service_of_alive

QUIET_S = 0.25  # [s] no token came for this long: the discovery burst is over (Roster.settle)


class Roster:
    """The graph's services as their liveliness tokens come and go (`@alive/<service>`), seen by a liveliness
    subscriber with history, declared before anything is published. (A one-off liveliness query from a fresh
    session is no roster: in peer mode it can come back with the router's token only, before this session has
    linked to the peers that hold the others; measured here, 1 query in 5.)"""

    def __init__(self, session, keys) -> None:
        self.up: set[str] = set()
        self.changed = threading.Condition()
        self.refuse: set[str] = set()  # services whose token sets `refused` (replay: refuse, then stop)
        self.refused = threading.Event()
        self.on_refused: Callable[[], None] = lambda: None

        def on_token(smp) -> None:
            svc = service_of_alive(str(smp.key_expr))
            with self.changed:
                if smp.kind == zenoh.SampleKind.PUT:
                    self.up.add(svc)
                    if svc in self.refuse:
                        self.refused.set()
                        self.on_refused()
                else:
                    self.up.discard(svc)
                self.changed.notify_all()

        self._sub = session.liveliness().declare_subscriber(keys.alive_all, on_token, history=True)

    def settle(self, window_s: float, quiet_s: float | None = None) -> set[str]:
        """Watch the tokens for `window_s` [s] (the new session meets the router, then links to each peer and
        learns its token; on loopback the tokens come in one burst within ~30 ms), ending early when a
        refusing one shows or, with `quiet_s`, once the router's token is in and nothing changed for
        `quiet_s` [s]; the services seen."""
        t = time.monotonic()
        deadline, last, n = t + window_s, t, -1
        with self.changed:
            while not self.refused.is_set():
                now = time.monotonic()
                if len(self.up) != n:
                    last, n = now, len(self.up)
                if quiet_s is not None and ROUTER in self.up and now - last >= quiet_s:
                    break
                wake = min(deadline, last + quiet_s) if quiet_s is not None else deadline
                if now >= deadline:
                    break
                self.changed.wait(max(wake - now, 1e-3))
            return set(self.up)

    def close(self) -> None:
        self._sub.undeclare()


def service_zids(session, keys, timeout_s: float = 1.0) -> set[str]:
    """The Zenoh ids of the sessions of graph `keys`'s services: every service answers a read of `params/<service>`,
    and each reply names its session (`replier_id`); this session's own left out."""
    own, every = str(session.info.zid()), f"{keys.prefix}/{PARAMS.format(service='*')}"
    got = set()
    for r in session.get(every, target=zenoh.QueryTarget.ALL, consolidation=zenoh.ConsolidationMode.NONE,
                         timeout=timeout_s):
        if r.replier_id is not None:
            got.add(str(r.replier_id.zid))
    return got - {own} - {str(z) for z in session.info.routers_zid()}  # (the router answers too: no peer)


def wait_direct_links(session, keys_list, timeout_s: float = 5.0) -> tuple[int, int]:
    """Joining a running graph: wait (at most `timeout_s` [s]) until `session` has its direct (gossip) link to each
    service up in each graph of `keys_list` (each service is one peer session, found by `service_zids`; the router
    is not a peer). Sending or subscribing earlier, samples first go through the router and then over the new direct
    link, and Zenoh can lose some at that switch (seen: one message per stream at a recorder that joined; four
    `state/joints` at the recorder from a sim restarted at SCHED_FIFO, which starts its clock at once; and, while
    this counted links instead of naming them, up to 100 at the recorder from a sim restarted and then stopped: the
    test's own peer sessions made up the count before the recorder's link was there). Returns (services up, of
    them linked directly)."""
    want: set[str] = set()
    for keys in keys_list:
        roster = Roster(session, keys)
        up = roster.settle(1.0, QUIET_S)  # (a one-off liveliness query can miss the peers' tokens)
        roster.close()
        if up - {ROUTER}:
            want |= service_zids(session, keys)
    deadline = time.monotonic() + timeout_s

    def linked() -> set[str]:
        return want & {str(z) for z in session.info.peers_zid()}

    while want and len(linked()) < len(want) and time.monotonic() < deadline:
        time.sleep(0.01)
    return len(want), len(linked())
