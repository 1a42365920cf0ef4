"""One client of a running graph, and one headless launcher, for every tool that drives a graph from outside:
`locoman params/estop`, resim, eval, the graph bench, the panel's params inputs and the tests' harness.

- `request_params`: a `params/<service>` query (read, or a change as a JSON object), asked again while no reply
  comes (a new session learns the graph's queryables asynchronously: until it has, a get returns no reply at once,
  nothing was sent anywhere, so asking again is safe). Every failure is one error type, `ParamsError`: the
  service's own error text, or "no reply".
- `GraphClient`: a session on a graph: wait for its peers, params get/set, sync every service (a service answers
  a query after it has processed everything this session declared before: same link, in order), unpause the sim.
- `HeadlessGraph`: launch a graph (`Launcher`), optionally supervise it in a thread, open a `GraphClient` on it
  and meet every service directly.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import msgspec

from locoman.schemas.keys import Keys

if TYPE_CHECKING:  # no Zenoh import for the error type alone (the panel's params inputs use it)
    import zenoh

RETRY_S = 0.05  # [s] between two params queries that got no reply


class ParamsError(RuntimeError):
    """A params request failed: `str(e)` is the service's error text, or says that no reply came."""

    def __init__(self, text: str, service: str = "", change: dict | None = None, replied: bool = True) -> None:
        super().__init__(text)
        self.service, self.change, self.replied = service, change, replied


def error_text(raw: bytes) -> str:
    """A service's params error reply (`{"error": text}`, see shell/service.py) as text."""
    try:
        err = msgspec.json.decode(raw)
    except msgspec.DecodeError:
        return raw.decode(errors="replace")
    return str(err.get("error", err)) if isinstance(err, dict) else str(err)


def request_params(session: zenoh.Session, keys: Keys, service: str, change: dict | None = None,
                   wait_s: float = 10.0, timeout_s: float = 5.0) -> dict:
    """Query (change is None) or change a service's params; returns the params the service then has. No reply is
    asked again for `wait_s` seconds (0: one query only), each query waiting up to `timeout_s`. Raises
    ParamsError."""
    payload = msgspec.json.encode(change) if change is not None else None
    deadline = time.monotonic() + wait_s
    while True:
        replies = list(session.get(keys.params(service), payload=payload, timeout=timeout_s))
        if replies:
            r = replies[0]
            if r.ok is None:
                raise ParamsError(error_text(r.err.payload.to_bytes()), service, change)
            return msgspec.json.decode(r.ok.payload.to_bytes())
        if time.monotonic() >= deadline:
            raise ParamsError(f"no reply from params/{service} within {max(wait_s, timeout_s):g} s (is {service} "
                              "running?)", service, change, replied=False)
        time.sleep(RETRY_S)


def wait_connected(session: zenoh.Session, timeout: float = 5.0) -> bool:
    """Give a fresh session a moment to meet its router or a peer (condition: it has one)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if list(session.info.routers_zid()) or list(session.info.peers_zid()):
            return True
        time.sleep(0.02)
    return False


class GraphClient:
    """A Zenoh session on a running graph of robot `keys`."""

    def __init__(self, session: zenoh.Session, keys: Keys) -> None:
        self.session, self.keys = session, keys

    def wait_peers(self, n: int, timeout: float = 30.0, what: str = "") -> None:
        """Until this session has direct links to `n` peers (TimeoutError after `timeout` s)."""
        deadline = time.monotonic() + timeout
        while len(list(self.session.info.peers_zid())) < n:
            if time.monotonic() > deadline:
                raise TimeoutError(f"timed out after {timeout:.0f} s waiting for this session to meet "
                                   f"{what or f'{n} peers'}")
            time.sleep(0.02)

    def params(self, service: str, change: dict | None = None, wait_s: float = 10.0) -> dict:
        return request_params(self.session, self.keys, service, change, wait_s)

    def sync(self, services: list[str]) -> None:
        """Round-trip a query to every service: each has then seen every declaration this session made before
        (subscriptions, publishers, liveliness tokens), so nothing published from now on is missed."""
        for n in services:
            self.params(n)

    def unpause(self) -> None:
        """Start the sim's clock (a graph launched with `sim.paused = true`)."""
        if self.params("sim", {"paused": False}).get("paused") is not False:
            raise ParamsError("the sim did not unpause", "sim", {"paused": False})

    def pause(self) -> None:
        self.params("sim", {"paused": True})


class HeadlessGraph:
    """A launched graph (`Launcher(graph_path, overrides)`), with a `GraphClient` that has met every service.

    supervise: run `Launcher.supervise` in a thread (restarts by policy; it returns when the sim finishes).
    Without it the caller watches the processes itself. `peers_timeout` [s]: for the direct links."""

    def __init__(self, graph_path: str | Path | None = None, overrides: dict | None = None, out=None,
                 supervise: bool = True, peers_timeout: float = 30.0) -> None:
        import io

        from locoman.launch import Launcher

        self.out = out if out is not None else io.StringIO()
        self.launcher = Launcher(str(graph_path) if graph_path is not None else None, overrides, out=self.out)
        self.graph = self.launcher.graph
        self.keys = Keys(self.graph.robot)
        self.supervised = supervise
        self.peers_timeout = peers_timeout
        self.client: GraphClient | None = None
        self._thread: threading.Thread | None = None

    @property
    def session(self) -> zenoh.Session | None:
        return self.client.session if self.client is not None else None

    @property
    def services(self) -> list[str]:
        """The graph's services (every launched process but the router)."""
        return [n for n in self.launcher.names if n != "router"]

    def start(self) -> HeadlessGraph:
        """Start every process (LaunchError if one does not come up), open the session and meet every service
        directly (the services and the launcher's own session), so this session's declarations and queries
        take the same link to each, in order."""
        self.launcher.start()
        if self.supervised:
            self._thread = threading.Thread(target=self.launcher.supervise, daemon=True, name="supervise")
            self._thread.start()
        from locoman.shell.session import open_session

        self.client = GraphClient(open_session(self.graph.zenoh), self.keys)
        n = len(self.services) + 1
        self.client.wait_peers(n, self.peers_timeout, f"the graph's {n} peers")
        return self

    def params(self, service: str, change: dict | None = None) -> dict:
        assert self.client is not None, "start() the graph first"
        return self.client.params(service, change)

    def sync(self) -> None:
        assert self.client is not None, "start() the graph first"
        self.client.sync(self.services)

    def go(self) -> None:
        """Sync every service, then start the sim's clock (graphs launched paused)."""
        self.sync()
        assert self.client is not None
        self.client.unpause()

    def close(self) -> None:
        if self.client is not None:
            self.client.session.close()  # its callback threads would keep the process from exiting
            self.client = None
        self.launcher.stop_event.set()
        if self._thread is not None:
            self._thread.join(5)
            self._thread = None
        self.launcher.stop()

    def __enter__(self) -> HeadlessGraph:
        try:
            return self.start()
        except BaseException:
            self.close()
            raise

    def __exit__(self, *exc: Any) -> None:
        self.close()
