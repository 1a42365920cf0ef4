"""The launcher: starts a graph's services as separate processes in dependency order, waits for each one's
liveliness token (with a timeout and an error naming the service), prefixes their log lines, prints a
status table and the panel URL, restarts crashed services by policy, and stops them in order on Ctrl-C
(operator first, recorder and router last, so the recording is complete)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import msgspec
import zenoh

from locoman.registry import DEFAULT_ENABLED, SERVICES, stop_order
from locoman.schemas.config import RENAMED_SERVICES, GraphConfig, ServiceLaunch, load_graph
from locoman.schemas.graph import FOXGLOVE, INGEST, PANEL, RECORDER, ROUTER, SIM
from locoman.schemas.keys import CMD_BASE, DIAG, MODE, STATE_SCENE, VTR, Keys
from locoman.shell.publish import Throttle
from locoman.shell.roster import Roster
from locoman.shell.session import open_session
from locoman.shell.signals import on_stop_signals

RECORDER_LOSS_S = 10.0  # [s] of wall time: the launcher tells the recorder's new losses at most this often


class LaunchError(RuntimeError):
    pass


def die_with_parent() -> None:
    """In the child, before exec: get SIGTERM if the launcher dies (Linux prctl PR_SET_PDEATHSIG), so a
    killed launcher leaves no orphaned graph behind."""
    import ctypes

    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # 1 = PR_SET_PDEATHSIG
    except OSError:
        pass  # not Linux: the launcher's own stop() still stops its children


@dataclass
class Proc:
    name: str
    policy: ServiceLaunch
    popen: subprocess.Popen | None = None
    restarts: int = 0
    started: float = 0.0
    exit_codes: list[int] = field(default_factory=list)


def resolve(graph_path: str | None, overrides: dict | None) -> tuple[GraphConfig, Path]:
    """Validate the graph (with overrides) and write the resolved config where the services read it."""
    g = load_graph(graph_path, overrides)
    return g, _write(g)


def _write(g: GraphConfig) -> Path:
    fd, p = tempfile.mkstemp(prefix="locoman-graph-", suffix=".json")
    with os.fdopen(fd, "wb") as f:
        f.write(msgspec.json.encode(g))
    return Path(p)


def enabled_services(g: GraphConfig, host: str = "local") -> list[str]:
    out = []
    for n in SERVICES:
        pol = g.launch.get(n)
        on = pol.enabled if pol and pol.enabled is not None else n in DEFAULT_ENABLED
        if on and (pol.host if pol else "local") == host:
            out.append(n)
    unknown = set(g.launch) - set(SERVICES)
    if unknown:
        hint = "".join(f" ({n} is now {RENAMED_SERVICES[n]})" for n in sorted(unknown) if n in RENAMED_SERVICES)
        raise LaunchError(f"[launch] names unknown services {sorted(unknown)}{hint}; services: {list(SERVICES)}")
    return out


class Launcher:
    def __init__(self, graph_path: str | None = None, overrides: dict | None = None, host: str = "local",
                 out=sys.stdout) -> None:
        self.graph, self.resolved = resolve(graph_path, overrides)
        self.keys = Keys(self.graph.robot)
        self.names = enabled_services(self.graph, host)
        self.procs = {n: Proc(n, self.graph.launch.get(n, ServiceLaunch())) for n in self.names}
        # A lockstep graph takes its first step only once every service is up and has seen the others: its first
        # sim starts paused (from a copy of the config) and start() unpauses it. Else the operator source, started
        # after the controllers, joined at a sim time that depended on the machine's speed: the run was not
        # reproducible (nor re-simulated exactly, `locoman resim`). A graph launched paused stays paused.
        self._paused_first: Path | None = None
        if self.graph.clock == "lockstep" and not self.graph.sim.paused and "sim" in self.names:
            self._paused_first = _write(msgspec.structs.replace(
                self.graph, sim=msgspec.structs.replace(self.graph.sim, paused=True)))
        self.out = out
        self.roster: Roster | None = None  # the graph's liveliness tokens, seen by the monitor session
        self.stop_event = threading.Event()
        self.session: zenoh.Session | None = None
        self._print_lock = threading.Lock()
        self._watch: threading.Thread | None = None

    # ---- output ------------------------------------------------------------------------------------
    def say(self, line: str, name: str = "launch") -> None:
        with self._print_lock:
            self.out.write(f"{name:>10} | {line}\n")
            self.out.flush()

    def _pump(self, p: Proc) -> None:
        assert p.popen is not None and p.popen.stdout is not None
        for raw in p.popen.stdout:
            self.say(raw.rstrip("\n"), p.name)

    # ---- processes ---------------------------------------------------------------------------------
    def _spawn(self, p: Proc) -> None:
        graph = self._paused_first if p.name == "sim" and p.popen is None and self._paused_first else self.resolved
        cmd = [sys.executable, "-m", "locoman.cli", "service", p.name, "--graph", str(graph)]
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        p.popen = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
                                   start_new_session=True, preexec_fn=die_with_parent)
        p.started = time.monotonic()
        threading.Thread(target=self._pump, args=(p,), daemon=True, name=f"log-{p.name}").start()

    @property
    def alive(self) -> set[str]:
        """The services whose liveliness token is up."""
        return set(self.roster.up) if self.roster is not None else set()

    def _open_monitor(self) -> None:
        self.session = open_session(self.graph.zenoh)
        self.roster = Roster(self.session, self.keys)

    def wait_alive(self, name: str, timeout: float) -> None:
        p = self.procs[name]
        deadline = time.monotonic() + timeout
        assert self.roster is not None
        with self.roster.changed:
            while name not in self.roster.up:
                if p.popen is not None and p.popen.poll() is not None:
                    raise LaunchError(f"service {name!r} exited with code {p.popen.returncode} before it was "
                                      "ready (see its log lines above)")
                left = deadline - time.monotonic()
                if left <= 0:
                    raise LaunchError(f"service {name!r} did not declare its liveliness token "
                                      f"{self.keys.alive(name)} within {timeout:.0f} s")
                self.roster.changed.wait(min(left, 0.1))

    def _check_router_ports(self) -> None:
        """Our router's TCP listen ports must be free before it starts: if another graph's router holds one,
        ours would fail to bind while this launcher's monitor, connecting there, saw the other graph's tokens
        and took them for ours, and the two graphs would run as one (two sims on one set of keys)."""
        import socket

        for ep in self.graph.router.listen:
            proto, _, addr = ep.partition("/")
            host, _, port = addr.rpartition(":")
            if proto != "tcp" or not port.isdigit() or int(port) == 0:
                continue
            with socket.socket(socket.AF_INET6 if ":" in host.strip("[]") else socket.AF_INET) as s:
                # a listener refuses this even with SO_REUSEADDR; connections in TIME_WAIT do not
                s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                try:
                    s.bind((host.strip("[]"), int(port)))
                except OSError as e:
                    raise LaunchError(f"the router's endpoint {ep} is in use ({e.strerror}): another graph "
                                      "running here? Stop it, or give this one other ports (--set "
                                      "router.listen=[...] and zenoh.connect=[...])") from None

    def start(self) -> None:
        if ROUTER in self.names:
            self._check_router_ports()
        for n in self.names:
            self._spawn(self.procs[n])
            if self.session is None:
                self._open_monitor()
            self.wait_alive(n, self.graph.alive_timeout_s)
            self.say(f"{n} is up")
        if self._paused_first is not None:
            self._unpause()
        self.status()

    def _unpause(self) -> None:
        """Sync every service (each has answered a query from this session, after all were up), then start
        the lockstep clock."""
        from locoman.graph_client import GraphClient, ParamsError

        assert self.session is not None
        client = GraphClient(self.session, self.keys)
        try:
            client.sync([n for n in self.names if n != "router"])
            client.unpause()
        except ParamsError as e:
            raise LaunchError(f"could not start the lockstep clock: {e}") from e
        self.say("every service is up: the lockstep clock starts")

    def status(self) -> None:
        self.say(f"graph '{self.graph.robot}' clock={self.graph.clock} rate={self.graph.rate_hz:g} Hz; "
                 f"zenoh: connect {', '.join(self.graph.zenoh.connect)}")
        self.say(f"{'service':<10} {'pid':>7} {'alive':>5} {'restarts':>8}")
        for n, p in self.procs.items():
            pid = p.popen.pid if p.popen else 0
            self.say(f"{n:<10} {pid:>7} {'yes' if n in self.alive else 'no':>5} {p.restarts:>8}")
        if PANEL in self.procs:
            pc = self.graph.panel
            self.say(f"panel: http://{pc.host}:{pc.port}/" if pc.port else
                     f"panel: on a free port of {pc.host} (panel.port = 0): its URL is in its log above")
        if FOXGLOVE in self.procs:
            fc = self.graph.foxglove
            self.say(f"foxglove: ws://{fc.host}:{fc.port} (Foxglove: Open connection > Foxglove WebSocket)" if fc.port
                     else f"foxglove: on a free port of {fc.host} (foxglove.port = 0): in its log above")

    def supervise(self, until=None) -> int:
        """Watch the children: restart by policy; return when stopped, when the sim finishes (exit 0), or
        when `until()` is true."""
        rc = 0
        while not self.stop_event.wait(0.2):
            if until is not None and until():
                break
            for n, p in self.procs.items():
                code = p.popen.poll() if p.popen else None
                if code is None:
                    continue
                p.exit_codes.append(code)
                if n == SIM and code == 0:
                    self.say("sim finished; stopping the graph")
                    return 0
                pol = p.policy
                again = pol.restart == "always" or (pol.restart == "on-failure" and code != 0)
                if again and p.restarts < pol.max_restarts:
                    self.say(f"{n} exited with code {code}; restarting ({p.restarts + 1}/{pol.max_restarts})")
                    self._spawn(p)
                    p.restarts += 1
                else:
                    self.say(f"{n} exited with code {code}; not restarting (policy {pol.restart})")
                    p.popen = None
                    rc = rc or (code or 0)
        return rc

    def stop(self, timeout: float = 10.0) -> None:
        self.stop_event.set()
        if self._watch is not None:
            self._watch.join(5)
            self._watch = None
        for n in stop_order(self.names):
            p = self.procs[n]
            if p.popen is None or p.popen.poll() is not None:
                continue
            p.popen.send_signal(signal.SIGINT)
            try:
                p.popen.wait(timeout)
            except subprocess.TimeoutExpired:
                self.say(f"{n} did not stop within {timeout:.0f} s; killing it")
                p.popen.kill()
                p.popen.wait()
            self.say(f"{n} stopped (code {p.popen.returncode})")
        if self.session is not None:
            self.session.close()
            self.session = None
        self.resolved.unlink(missing_ok=True)
        if self._paused_first is not None:
            self._paused_first.unlink(missing_ok=True)

    def watch(self, period_s: float = 2.0, status: bool = True) -> None:
        """Say what is happening, every `period_s` (status=False: nothing): sim time, the operator's progress,
        the left arm's VTR and weights, the base command, buttons pressed, whether the graph holds its rate; and,
        in real time, warn once when it does not, with the rate this machine holds (`shell/rate.py`); and warn when
        the recorder counts messages lost (gaps in a stream's seqs: it could not take them, and in real time the
        loop does not wait for it: `GraphConfig.blocks`), at most once per RECORDER_LOSS_S."""
        from locoman.schemas.messages import ArmsState, BaseCommand, Diag, ModeState, SceneState, arm_views
        from locoman.shell.rate import RateWatch, late_pct

        latest: dict[str, object] = {}
        rate = RateWatch(self.graph.rate_hz) if self.graph.clock == "realtime" else None

        def on_sim(d: Diag) -> None:
            if rate is not None and (warning := rate.update(d)) is not None:
                self.say(f"WARNING: {warning}")

        told, tell = 0.0, Throttle(1.0 / RECORDER_LOSS_S)  # the recorder's losses told so far; how often to tell

        def on_recorder(d: Diag) -> None:
            nonlocal told
            n = d.counters.get("gaps", 0.0)
            if n < told:  # a restarted recorder counts from 0
                told = 0.0
            if n > told and tell.due(time.monotonic_ns()):
                streams = ", ".join(f"{k} {v:.0f}" for k, v in d.counters.items() if k.startswith("gaps/") and v)
                self.say(f"WARNING: the recorder lost {n - told:.0f} messages ({n:.0f} in all"
                         f"{': ' + streams.replace('gaps/', '') if streams else ''}): it could not take them (too "
                         "little CPU or I/O for it?); the recording counts them as gaps"
                         + ("; the control loop did not wait for it" if self.graph.clock == "realtime" else ""))
                told = n

        diag_sim, diag_ingest, diag_rec = (DIAG.format(service=s) for s in (SIM, INGEST, RECORDER))
        decs = {VTR: ArmsState, CMD_BASE: BaseCommand, MODE: ModeState, STATE_SCENE: SceneState, diag_sim: Diag,
                diag_ingest: Diag, diag_rec: Diag}
        subs = []
        for stream, tp in decs.items():
            dec = msgspec.json.Decoder(tp)

            def cb(smp, stream=stream, dec=dec):
                try:
                    latest[stream] = m = dec.decode(smp.payload.to_bytes())
                except msgspec.DecodeError:
                    return
                if stream == diag_sim:
                    on_sim(m)
                elif stream == diag_rec:
                    on_recorder(m)
            subs.append(self.session.declare_subscriber(self.keys.key(stream), cb))
        pressed = 0
        was: list[bool] = []
        while not self.stop_event.wait(period_s):
            v, b, m, sc = (latest.get(k) for k in (VTR, CMD_BASE, MODE, STATE_SCENE))
            ds, di = latest.get(diag_sim), latest.get(diag_ingest)
            if v is None or b is None or not status:
                continue
            v = arm_views(v)["left"]
            if sc is not None:
                pressed += sum(1 for i, x in enumerate(sc.buttons) if x and not (was[i] if i < len(was) else False))
                was = list(sc.buttons)
            late = late_pct(*(ds.counters.get(k, 0) for k in ("ticks", "late_ticks", "missed_ticks"))) if ds else 0
            reached = int(di.counters.get("targets_reached", 0)) if di else 0
            mode = f"{m.mode}, switches {m.switches}" if m else "?"
            self.say(f"t={v.stamp_ns / 1e9:7.1f} s | {mode} | targets reached {reached}, button presses {pressed} | "
                     f"left beta=({v.beta[0]:.2f} {v.beta[1]:.2f} {v.beta[2]:.2f}) m/rad "
                     f"w=({v.w[0]:.2f} {v.w[1]:.2f} {v.w[2]:.2f}) | base v=({b.v[0]:+.2f} {b.v[1]:+.2f} "
                     f"{b.v[2]:+.2f}) m/s | late ticks {late:.1f}% | {rate.status if rate else 'lockstep'}", "status")
        for sub in subs:
            sub.undeclare()

    def run(self, watch: bool = False) -> int:
        on_stop_signals(self.stop_event.set)  # (supervise waits in slices: shell/signals.py)
        try:
            self.start()
            # the status line unless quiet (watch=False); the warning when the rate is not held, always
            self._watch = threading.Thread(target=self.watch, kwargs={"status": watch}, daemon=True, name="watch")
            self._watch.start()
            return self.supervise()
        except LaunchError as e:
            self.say(f"error: {e}")
            return 2
        finally:
            self.stop()


class SetError(ValueError):
    """A `--set` item that is not `key=value`."""


def parse_sets(items: list[str]) -> dict:
    """`a.b.c=value` (value as JSON, else a string) -> nested dict; SetError on an item without `=`."""
    out: dict = {}
    for it in items:
        if "=" not in it:
            raise SetError(f"--set needs key=value, got {it!r}")
        k, v = it.split("=", 1)
        try:
            val = json.loads(v)
        except json.JSONDecodeError:
            val = v
        d = out
        parts = k.split(".")
        for i, p in enumerate(parts[:-1]):
            d = d.setdefault(p, {})
            if not isinstance(d, dict):
                raise ValueError(f"--set {it!r}: {'.'.join(parts[:i + 1])} was set to a value, not a table")
        if isinstance(d.get(parts[-1]), dict):
            raise ValueError(f"--set {it!r}: {k} is a table of other --set keys")
        d[parts[-1]] = val
    return out
