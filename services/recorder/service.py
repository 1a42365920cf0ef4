"""The recorder service: everything under `locoman/<robot>/**` (and the services' liveliness) into MCAP.

The Zenoh callback only stamps the receive time and queues the raw sample; a writer thread decodes,
counts and writes (`SessionWriter`), so a slow disk or a burst never makes Zenoh drop anything: when the
queue is full (`queue_max`) the callback waits, which pushes back on the publishers instead (BLOCK in
lockstep: they wait; DROP in real time: what does not fit in the links' queues is lost, and counted as gaps).
In a real-time graph the recorder's threads run SCHED_FIFO one below the control path, so its receive keeps up
with the streams, and its writer at normal priority, on what the loop leaves (`rt_priority`).
SIGINT/SIGTERM first take in what was still on its way (until the stream is quiet for QUIET_S, at most
DRAIN_MAX_S), then drain the queue and finish the file (complete and indexed); the counts, with every
sequence gap, are logged at the end and published in diag counters.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from datetime import datetime
from pathlib import Path

import msgspec
import zenoh

from locoman.schemas.config import GraphConfig
from locoman.schemas.graph import RECORDER, node
from locoman.schemas.keys import Keys, service_of_alive
from locoman.shell.roster import wait_direct_links
from locoman.shell.sched import name_thread, normal_thread
from locoman.shell.service import Service, _Input

from .writer import SessionWriter, format_summary, free_path, session_info, wall_offset_ns

log = logging.getLogger("locoman")

_STOP = None  # queue sentinel
# at a stop, what was sent before it is still on its way (in Zenoh's buffers, behind a busy GIL): recorded until
# nothing has come for QUIET_S, for at most DRAIN_MAX_S [s] (a graph still running is cut there)
QUIET_S = 0.3
DRAIN_MAX_S = 3.0


def expand_out(pattern: str, robot: str) -> Path:
    """`out` with `{robot}` and `{time}` (local time, YYYYmmdd-HHMMSS) expanded."""
    return Path(pattern.format(robot=robot, time=datetime.now().strftime("%Y%m%d-%H%M%S")))


class RecorderService(Service):
    """Records the graph. Any service name works (`locoman record` runs one as `record-<pid>`); the params
    section is always `recorder`."""

    def __init__(self, name: str, graph: GraphConfig, out: str | Path | None = None, *,
                 overwrite: bool = False) -> None:
        super().__init__(name, graph)
        self.section = node(RECORDER).section
        self.cfg = graph.recorder
        p = Path(out) if out is not None else expand_out(self.cfg.out, graph.robot)
        self.out = p if overwrite else free_path(p)
        self.q: queue.SimpleQueue = queue.SimpleQueue()
        self.writer: SessionWriter | None = None
        self.summary = ""
        self.queue_full = 0
        self.queue_peak = 0
        self._werr: BaseException | None = None
        self._closing = False  # set on stop: the callbacks drop what comes after
        self._rx_ns = 0  # the newest sample's arrival [ns, the recording's clock]
        self._qmax = self.cfg.queue_max
        self.recorded = [Keys(r) for r in (self.cfg.robots or [graph.robot])]  # the robots recorded
        self._thread: threading.Thread | None = None  # the writer (`setup`)
        self._arrived: dict[str, int] = {}  # messages received per key (the writer may be behind: its own counts)

    # ---- setup -----------------------------------------------------------------------------------
    def setup(self) -> None:
        c = self.cfg
        self.offset_ns = wall_offset_ns()
        meta, atts = session_info(self.graph, self.offset_ns)
        self.writer = SessionWriter(self.out, prefix=[k.prefix for k in self.recorded], meta=meta, attachments=atts,
                                    flush_s=c.flush_s, split_mb=c.split_mb, split_s=c.split_s, exclude=c.exclude,
                                    validate=c.validate)
        log.info("recording %s to %s", ", ".join(k.all for k in self.recorded), self.out)
        self._thread = threading.Thread(target=self._write_loop, name="recorder-writer", daemon=True)
        self._thread.start()
        q, mono, off = self.q, time.monotonic_ns, self.offset_ns
        put, PUT, arrived = q.put, zenoh.SampleKind.PUT, self._arrived

        def on_sample(s: zenoh.Sample) -> None:
            t = mono() + off
            if s.kind != PUT or self._closing:
                return
            self._rx_ns = t
            if q.qsize() >= self._qmax:
                self._push_back()
            key = str(s.key_expr)
            arrived[key] = arrived.get(key, 0) + 1
            put((key, s.payload.to_bytes(), t))

        def on_alive(s: zenoh.Sample) -> None:
            t = mono() + off
            if self._closing:
                return
            up = s.kind == PUT
            body = msgspec.json.encode({"service": service_of_alive(str(s.key_expr)), "alive": up})
            put((str(s.key_expr), body, t))

        self._wait_peers()
        self._subs = [self.session.declare_subscriber(k.all, on_sample) for k in self.recorded]
        # Liveliness (services appearing and going) is recorded too, on `@alive/<service>` channels.
        self._lsubs = [self.session.liveliness().declare_subscriber(k.alive_all, on_alive, history=True)
                       for k in self.recorded]

    def _wait_peers(self) -> None:
        """Joining a running graph: its direct links to the services up before subscribing (`wait_direct_links`)."""
        want, links = wait_direct_links(self.session, self.recorded)
        if want:
            log.info("joined a running graph: linked directly to %d of the %d services up", links, want)

    def _push_back(self) -> None:
        """Called on the Zenoh thread when the queue is full: wait until the writer catches up."""
        self.queue_full += 1
        while self.q.qsize() >= self._qmax and self._thread.is_alive() and not self._closing:
            time.sleep(0.001)

    def on_params(self, new) -> None:
        self._qmax = new.queue_max
        self.q.put(("", new, 0))  # applied on the writer thread, in order with the messages

    # ---- the writer thread -------------------------------------------------------------------------
    def rt_priority(self) -> int:
        """The graph's recorder in real time: one below the control path's SCHED_FIFO priority (none if that is 1),
        so that its receive keeps up (at normal priority it lost 3-6 % of the messages at 1 kHz, which real time
        publishes with DROP: `GraphConfig.blocks`). Its writer thread stays at normal priority (`rt_keep`):
        it takes what the loop leaves, and a backlog it writes does not starve the router and the displays."""
        g = self.graph
        return g.rt_priority - 1 if self.node is not None and g.clock == "realtime" and g.rt_priority > 1 else 0

    def rt_keep(self) -> frozenset[int]:
        """The writer thread, once started (`setup`; the first raise comes before it): it lowers itself as it
        starts, and a raise that comes first leaves it alone."""
        return frozenset() if self._thread is None else frozenset({self._thread.native_id})

    def _write_loop(self) -> None:
        name_thread("recorder-writer")
        normal_thread()  # (it inherits the main thread's SCHED_FIFO in a real-time graph)
        w = self.writer
        assert w is not None
        q, mono, off = self.q, time.monotonic_ns, self.offset_ns
        idle_s = min(self.cfg.flush_s / 4, 0.1)
        try:
            while True:
                try:
                    item = q.get(timeout=idle_s)
                except queue.Empty:
                    w.tick(mono() + off)
                    continue
                if item is _STOP:
                    break
                key, data, t = item
                if not key:
                    c = data
                    w.set_params(flush_s=c.flush_s, split_mb=c.split_mb, split_s=c.split_s, exclude=c.exclude)
                    continue
                w.write(key, data, t)
                qs = q.qsize()
                if qs > self.queue_peak:
                    self.queue_peak = qs
        except BaseException as e:  # noqa: BLE001 - the writer died (disk full?): report it and stop the service
            self._werr = e
            self.last_error = f"writer: {e!r}"[:300]
            log.exception("recorder writer failed")
            self.stop_event.set()

    def _update_counters(self) -> None:
        w = self.writer
        if w is None:
            return
        chans = list(w.channels.values())  # a snapshot: the writer thread adds channels
        gaps = 0
        for ch in chans:
            gaps += ch.stats.gaps
            if ch.stats.gaps:
                self.counters[f"gaps/{ch.stats.stream}"] = ch.stats.gaps
        self.counters.update(recorded=w.messages, gaps=gaps, decode_errors=sum(c.stats.decode_errors for c in chans),
                             excluded=w.excluded, files=len(w.paths), queue=self.q.qsize(),
                             queue_peak=self.queue_peak, queue_full=self.queue_full)

    def diag(self):
        self._update_counters()
        if self.writer is not None:  # per recorded stream: received (and its rate) as they arrive; rejected and
            # ages from the writer's counts (`recorded`, `queue`: how far it is behind)
            for key, ch in list(self.writer.channels.items()):
                st = self.inputs.get(ch.stats.stream)
                if st is None:
                    st = self.inputs[ch.stats.stream] = _Input()
                st.n, st.rejected = self._arrived.get(key, ch.stats.messages), ch.stats.decode_errors
                st.last_rx = ch.stats.last_ns - self.offset_ns if ch.stats.last_ns else 0
        return super().diag()

    # ---- lifecycle ---------------------------------------------------------------------------------
    def _drain_in_flight(self) -> None:
        """Keep recording until the stream has been quiet for QUIET_S (what was sent before the stop is in), or
        DRAIN_MAX_S has passed."""
        t_end = time.monotonic() + DRAIN_MAX_S
        while time.monotonic() < t_end:
            quiet_s = (time.monotonic_ns() + self.offset_ns - self._rx_ns) / 1e9
            if quiet_s >= QUIET_S:
                return
            time.sleep(QUIET_S - quiet_s)

    def close(self) -> None:
        """Stop recording, drain the queue, finish the file, log the counts; then let go of Zenoh. The file
        is finished before any Zenoh call, so it is complete even if the session were slow to close."""
        if self.writer is not None:
            self._drain_in_flight()
        self._closing = True
        if self.writer is not None:
            self.q.put(_STOP)
            self._thread.join()
            stats = self.writer.close()
            self._update_counters()
            self.summary = format_summary(stats, self.writer.paths)
            for line in self.summary.splitlines():
                (log.warning if line.startswith("  ") else log.info)("%s", line)
        for s in getattr(self, "_subs", []) + getattr(self, "_lsubs", []):
            if s is not None:
                try:
                    s.undeclare()
                except Exception:  # noqa: BLE001 - the session may be closing already
                    pass
        if self._werr is not None:
            raise RuntimeError(f"recorder writer failed: {self._werr!r}") from self._werr
