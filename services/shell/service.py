"""`Service`: the small shell each process wraps around its pure core.

It opens the Zenoh session, declares the liveliness token `@alive/<name>`, decodes and validates every
input (rejects are counted, never raised into the loop), publishes `diag/<name>` once a second, answers
`params/<name>` queries (no payload: read; a JSON object: change, reply with what was applied), latches
`estop` (answers queries on its state and asks it on start: `estop.py`), tracks which services are alive,
and stops cleanly on SIGINT/SIGTERM.
"""

from __future__ import annotations

import logging
import sys
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable
from typing import Any

import msgspec
import zenoh

from locoman.core.errors import LocomanError
from locoman.schemas.config import GraphConfig, validate_change
from locoman.schemas.graph import OPERATOR_RATE_STREAMS, ROUTER, SIM, WATCH_HZ, WATCH_STREAMS
from locoman.schemas.graph import node as declared_node
from locoman.schemas.keys import OPERATOR_COPY, WATCH_COPY, Keys, params_from, service_of_alive
from locoman.schemas.messages import Diag, EStop, ParamsApplied, latency_stats

from .checks import PartError
from .estop import ask_state, joined_latch, reply_state
from .inputs import SimClock
from .publish import StreamPublisher, Throttle
from .sched import raise_process
from .session import open_session
from .signals import on_stop_signals, wait_set

log = logging.getLogger("locoman")

# A latest-value input's samples wait in a Zenoh FIFO of this depth until its thread takes them; a full one holds
# up Zenoh's receive thread (as a slow callback would), so none is dropped uncounted
LATEST_FIFO = 256


class Undeclared(LocomanError, ValueError):
    """A service subscribes to or publishes a stream its declaration in schemas/graph.py does not name."""


def setup_logging(name: str) -> None:
    logging.basicConfig(level=logging.INFO, format=f"%(levelname)s [{name}] %(message)s", stream=sys.stdout,
                        force=True)


class Pub:
    """A publisher for one stream: stamps seq and t_pub_ns, encodes JSON, counts what it sent (and mirrors
    a viewed stream on `@view/...`: `StreamPublisher`; and in real time puts a message stamped on an operator
    tick on the stream's operator-rate copy `@op/...` too, and the newest at most WATCH_HZ on its watch copy
    `@watch/...`, for the streams that have them: schemas/keys.py)."""

    def __init__(self, svc: Service, key: str, *, express: bool = True, block: bool = True,
                 priority: zenoh.Priority = zenoh.Priority.REAL_TIME) -> None:
        self.key = key
        self.stream = svc.keys.stream(key)
        self._svc = svc
        self._pub = StreamPublisher(svc.session, svc.keys, self.stream, view_rate_hz=svc.graph.view_rate_hz,
                                    express=express, block=block, priority=priority)
        g, keys = svc.graph, svc.keys

        def copy(copy_key: str) -> zenoh.Publisher:  # (as the stream: its congestion control and priority)
            return svc.session.declare_publisher(
                copy_key, encoding=zenoh.Encoding.APPLICATION_JSON, priority=priority, express=express,
                congestion_control=zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP)

        self._copy = copy(keys.operator_copy(key)) if self.stream in OPERATOR_RATE_STREAMS and g.operator_copies \
            else None  # the operator-rate copy (`@op/<stream>`)
        self._copy_ns = g.operator_every * g.dt_ns  # [ns] the operator's period
        self.copy_stream = OPERATOR_COPY.format(stream=self.stream)
        self._watch = copy(keys.watch_copy(key)) if self.stream in WATCH_STREAMS and g.watch_copies else None
        self._watch_throttle = Throttle(WATCH_HZ) if self._watch is not None else None
        self.watch_stream = WATCH_COPY.format(stream=self.stream)
        self.seq = 0
        self._enc = msgspec.json.Encoder()
        self._last: bytes | None = None  # the last payload sent (`resend`)

    def send(self, tp: type, **fields: Any) -> Any:
        """Build `tp(seq=..., t_pub_ns=..., **fields)`, publish it, return it."""
        now = time.monotonic_ns()
        msg = tp(seq=self.seq, t_pub_ns=now, **fields)
        b = self._enc.encode(msg)
        copied = self._copy is not None and fields.get("stamp_ns", -1) % self._copy_ns == 0
        if self._put(b, now, copied):
            self._last = b
            self.seq += 1
            self._svc.published[self.stream] = self.seq
        return msg

    def resend(self) -> None:
        """Publish the last message again, as it was (same seq and stamp): for a subscriber that joined after it
        (the lockstep nudge, `IngestService._on_state`). Nothing before the first `send`. (Lockstep only: no copy
        to put again, the copies are real time's.)"""
        if self._last is not None:
            self._put(self._last, time.monotonic_ns())

    def _put(self, b: bytes, now: int, copied: bool = False) -> bool:
        try:
            self._pub.put(b, now)
            if copied:
                self._put_copy(self._copy, self.copy_stream, b)
            if self._watch is not None and self._watch_throttle.due(now):
                self._put_copy(self._watch, self.watch_stream, b)
        except zenoh.ZError:
            if self._svc.stop_event.is_set():  # stopping: a callback still running met its undeclared publisher
                return False
            raise
        return True

    def _put_copy(self, pub: zenoh.Publisher, stream: str, b: bytes) -> None:
        pub.put(b)
        self._svc.published[stream] = self._svc.published.get(stream, 0) + 1

    def undeclare(self) -> None:
        self._pub.undeclare()
        for p in (self._copy, self._watch):
            if p is not None:
                p.undeclare()


class _Input:
    """Receive-side bookkeeping for one input stream."""

    __slots__ = ("n", "rejected", "last_rx", "lat", "n_at_diag")

    def __init__(self) -> None:
        self.n = 0
        self.rejected = 0
        self.last_rx = 0
        self.lat: deque[int] = deque(maxlen=20000)
        self.n_at_diag = 0


class Service:
    """Base class. Subclasses declare inputs/outputs in `setup()` and, if they have a loop of their own,
    override `main()` (default: wait for a stop signal). Handlers run under `self.lock`."""

    def __init__(self, name: str, graph: GraphConfig) -> None:
        self.name = name
        self.graph = graph
        self.keys = Keys(graph.robot)
        self.node = declared_node(name)  # its declaration in schemas/graph.py (None: a tool's own service)
        self.section = self.node.section if self.node else None
        self.cfg = getattr(graph, self.section) if self.section else None
        self._launch_params = self.params_dict()  # the graph file's: run-time changes stay within LAUNCH_BOUNDS
        self.lock = threading.RLock()
        self.stop_event = threading.Event()
        self.inputs: dict[str, _Input] = {}
        self.part_rejected: dict[str, int] = {}  # `<stream>/<arm>`: rejects of one arm's part (`PartError`)
        self.published: dict[str, int] = {}
        self.counters: dict[str, float] = {}
        self.last_error = ""
        self.clock = SimClock(graph.dt_ns)  # the sim's clock on the latest-value (state) inputs
        self.estopped = True  # until the graph's e-stop state is known (`_start`)
        self._estop_puts = 0
        self._estop_known = False
        self.alive: set[str] = set()
        self.stamp_ns = 0  # newest sim time seen (for params 'applied at')
        self._pending_params: list[tuple[int, dict]] = []  # (from_ns, change), by from_ns: `apply_params`
        self._t0 = time.monotonic()
        self._decl: list[Any] = []
        self.session = open_session(graph.zenoh)
        self._params_seq = 0

    def rt_priority(self) -> int:
        """The SCHED_FIFO priority this service's threads run at: the graph's `rt_priority` for a node on the
        control path (`realtime` in schemas/graph.py) in a real-time graph, else 0 (normal scheduling)."""
        realtime = self.node is not None and self.node.realtime and self.graph.clock == "realtime"
        return self.graph.rt_priority if realtime else 0

    def rt_keep(self) -> frozenset[int]:
        """Thread ids of this process that `_raise` leaves at their own scheduling (none here)."""
        return frozenset()

    def _raise(self, first: bool) -> None:
        """Every thread of this process to `rt_priority()` (`shell/sched.py` raise_process): first as the process's
        service starts (`run`: the session's threads are up, and those it starts later inherit it), then once it is
        up, for the threads started since. Not for a service object made in another process's own (a test's): only
        `run` raises. Refused (no CAP_SYS_NICE): a warning, and normal scheduling (diag `rt_priority` 0)."""
        prio = self.rt_priority()
        if not prio or (not first and not self.counters.get("rt_priority")):
            return
        try:
            self.counters.update(raise_process(prio, self.rt_keep()))
        except PermissionError as e:
            log.warning("rt_priority=%d refused (%s): the control path runs at normal priority, and competes for the "
                        "cores with everything else on this machine", prio, e)
            self.counters.update(rt_priority=0.0)

    # ---- declarations ----------------------------------------------------------------------------
    def publisher(self, key: str, **kw: Any) -> Pub:
        if self.node is not None and not self.node.publishes(self.keys.stream(key)):
            raise Undeclared(f"service {self.name} publishes {self.keys.stream(key)!r}, which schemas/graph.py does "
                             "not declare among its outputs")
        kw.setdefault("block", self.graph.blocks(self.keys.stream(key)))
        p = Pub(self, key, **kw)
        self._decl.append(p)
        return p

    def subscribe(self, key: str, tp: type, handler: Callable[[Any], None], *,
                  validate: Callable[[Any], str | None] | None = None, locked: bool = True,
                  latest: bool | None = None) -> None:
        """Decode `key` samples as `tp`; call `handler(msg)` (under the lock unless locked=False).
        A sample that fails decoding or `validate` (which returns an error text or None) is counted as
        rejected in diag and dropped, as it arrives. A declared service (schemas/graph.py) may subscribe only to
        its declared inputs, and `latest` is the declaration's (a service of its own, not declared, says it;
        default False).

        latest=True (the controllers' state inputs): a handler that falls behind gets the newest sample, not a
        queue of old ones, so an overloaded machine costs rate, not latency. The samples wait in a Zenoh FIFO
        that a thread of the input's own takes them from (one thread hop a sample, where a callback handing
        a slot to a handling thread took two); every one is decoded, validated and counted as it is taken,
        the newest handled, and the superseded ones are counted in diag as `skipped/<stream>`. In
        lockstep nothing is ever superseded: tick k+1 exists only once tick k was answered. These are the state
        inputs that drive a service, so on them the stamps keep the sim's clock (`SimClock`): one implausibly
        ahead or back is rejected, and one back from a sim seen to restart calls `on_new_clock` first, under
        the same lock as the handler.

        An `operator_rate` input (schemas/graph.py) in a graph with operator copies is taken from the stream's
        operator-rate copy (`@op/<stream>`), a `watch` input in a graph with watch copies from its watch copy
        (`@watch/<stream>`); each is counted as the stream."""
        stream = self.keys.stream(key) if key.startswith(self.keys.prefix + "/") else key
        decl = self.declared_input(stream)
        if decl is not None and latest is not None and latest != decl.latest:
            raise Undeclared(f"service {self.name}: {stream!r} is declared latest={decl.latest} in schemas/graph.py")
        latest = decl.latest if decl is not None else bool(latest)
        accept = self._acceptor(stream, tp, validate, clock=latest)
        if decl is not None and decl.operator_rate and self.graph.operator_copies:
            key = self.keys.operator_copy(key)  # the operator ticks' messages only (counted as the stream's)
        elif decl is not None and decl.watch and self.graph.watch_copies:
            key = self.keys.watch_copy(key)  # the newest at most WATCH_HZ (counted as the stream's)

        def run(msg: Any, restart: bool) -> None:
            k = getattr(msg, "stamp_ns", 0)
            try:
                if latest and (restart or self._pending_params):  # (a state input: a tick)
                    with self.lock:
                        if restart:
                            self._new_clock(k)
                        self._params_due(k)
                if locked:
                    with self.lock:
                        handler(msg)
                else:
                    handler(msg)
            except Exception as e:  # noqa: BLE001 - the boundary: count, log, keep serving
                self.counters["handler_errors"] = self.counters.get("handler_errors", 0) + 1
                self.last_error = f"{stream} handler: {e!r}"[:300]
                log.error("handler for %s failed:\n%s", stream, traceback.format_exc())

        if not latest:
            def cb(sample: zenoh.Sample) -> None:
                got = accept(sample)
                if got is not None:
                    run(*got)

            self._decl.append(self.session.declare_subscriber(key, cb))
            return
        sub = self.session.declare_subscriber(key, zenoh.handlers.FifoChannel(LATEST_FIFO))
        self._decl.append(sub)
        fifo = sub.handler  # (taken once: `recv` on the handler, so `undeclare` ends it instead of racing it)

        def drain() -> None:
            """Blocks in Zenoh (the GIL let go) until a sample comes, then takes every sample waiting and handles
            the newest (`_take_newest`)."""
            try:
                while not self.stop_event.is_set():
                    got = self._take_newest(stream, accept, fifo, accept(fifo.recv()))
                    if got is not None:
                        run(*got)
            except zenoh.ZError:  # the subscriber undeclared (the service stopping): its FIFO closed
                return

        threading.Thread(target=drain, name=f"sub:{stream}", daemon=True).start()

    def _acceptor(self, stream: str, tp: type, validate: Callable[[Any], str | None] | None,
                  clock: bool) -> Callable[[zenoh.Sample], tuple[Any, bool] | None]:
        """Decode, validate and count a sample of input `stream` as it arrives: (the message, whether it starts the
        sim's clock over), or None (rejected, counted). clock: a state input, whose stamps keep the sim's clock."""
        dec = msgspec.json.Decoder(tp)
        st = self.inputs.setdefault(stream, _Input())

        def accept(sample: zenoh.Sample) -> tuple[Any, bool] | None:
            t_rx = time.monotonic_ns()
            try:
                msg = dec.decode(sample.payload.to_bytes())
                err = validate(msg) if validate else None
                if err:
                    if isinstance(err, PartError):  # one arm's part of a message of both: counted per arm too
                        part = f"{stream}/{err.part}"
                        self.part_rejected[part] = self.part_rejected.get(part, 0) + 1
                    raise ValueError(err)
            except (msgspec.DecodeError, ValueError, TypeError) as e:
                st.rejected += 1
                self.last_error = f"{stream}: {e}"[:300]
                return None
            restart = False
            if clock and (k := getattr(msg, "stamp_ns", None)) is not None:
                n0 = self.clock.reanchors
                err, restart = self.clock.take(k, t_rx)  # a state input: one message cannot move the clock
                if self.clock.reanchors != n0:
                    self.count("clock_reanchors")
                    log.warning("%s: %s: the stream's delay fell for good (its fresh stamps ahead of the clock for "
                                "%.2f s): its clock taken from %.3f s", self.name, stream,
                                SimClock.REANCHOR_NS / 1e9, k / 1e9)
                if err:
                    st.rejected += 1
                    self.last_error = f"{stream}: {err}"[:300]
                    return None
            st.n += 1
            st.last_rx = t_rx
            tp_ns = getattr(msg, "t_pub_ns", 0)
            if tp_ns:
                st.lat.append(t_rx - tp_ns)
            return msg, restart

        return accept

    def poller(self, key: str, tp: type, *, validate: Callable[[Any], str | None] | None = None,
               depth: int = 16) -> Callable[[], Any]:
        """An input the caller's own thread takes, instead of a Zenoh callback thread taking the GIL for every
        sample: `poll()` decodes, validates and counts every sample that arrived since the last poll (rejects are
        counted as in `subscribe`) and returns the newest valid message, or None. The samples wait in a Zenoh
        ring of `depth` (the oldest dropped beyond it): a poll per tick never holds up the publisher. For the
        sim's stepping thread, which takes its commands once per tick (commands are not state: no clock)."""
        stream = self.keys.stream(key) if key.startswith(self.keys.prefix + "/") else key
        self.declared_input(stream)  # a declared service polls only its declared inputs
        accept = self._acceptor(stream, tp, validate, clock=False)
        sub = self.session.declare_subscriber(key, zenoh.handlers.RingChannel(depth))
        self._decl.append(sub)

        def poll() -> Any:
            got = self._take_newest(stream, accept, sub)  # (superseded within one tick: never applied)
            return None if got is None else got[0]

        return poll

    def _take_newest(self, stream: str, accept: Callable[[zenoh.Sample], tuple[Any, bool] | None], src: Any,
                     got: tuple[Any, bool] | None = None) -> tuple[Any, bool] | None:
        """Every sample waiting in `src` (a Zenoh FIFO or ring: `try_recv`), each accepted (decoded, validated and
        counted) as it is taken, so none is dropped unseen; the newest accepted (message, clock restart), after
        `got` (one taken already), with a restart among the superseded ones carried over. The superseded ones are
        counted as `skipped/<stream>`."""
        while (sample := src.try_recv()) is not None:
            nxt = accept(sample)
            if nxt is None:
                continue
            if got is not None:
                self.count(f"skipped/{stream}")
                if got[1]:
                    nxt = (nxt[0], True)
            got = nxt
        return got

    def declared_input(self, stream: str):
        """The declaration of input `stream` (schemas/graph.py `Input`); None for a service not declared there;
        ValueError if the service is declared and `stream` is not one of its inputs."""
        if self.node is None:
            return None
        decl = self.node.input(stream)
        if decl is None:
            raise Undeclared(f"service {self.name} subscribes to {stream!r}, which schemas/graph.py does not "
                             "declare among its inputs")
        return decl

    def count(self, name: str, n: float = 1) -> None:
        self.counters[name] = self.counters.get(name, 0) + n

    def _new_clock(self, stamp_ns: int) -> None:
        self.count("clock_restarts")
        self._pending_params.clear()  # (due on the old clock's ticks)
        log.warning("%s: the sim clock went back to %.3f s (a restarted sim): starting over", self.name,
                    stamp_ns / 1e9)
        self.on_new_clock(stamp_ns)

    # ---- hooks -----------------------------------------------------------------------------------
    def setup(self) -> None:
        """Declare publishers and subscribers."""

    def main(self) -> None:
        """The service's own loop; default: serve callbacks until stopped."""
        wait_set(self.stop_event)

    def on_params(self, new: Any) -> None:
        """Apply a validated new config section (called under the lock)."""
        self.cfg = new

    def on_estop(self, engaged: bool) -> None:
        """Called under the lock when the e-stop latches or clears."""

    def on_alive(self, service: str, alive: bool) -> None:
        """Called under the lock when a service's liveliness token appears or goes."""

    def on_new_clock(self, stamp_ns: int) -> None:
        """The sim's clock started over at `stamp_ns` (seen on a latest-value input, before its handler runs):
        drop what is held from the old clock."""

    def close(self) -> None:
        """Release the core's resources (called once on stop)."""

    # ---- params ----------------------------------------------------------------------------------
    def params_dict(self) -> dict:
        return msgspec.to_builtins(self.cfg) if self.cfg is not None else {}

    def apply_params(self, upd: dict, from_ns: int | None = None) -> dict:
        """Validate and apply a partial change; return the params in force (from_ns: that will be). Raises
        ValueError. from_ns [ns of sim time] (`keys.params_from`): from the first tick stamped at or after it,
        applied just before the handler of that tick's state input (`latest` inputs: a service that has none, the
        sim, would hold it forever) runs, so a lockstep change lands on the tick its sender chose, not on whichever
        tick this service was at when it arrived; at once if this service is there already."""
        if self.cfg is None:
            raise ValueError(f"service {self.name} has no params")
        with self.lock:
            new = validate_change(self.section, self.cfg, self._launch_params, upd)
            if from_ns is not None and from_ns > self.stamp_ns:
                self._pending_params.append((from_ns, upd))  # (validated again on its tick, on the params then)
                self._pending_params.sort(key=lambda x: x[0])
                log.info("params from %.3f s: %s", from_ns / 1e9, upd)
                return msgspec.to_builtins(new)
            self._set_params(new, upd)
            return self.params_dict()

    def _set_params(self, new: Any, upd: dict) -> None:
        """(Under the lock.)"""
        self.on_params(new)
        self.cfg = new
        self._params_pub.send_applied(self.params_dict())
        log.info("params applied: %s", upd)

    def _params_due(self, stamp_ns: int) -> None:
        """Before the handler of a tick stamped `stamp_ns` (under the lock): the changes due by then. Their
        `params/<name>/applied` carries the tick handled before (`stamp_ns` not yet moved on): as for a change
        taken between two ticks, in force from the next one (how `locoman resim` places it)."""
        while self._pending_params and self._pending_params[0][0] <= stamp_ns:
            _, upd = self._pending_params.pop(0)
            try:
                self._set_params(validate_change(self.section, self.cfg, self._launch_params, upd), upd)
            except ValueError as e:
                self.count("params_rejected")
                self.last_error = f"params: {e}"[:300]

    def _on_params_query(self, q: zenoh.Query) -> None:
        try:
            if q.payload is not None and len(q.payload) > 0:
                upd = msgspec.json.decode(q.payload.to_bytes())
                out = self.apply_params(upd, params_from(q.attachment))
            else:
                out = self.params_dict()
            q.reply(q.key_expr, msgspec.json.encode(out))
        except (ValueError, msgspec.DecodeError) as e:
            self.count("params_rejected")
            self.last_error = f"params: {e}"[:300]
            q.reply_err(msgspec.json.encode({"error": str(e)}))

    def _on_params_put(self, sample: zenoh.Sample) -> None:
        try:
            self.apply_params(msgspec.json.decode(sample.payload.to_bytes()), params_from(sample.attachment))
        except (ValueError, msgspec.DecodeError) as e:
            self.count("params_rejected")
            self.last_error = f"params: {e}"[:300]

    # ---- diag ------------------------------------------------------------------------------------
    def diag(self) -> Diag:
        now = time.monotonic_ns()
        rates, ages, lat = {}, {}, {}
        dt = max(now - getattr(self, "_last_diag_ns", self._t0 * 1e9), 1) / 1e9
        for s, st in self.inputs.items():
            rates[s] = (st.n - st.n_at_diag) / dt
            st.n_at_diag = st.n
            ages[s] = (now - st.last_rx) / 1e6 if st.last_rx else -1.0
            if st.lat:
                lat[s] = latency_stats(st.lat)
                st.lat.clear()
        self._last_diag_ns = now
        cpu = time.process_time()  # this process: every thread, zenoh's included [s]
        self.counters["cpu_pct"] = round(100 * (cpu - getattr(self, "_last_cpu", cpu)) / dt, 1)
        self._last_cpu = cpu
        return Diag(service=self.name, t_pub_ns=now, seq=self._diag_seq, uptime_s=time.monotonic() - self._t0,
                    rates_hz=rates, ages_ms=ages, received={s: st.n for s, st in self.inputs.items()},
                    rejected={s: st.rejected for s, st in self.inputs.items()} | self.part_rejected,
                    published=dict(self.published),
                    latency=lat, counters=dict(self.counters, estop=float(self.estopped)),
                    last_error=self.last_error)

    def _diag_loop(self) -> None:
        pub = self.session.declare_publisher(self.keys.diag(self.name), encoding=zenoh.Encoding.APPLICATION_JSON,
                                             congestion_control=zenoh.CongestionControl.BLOCK)
        self._diag_seq = 0
        while not self.stop_event.wait(1.0):
            d = self.diag()
            pub.put(msgspec.json.encode(d))
            self._diag_seq += 1
        pub.undeclare()

    # ---- lifecycle -------------------------------------------------------------------------------
    def _on_estop(self, m: EStop) -> None:
        self._estop_puts += 1
        self._set_estop(m.engaged, f"by {m.source}: {m.reason}")

    def _set_estop(self, engaged: bool, why: str) -> None:
        """The latch to `engaged` (under the lock): if that changes it, logged with `why` and told to `on_estop`."""
        if engaged != self.estopped:
            self.estopped = engaged
            log.warning("e-stop %s %s", "ENGAGED" if engaged else "cleared", why)
            self.on_estop(engaged)

    def _on_estop_operator(self, m: EStop) -> None:
        """The operator's e-stop: it engages; it clears only if this service's graph file says the operator may
        (`GraphConfig.operator_clears_estop`, fixed at launch), else it is refused and counted."""
        if not m.engaged and not self.graph.operator_clears_estop:
            self.count("estop_clears_refused")
            if self.estopped:
                log.warning("e-stop clear from the operator (%s) refused: this graph clears it only from the robot "
                            "side (operator_clears_estop = false)", m.source)
            return
        self._on_estop(m)

    def _learn_estop(self) -> None:
        """Serve this service's e-stop latch on `estop` queries and, before it acts, take the graph's (`estop.py`):
        it is engaged until then."""
        self._decl.append(self.session.declare_queryable(
            self.keys.estop, lambda q: reply_state(q, self.keys, self.name, self._estop_known, self.estopped)))
        n_puts = self._estop_puts
        engaged = ask_state(self.session, self.keys, self.name, lambda: set(self.alive))
        with self.lock:
            if self._estop_puts == n_puts:  # (an e-stop put while asking is newer than the answers)
                self.estopped = engaged
                if engaged:
                    log.warning("e-stop ENGAGED (the graph's state when this service started)")
                    self.on_estop(True)
            self._estop_known = True

    def _on_liveliness(self, sample: zenoh.Sample) -> None:
        svc = service_of_alive(str(sample.key_expr))
        up = sample.kind == zenoh.SampleKind.PUT
        if svc == SIM:
            self.clock.on_sim(up)
        with self.lock:
            (self.alive.add if up else self.alive.discard)(svc)
            self.on_alive(svc, up)
            asks = up and self._estop_known and svc not in (self.name, ROUTER)
        if asks:  # (not in the callback: the query waits for answers)
            threading.Thread(target=self._relearn_estop, args=(svc,), name="estop-ask", daemon=True).start()

    def _relearn_estop(self, joined: str) -> None:
        """`joined`'s token appeared: engage if the graph's latch, asked again, is engaged (`estop.joined_latch`)."""
        hit = joined_latch(self.session, self.keys, joined, self.stop_event)
        if hit is None:
            return
        with self.lock:
            if not self.estopped:
                self.count("estop_learnt")
                self._set_estop(True, f"by {hit.source}'s latch, asked when {joined} appeared ({hit.reason})")

    def _start(self) -> None:
        svc = self

        class _ParamsPub:
            def __init__(self) -> None:
                self.pub = svc.session.declare_publisher(
                    svc.keys.params_applied(svc.name), encoding=zenoh.Encoding.APPLICATION_JSON,
                    congestion_control=zenoh.CongestionControl.BLOCK)
                self.seq = 0

            def send_applied(self, params: dict) -> None:
                m = ParamsApplied(service=svc.name, stamp_ns=svc.stamp_ns, seq=self.seq, params=params)
                self.pub.put(msgspec.json.encode(m))
                self.seq += 1

        self._params_pub = _ParamsPub()
        self.setup()
        self.subscribe(self.keys.estop, EStop, self._on_estop)
        self.subscribe(self.keys.estop_operator, EStop, self._on_estop_operator)
        self._decl.append(self.session.liveliness().declare_subscriber(
            self.keys.alive_all, self._on_liveliness, history=True))
        self._learn_estop()
        self._decl.append(self.session.declare_queryable(self.keys.params(self.name), self._on_params_query,
                                                         complete=True))
        self._decl.append(self.session.declare_subscriber(self.keys.params(self.name), self._on_params_put))
        self._diag_thread = threading.Thread(target=self._diag_loop, name="diag", daemon=True)
        self._diag_thread.start()
        self._params_pub.send_applied(self.params_dict())
        # The token last: when it is visible, the service is ready.
        self._raise(first=False)
        self._token = self.session.liveliness().declare_token(self.keys.alive(self.name))
        log.info("ready (%s)", self.keys.alive(self.name))

    def stop(self, *_: Any) -> None:
        self.stop_event.set()

    def run(self) -> int:
        on_stop_signals(self.stop)
        sys.setswitchinterval(0.0005)  # hand the GIL over quickly between callback threads [s]
        try:
            self._raise(first=True)
            self._start()
            self.main()
        except LocomanError as e:  # refused on purpose (config, environment): the message says why and what to do
            log.error("%s", e)
            return 2
        finally:
            self.stop_event.set()
            try:
                self._token.undeclare()
            except Exception:  # noqa: BLE001 - shutting down (or never declared); the session close cleans up
                pass
            self.close()
            for dcl in reversed(self._decl):
                try:
                    dcl.undeclare()
                except Exception:  # noqa: BLE001 - already gone with its session; nothing left to release
                    pass
            self.session.close()
            log.info("stopped")
        return 0
