"""`locoman replay FILE`: republish a recorded session on Zenoh with its recorded timing.

    locoman replay FILE [--graph G] [--set KEY=VALUE ...] [--rate R] [--loop] [--start S] [--end S]
                        [--include GLOB ...] [--exclude GLOB ...] [--paused] [--replace SERVICE ...]
                        [--allow-commands] [--no-keys]

- Timing: each message is published at its recorded log time relative to the first one, divided by
  `--rate` (`--rate inf`: as fast as possible); the schedule is absolute, so lateness does not add up.
- `--start`/`--end` [s] are offsets from the file's first message; `--loop` starts over at the end.
- Streams: `--include`/`--exclude` globs on the stream part of the key (`operator/*`, `cmd/**`, `vtr/left`;
  fnmatch, so `*` also matches `/`). `diag/*` and `params/*/applied` are not replayed unless an include
  glob names them; liveliness (`@alive/*`) is never republished.
- `--replace SERVICE`: replay only what that service published (from its recorded `diag/<service>`, else
  ingest's `operator/**` and `mode`) into a LIVE graph that runs without it, and hold its liveliness token
  `@alive/<service>` meanwhile, so the controllers take the replay as that service (like dora's
  `replay --replace`). With a lockstep graph the recorded messages are paced by the live sim instead: the
  messages stamped k are published when the live `state/joints` of stamp k arrives (start the replay before
  the live sim starts stepping); when the recording has no more, the replay ends and drops the token.
- Safety: command keys (`cmd/...`) are refused onto a graph whose sim is alive (`@alive/sim`) unless
  `--allow-commands`: nothing at all is published before the replay has watched the graph's liveliness
  tokens for the `--wait` window (1 s), and a sim that comes up later stops it before its next command.
  (The live sim also rejects, and counts, a command stamped ahead of its clock.)
- Controls: with a terminal on stdin, space pauses/resumes, right arrow steps one message (while paused),
  up/down change the rate by 10 %, q quits (`--no-keys`: off). SIGUSR1 toggles pause, SIGUSR2 steps.
  A progress bar goes to stderr when it is a terminal.
"""

from __future__ import annotations

import argparse
import fnmatch
import math
import os
import queue
import select
import signal
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import msgspec

from locoman.schemas.config import VIEW_RATE_HZ
from locoman.schemas.keys import Stream
from locoman.sessions.reader import Scan, stream_of

DEFAULT_EXCLUDE = (Stream.DIAGS, Stream.PARAMS_APPLIED)  # not replayed unless an include glob names them
NEVER = (Stream.ALIVE,)  # liveliness is recorded, never republished
COMMANDS = Stream.CMDS
# What a service publishes, if its recorded diag does not say (the stream globs of --replace).
REPLACE_FALLBACK = {"ingest": (Stream.OPERATOR_ALL, Stream.MODE)}


class ReplayError(RuntimeError):
    """A replay that cannot start; the message says why and what to do."""


def _match(stream: str, globs) -> bool:
    return any(fnmatch.fnmatchcase(stream, g) for g in globs)


def select_streams(streams, include=(), exclude=()) -> list[str]:
    """The streams to replay: those matching an include glob (all if none), minus the exclude globs,
    minus DEFAULT_EXCLUDE unless an include glob matches them, never liveliness."""
    out = []
    for s in streams:
        if _match(s, NEVER) or _match(s, exclude):
            continue
        if include:
            if _match(s, include):
                out.append(s)
        elif not _match(s, DEFAULT_EXCLUDE):
            out.append(s)
    return sorted(out)


# ---- the file -----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Item:
    log_ns: int  # [ns] receive time in the recording
    stamp_ns: int  # [ns] the message's stamp (sim time); = log_ns for messages without one
    stream: str
    data: bytes


class Recording:
    """A finished (indexed) MCAP file of a locoman session."""

    def __init__(self, path: str | Path) -> None:
        from mcap.exceptions import McapError
        from mcap.reader import make_reader

        self.path = Path(path)
        if not self.path.is_file():
            raise ReplayError(f"no such file: {self.path}")
        self._f = open(self.path, "rb")  # noqa: SIM115 - closed in close()
        err: Exception | None = None
        try:
            self.reader = make_reader(self._f)
            summary = self.reader.get_summary()
        except (McapError, ValueError, OSError) as e:
            summary = None
            err = e
        self._items: list[Item] | None = None  # a file without its index: every complete message, in order
        self.note = ""
        self.topic_stream: dict[str, str] = {}
        self.counts: dict[str, int] = {}
        if summary is None or summary.statistics is None:
            self._f.close()
            self._read_unindexed(err or "no summary statistics")
            return
        self.summary = summary
        self.start_ns = summary.statistics.message_start_time
        self.end_ns = summary.statistics.message_end_time
        for cid, ch in summary.channels.items():
            s = stream_of(ch, None)
            self.topic_stream[ch.topic] = s
            self.counts[s] = self.counts.get(s, 0) + summary.statistics.channel_message_counts.get(cid, 0)

    def _read_unindexed(self, why: object) -> None:
        """A file without its summary (a killed recorder): one sequential pass (sessions/reader.py Scan) up to
        its last complete chunk, every message kept, in log-time order."""
        from mcap.records import Channel, Message

        scan = Scan(self.path)
        chans: dict[int, str] = {}
        items: list[Item] = []
        for rec in scan:
            if isinstance(rec, Channel):
                chans[rec.id] = self.topic_stream[rec.topic] = stream_of(rec, None)
            elif isinstance(rec, Message) and rec.channel_id in chans:
                items.append(Item(rec.log_time, rec.publish_time, chans[rec.channel_id], rec.data))
        if not items:
            raise ReplayError(f"{self.path} is not an MCAP file with a complete message ({scan.error or why})")
        items.sort(key=lambda it: it.log_ns)
        for it in items:
            self.counts[it.stream] = self.counts.get(it.stream, 0) + 1
        self._items, self.start_ns, self.end_ns = items, items[0].log_ns, items[-1].log_ns
        self.note = (f"{self.path} has no index ({why}): read up to its last complete chunk; `locoman recover "
                     f"{self.path}` rewrites it whole")

    @property
    def streams(self) -> list[str]:
        return sorted(set(self.topic_stream.values()))

    def window(self, start_s: float, end_s: float | None) -> tuple[int, int]:
        """[t0, t1) in log time [ns] for offsets from the first message [s]."""
        t0 = self.start_ns + int(max(start_s, 0.0) * 1e9)
        t1 = self.end_ns + 1 if end_s is None else min(self.end_ns + 1, self.start_ns + int(end_s * 1e9))
        return t0, t1

    def items(self, streams, t0: int, t1: int) -> Iterator[Item]:
        want = set(streams)
        if self._items is not None:
            yield from (it for it in self._items if it.stream in want and t0 <= it.log_ns < t1)
            return
        topics = [t for t, s in self.topic_stream.items() if s in want]
        if not topics or t1 <= t0:
            return
        for _, ch, m in self.reader.iter_messages(topics=topics, starting_at=t0, ending_before=t1,
                                                  log_time_order=True):
            yield Item(m.log_time, m.publish_time, self.topic_stream[ch.topic], m.data)

    def published_by(self, service: str) -> list[str]:
        """The streams `service` published, from the `published` counts of its last recorded diag."""
        topics = [t for t, s in self.topic_stream.items() if s == Stream.diag(service)]
        last: dict = {}
        if topics:
            for data in self._newest_first(Stream.diag(service), topics):
                try:
                    last = msgspec.json.decode(data).get("published", {})
                except (msgspec.DecodeError, AttributeError):
                    continue
                if last:
                    break
        return sorted(s for s in last if isinstance(s, str))

    def _newest_first(self, stream: str, topics: list[str]) -> Iterator[bytes]:
        if self._items is not None:
            yield from (it.data for it in reversed(self._items) if it.stream == stream)
            return
        for _, _, m in self.reader.iter_messages(topics=topics, log_time_order=True, reverse=True):
            yield m.data

    def close(self) -> None:
        self._f.close()


def replace_globs(rec: Recording, service: str) -> tuple[str, ...]:
    got = rec.published_by(service)
    if got:
        return tuple(got)
    if service in REPLACE_FALLBACK:
        return REPLACE_FALLBACK[service]
    raise ReplayError(f"the recording has no diag/{service} saying what {service} published, and there is no "
                      f"default for it (known: {', '.join(REPLACE_FALLBACK)}); use --include instead")


# ---- pacing -------------------------------------------------------------------------------------------
class Pacer:
    """When each message is due [perf_counter s]: an anchor (wall, log) and a rate; pause, step and rate
    changes re-anchor. The controls only set plain attributes (safe from signal handlers and the key
    thread); `wait` polls them while it waits."""

    POLL_S = 0.02  # [s] how often a long wait or a pause looks at the controls

    def __init__(self, rate: float, paused: bool = False) -> None:
        if not rate > 0:
            raise ReplayError(f"--rate must be > 0 (inf: as fast as possible), got {rate}")
        self.rate = rate
        self.paused = paused
        self.steps = 0
        self.stop = threading.Event()
        self._anchor: tuple[float, int] | None = None
        self.pos_ns = 0  # log time of the last message published

    def toggle(self) -> None:
        self.paused = not self.paused
        self._anchor = None  # resume from now

    def step(self) -> None:
        """One message (while paused; ignored while playing)."""
        if self.paused:
            self.steps += 1

    def set_rate(self, r: float) -> None:
        """A new rate from now on, keeping the current position."""
        self.rate = min(max(r, 1e-3), 1e3)
        self._anchor = (time.perf_counter(), self.pos_ns) if self.pos_ns else None

    def restart(self) -> None:
        """A new pass (--loop): the next message is due now."""
        self._anchor = None

    def wait(self, log_ns: int, tick=None) -> bool:
        """Sleep until `log_ns` is due; False if stopped. `tick()` is called while waiting long."""
        while not self.stop.is_set():
            if self.paused:
                if self.steps > 0:
                    self.steps -= 1
                    self._anchor = None
                    return True
                time.sleep(self.POLL_S)
                if tick:
                    tick()
                continue
            a = self._anchor
            if a is None:
                self._anchor = (time.perf_counter(), log_ns)
                return True
            if math.isinf(self.rate):
                return True
            dt = a[0] + (log_ns - a[1]) / 1e9 / self.rate - time.perf_counter()
            if dt <= 0:
                return True
            if dt > self.POLL_S:
                time.sleep(self.POLL_S)
                if tick:
                    tick()
            else:
                time.sleep(dt)
        return False


class TerminalKeys:
    """Terminal keys (stdin a TTY): space pause, right arrow step, up/down rate, q quit."""

    def __init__(self, pacer: Pacer) -> None:
        import termios
        import tty

        self.pacer = pacer
        self.fd = sys.stdin.fileno()
        self._old = termios.tcgetattr(self.fd)
        tty.setcbreak(self.fd)
        self._t = threading.Thread(target=self._loop, daemon=True, name="replay-keys")
        self._t.start()

    def _loop(self) -> None:
        p = self.pacer
        while not p.stop.is_set():
            r, _, _ = select.select([self.fd], [], [], 0.1)
            if not r:
                continue
            b = os.read(self.fd, 16)
            if b == b" ":
                p.toggle()
            elif b == b"\x1b[C":
                p.step()
            elif b == b"\x1b[A":
                p.set_rate(p.rate * 1.1 if not math.isinf(p.rate) else 1e3)
            elif b == b"\x1b[B":
                p.set_rate(p.rate / 1.1 if not math.isinf(p.rate) else 1e3)
            elif b in (b"q", b"Q"):
                p.stop.set()

    def close(self) -> None:
        import termios

        termios.tcsetattr(self.fd, termios.TCSADRAIN, self._old)


class Progress:
    """One line on stderr, updated in place (only if stderr is a terminal)."""

    def __init__(self, t0: int, t1: int, pacer: Pacer, enabled: bool) -> None:
        self.t0, self.span = t0, max(t1 - t0, 1)
        self.pacer = pacer
        self.enabled = enabled
        self.n = 0
        self.loop = 0
        self.note = ""
        self._last = 0.0

    def draw(self, force: bool = False) -> None:
        now = time.monotonic()
        if not self.enabled or (not force and now - self._last < 0.1):
            return
        self._last = now
        p = self.pacer
        frac = min(max((p.pos_ns - self.t0) / self.span, 0.0), 1.0) if p.pos_ns else 0.0
        w = 30
        bar = "#" * int(frac * w) + "-" * (w - int(frac * w))
        rate = "max" if math.isinf(p.rate) else f"x{p.rate:.2f}"
        state = "paused" if p.paused else self.note or "playing"
        loop = f" loop {self.loop + 1}" if self.loop else ""
        sys.stderr.write(f"\r[{bar}] {frac * self.span / 1e9:7.2f}/{self.span / 1e9:.2f} s {rate} "
                         f"{self.n} msgs {state}{loop}   ")
        sys.stderr.flush()

    def done(self) -> None:
        if self.enabled:
            self.draw(force=True)
            sys.stderr.write("\n")
            sys.stderr.flush()


# ---- the replay -----------------------------------------------------------------------------------------
class Replayer:
    def __init__(self, rec: Recording, session, keys, streams: list[str], t0: int, t1: int, pacer: Pacer,
                 progress: Progress, guard: threading.Event | None = None, guarded: set[str] = frozenset(),
                 view_rate_hz: float = VIEW_RATE_HZ) -> None:
        """guard: once set, the `guarded` streams are not published any more (a sim came up: commands).
        view_rate_hz: the live graph's."""
        from locoman.shell.publish import StreamPublisher

        self.rec, self.session, self.keys = rec, session, keys
        self.streams, self.t0, self.t1 = streams, t0, t1
        self.pacer, self.progress = pacer, progress
        # a viewed stream is mirrored on @view/ as the live graph's are, so the panel shows the replay too
        self.pubs = {s: StreamPublisher(session, keys, s, view_rate_hz=view_rate_hz) for s in streams}
        self.guard, self.guarded = guard, guarded
        self.sent = 0

    def wait_subscribers(self, timeout: float) -> bool:
        """Give Zenoh up to `timeout` s to tell the publishers about the subscribers, so the first messages
        are not sent to nobody (a replay without any subscriber still runs after the timeout)."""
        deadline = time.monotonic() + timeout
        while True:  # asked at least once: after the roster's window the session knows the subscribers already
            if any(p.matching_status.matching for p in self.pubs.values()):
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.01)

    def close(self) -> None:
        for p in self.pubs.values():
            p.undeclare()

    def _put(self, it: Item) -> None:
        if self.guard is not None and self.guard.is_set() and it.stream in self.guarded:
            return
        self.pubs[it.stream].put(it.data)
        self.sent += 1
        self.pacer.pos_ns = it.log_ns
        self.progress.n = self.sent

    def by_time(self, loop: bool) -> int:
        """Publish at the recorded timing (scaled by the rate), once or over and over."""
        p, pr = self.pacer, self.progress
        while True:
            p.restart()
            for it in self.rec.items(self.streams, self.t0, self.t1):
                if not p.wait(it.log_ns, pr.draw):
                    return self.sent
                self._put(it)
                pr.draw()
            if not loop or p.stop.is_set() or self.sent == 0:
                return self.sent
            pr.loop += 1

    def by_ticks(self, state_key: str, idle_timeout_s: float = 0.0) -> int:
        """Lockstep --replace: publish the recorded messages stamped <= k when the live state of stamp k
        arrives (sessions/ticks.py); end when the recording has nothing left."""
        from locoman.sessions.ticks import TickFeed

        p, pr = self.pacer, self.progress
        feed = TickFeed()
        feed.listen(self.session, state_key)
        it = self.rec.items(self.streams, self.t0, self.t1)
        nxt = next(it, None)

        def new(k: int) -> None:
            nonlocal nxt
            batch = []
            while nxt is not None and (nxt.stamp_ns <= k or nxt.stamp_ns == nxt.log_ns):  # (no stamp)
                self._put(nxt)
                batch.append(nxt)
                nxt = next(it, None)
            feed.take(k, batch)

        pr.note = "waiting for the live sim"
        try:
            while nxt is not None and not p.stop.is_set():
                try:
                    k = feed.get(timeout=0.1)
                except queue.Empty:
                    pr.draw()
                    continue
                pr.note = ""
                feed.step(k, new, lambda b: self.pubs[b.stream].put(b.data))
                pr.draw()
            # the last recorded tick is out: hold the token until the sim has stepped past it (its
            # controllers used it), so dropping the token cannot void the last tick's input
            deadline = time.monotonic() + 2.0
            while nxt is None and not p.stop.is_set() and time.monotonic() < deadline:
                try:
                    if feed.get(timeout=0.1) > feed.last_k:
                        break
                except queue.Empty:
                    pass
        finally:
            feed.close()
        return self.sent


def _refusal(cmds: list[str], keys) -> str:
    return (f"refusing to publish command streams ({', '.join(cmds)}) onto a graph whose sim is alive "
            f"({keys.alive('sim')}): they would drive the robot. Exclude them (--exclude 'cmd/**'), or pass "
            "--allow-commands if that is what you want")


def run(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="locoman replay", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("file")
    ap.add_argument("--graph", default=None, help="the live graph's file (TOML/JSON); default deploy/local.toml")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a graph field")
    ap.add_argument("--rate", type=float, default=1.0, help="speed factor (2: twice as fast; inf: no pacing)")
    ap.add_argument("--loop", action="store_true", help="start over at the end")
    ap.add_argument("--start", type=float, default=0.0, metavar="S", help="begin S seconds into the file [s]")
    ap.add_argument("--end", type=float, default=None, metavar="S", help="stop S seconds into the file [s]")
    ap.add_argument("--include", action="append", default=[], metavar="GLOB", help="replay only these streams")
    ap.add_argument("--exclude", action="append", default=[], metavar="GLOB", help="do not replay these streams")
    ap.add_argument("--paused", action="store_true", help="start paused (space or SIGUSR1 resumes)")
    ap.add_argument("--replace", action="append", default=[], metavar="SERVICE",
                    help="stand in for SERVICE in a live graph: its streams only, holding @alive/SERVICE")
    ap.add_argument("--allow-commands", action="store_true", help="publish cmd/* even onto a graph with a live sim")
    ap.add_argument("--no-keys", action="store_true", help="no terminal key controls")
    ap.add_argument("--wait", type=float, default=1.0, metavar="S",
                    help="discovery window before the first message [s]: with command streams (no "
                         "--allow-commands) all of it is spent watching for a live sim; else it ends once "
                         "subscribers are known")
    args = ap.parse_args(argv)
    try:
        return _run(args)
    except ReplayError as e:
        print(f"locoman replay: error: {e}", file=sys.stderr)
        return 2


def _run(args) -> int:
    from locoman.graph_client import wait_connected
    from locoman.launch import parse_sets
    from locoman.schemas.config import load_graph
    from locoman.schemas.keys import Keys as KeyLayout
    from locoman.schemas.keys import check_name
    from locoman.shell.roster import QUIET_S, Roster
    from locoman.shell.session import open_session

    try:
        g = load_graph(args.graph, parse_sets(args.set))
        for s in args.replace:
            check_name("service", s)
    except (ValueError, OSError) as e:
        raise ReplayError(str(e)) from e
    if args.end is not None and args.end <= args.start:
        raise ReplayError(f"--end {args.end} must be after --start {args.start}")
    rec = Recording(args.file)
    if rec.note:
        print(f"locoman replay: {rec.note}", file=sys.stderr)
    try:
        include = list(args.include)
        for svc in args.replace:
            include += replace_globs(rec, svc)
        streams = select_streams(rec.streams, include, args.exclude)
        if not streams:
            raise ReplayError(f"no stream of {rec.path} is selected; the file has: {', '.join(rec.streams)}")
        t0, t1 = rec.window(args.start, args.end)
        keys = KeyLayout(g.robot)
        pacer = Pacer(args.rate, args.paused)
        session = open_session(g.zenoh)
        try:
            wait_connected(session)
            cmds = [s for s in streams if fnmatch.fnmatchcase(s, COMMANDS)]
            t_wait = time.monotonic() + args.wait  # one discovery window for the roster and the subscribers
            roster = Roster(session, keys)
            # nothing is published before the roster has had the discovery window: a sim seen in it (command
            # streams) or the replaced service alive refuses the replay; a sim seen later stops it (_play)
            guard_cmds = bool(cmds) and not args.allow_commands
            roster.refuse = ({"sim"} if guard_cmds else set()) | set(args.replace)
            # commands: the whole window (safety); a replaced service only: until the tokens are quiet, so a
            # replay started before its lockstep graph holds the token before the sim steps
            up = roster.settle(args.wait, None if guard_cmds else QUIET_S) if roster.refuse else set()
            if cmds and not args.allow_commands and "sim" in up:
                raise ReplayError(_refusal(cmds, keys))
            for svc in args.replace:
                if svc in up:
                    raise ReplayError(f"{svc} is alive in the graph ({keys.alive(svc)}): stop it (or start the "
                                      f"graph with [launch.{svc}] enabled = false) before replacing it")
            roster.refuse = {"sim"} if guard_cmds else set()
            return _play(args, g, rec, session, keys, streams, t0, t1, pacer, roster, t_wait)
        finally:
            session.close()
    finally:
        rec.close()


def _play(args, g, rec, session, keys, streams, t0, t1, pacer: Pacer, roster, t_wait: float) -> int:
    tty_keys = None
    if not args.no_keys and sys.stdin is not None and sys.stdin.isatty():
        tty_keys = TerminalKeys(pacer)
    progress = Progress(t0, t1, pacer, enabled=sys.stderr.isatty())
    cmds = [s for s in streams if fnmatch.fnmatchcase(s, COMMANDS)]
    roster.on_refused = pacer.stop.set  # a sim that comes up while commands are being replayed: stop
    rp = Replayer(rec, session, keys, streams, t0, t1, pacer, progress,
                  guard=roster.refused if roster.refuse else None, guarded=set(cmds), view_rate_hz=g.view_rate_hz)
    tokens = [session.liveliness().declare_token(keys.alive(s)) for s in args.replace]

    def on_signal(*_) -> None:
        pacer.stop.set()

    old = {}
    if threading.current_thread() is threading.main_thread():
        for sig, fn in ((signal.SIGINT, on_signal), (signal.SIGTERM, on_signal),
                        (signal.SIGUSR1, lambda *_: pacer.toggle()), (signal.SIGUSR2, lambda *_: pacer.step())):
            old[sig] = signal.signal(sig, fn)
    n_sel = sum(rec.counts.get(s, 0) for s in streams)
    lockstep = bool(args.replace) and g.clock == "lockstep"
    mode = "paced by the live sim (lockstep)" if lockstep else (
        "as fast as possible" if math.isinf(pacer.rate) else f"at rate {pacer.rate:g}")
    print(f"replaying {len(streams)} streams ({n_sel} messages in the file) of {rec.path} {mode}"
          + (f", standing in for {', '.join(args.replace)}" if args.replace else ""), flush=True)
    t_start = t_wait - args.wait  # the time printed includes the discovery window, as before
    try:
        rp.wait_subscribers(max(t_wait - time.monotonic(), 0.0))  # what the roster left of --wait
        if lockstep:
            if args.loop or args.rate != 1.0:
                print("note: --loop and --rate do not apply when the live lockstep sim paces the replay",
                      file=sys.stderr)
            n = rp.by_ticks(keys.state_joints)
        else:
            n = rp.by_time(args.loop)
    finally:
        progress.done()
        pacer.stop.set()
        if tty_keys is not None:
            tty_keys.close()
        for sig, h in old.items():
            signal.signal(sig, h)
        for t in tokens:
            t.undeclare()
        roster.close()
        rp.close()
    if roster.refused.is_set():
        print(f"locoman replay: error: a sim came up; stopped. {_refusal(cmds, keys)}", file=sys.stderr)
        return 2
    wall = time.monotonic() - t_start
    print(f"replayed {n} messages on {len(streams)} streams in {wall:.2f} s", flush=True)
    return 0
