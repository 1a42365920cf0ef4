"""The panel service: the operator's browser panel (viser) at http://<panel.host>:<panel.port>/.

It shows the robot moving with `state/joints` and the scene with `state/scene`, per arm the manipulability
ellipsoid, the VTR arrows with their thresholds and the operator's commanded direction (Fig. 3 and 5), the
base velocity, live plots of beta and w (Fig. 7, top rows), the mode, the e-stop and every service's health;
it lets the operator tune the thresholds (vtr), K_nu (base) and the mode (ingest) through `params/<service>`,
drag a handle at each hand as an input device (`operator/<arm>/raw`), and engage or clear the e-stop.

Decoupled from the 1 kHz graph: the fast streams are read from their view mirrors (`@view/<stream>`,
published by their publishers at most `view_rate_hz`, 60 Hz, with DROP congestion: schemas/keys.py), so the
graph sends the panel, here or across the network, a display's rate and not its 1 kHz traffic, and a panel
that falls behind loses view messages instead of holding up a publisher. They go through Zenoh ring channels
of depth 1 (the newest sample wins, no Python runs per sample), decoded only when the render thread takes
them, at `rate_hz`. Scene updates are batched in `server.atomic()` and
only what changed is sent. Any number of browsers can watch; the GUI state is shared.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from typing import Any

import msgspec
import numpy as np
import viser
import zenoh

from locoman.core.errors import LocomanError
from locoman.core.world import WorldKinematics
from locoman.graph_client import request_params
from locoman.registry import DEFAULT_ENABLED, SERVICES
from locoman.schemas.config import PanelConfig
from locoman.schemas.graph import BASE, INGEST, VTR_SERVICE
from locoman.schemas.keys import ARMS, DIAG, PARAMS_APPLIED
from locoman.schemas.messages import (
    ArmsState,
    BaseCommand,
    Diag,
    EStop,
    JointState,
    ModeState,
    OperatorForce,
    OperatorRaw,
    ParamsApplied,
    SceneState,
    arm_views,
)
from locoman.shell.sched import lower_process
from locoman.shell.service import Service, _Input  # _Input: the shell's per-input bookkeeping (diag)

from .gui import Gui
from .handle import DragHandle
from .history import History
from .loop_event import install as _thread_safe_viser_events
from .params import ParamsLink
from .view import ArmOverlay, BaseArrow, RobotView

log = logging.getLogger("locoman")
TUNED = (VTR_SERVICE, BASE, INGEST)  # services whose params the panel edits
STATUS_PERIOD_S = 0.25
HEALTH_PERIOD_S = 1.0
UNWATCHED_S = 3.0  # [s] without a browser before the fast streams are unsubscribed


class PanelError(LocomanError):
    """The panel cannot serve as configured."""


class Latest:
    """The newest sample of one stream, through a depth-1 ring channel; decoded on `take()`. Subscribed only
    while someone watches (`open` / `close`), so an unwatched panel costs the graph nothing."""

    def __init__(self, svc: Service, key: str, tp: type) -> None:
        self.view = svc.keys.view(key)  # its view mirror: at most view_rate_hz, not the stream's 1 kHz
        self.stream = svc.keys.stream(key)
        svc.declared_input(self.stream)  # (refused if the panel's declaration in schemas/graph.py lacks it)
        self.sub: zenoh.Subscriber | None = None
        self.dec = msgspec.json.Decoder(tp)
        self.msg: Any = None
        self.fresh = False  # a new message since the render thread last looked
        self.st = svc.inputs.setdefault(self.stream, _Input())
        self._svc = svc

    def open(self) -> None:
        if self.sub is None:
            self.sub = self._svc.session.declare_subscriber(self.view, zenoh.handlers.RingChannel(1))

    def close(self) -> None:
        if self.sub is not None:
            self.sub.undeclare()
            self.sub = None

    def take(self) -> None:
        s = self.sub.try_recv() if self.sub is not None else None
        if s is None:
            return
        try:
            self.msg = self.dec.decode(s.payload.to_bytes())
        except (msgspec.DecodeError, msgspec.ValidationError) as e:
            self.st.rejected += 1
            self._svc.last_error = f"{self.stream}: {e}"[:300]
            return
        self.fresh = True
        self.st.n += 1
        self.st.last_rx = time.monotonic_ns()

    def undeclare(self) -> None:
        self.close()


class PanelService(Service):
    cfg: PanelConfig

    # ---- setup -----------------------------------------------------------------------------------
    def setup(self) -> None:
        cfg, k = self.cfg, self.keys
        self.counters.update(lower_process(cfg.nice, cfg.idle))  # below the control loop, if asked
        _thread_safe_viser_events()  # before the server makes its message buffers
        self.wk = WorldKinematics()
        self.server = viser.ViserServer(host=cfg.host, port=cfg.port, label=f"locoman · {self.graph.robot}",
                                        verbose=False)
        self.port = self.server.get_port()
        if cfg.port and self.port != cfg.port:  # viser moves on to the next free port; the operator's URL would not
            self.server.stop()
            raise PanelError(f"panel: port {cfg.port} on {cfg.host} is taken (by another panel or server?): stop "
                             "what holds it, or set panel.port to another port (0: a free one, printed in the log)")
        self.counters["port"] = self.port
        self.url = f"http://{cfg.host}:{self.port}/"
        log.info("panel: %s", self.url)
        self.server.scene.set_up_direction("+z")

        # Fast streams: newest sample only.
        self.st_joints = self._latest(k.state_joints, JointState)
        self.st_scene = self._latest(k.state_scene, SceneState)
        self.st_vtr = self._latest(k.vtr, ArmsState)
        self.st_force = {a: self._latest(k.operator_force(a), OperatorForce) for a in ARMS}
        self.st_base = self._latest(k.cmd_base, BaseCommand)
        self.st_mode = self._latest(k.mode, ModeState)
        # Slow streams: plain callbacks that only store.
        self.diags: dict[str, tuple[Diag, float]] = {}
        self.estop_msg: EStop | None = None
        self.subscribe(k.key(DIAG), Diag, self._on_diag, locked=False)
        self.subscribe(k.key(PARAMS_APPLIED), ParamsApplied, self._on_applied, locked=False)
        self.subscribe(k.estop, EStop, self._on_estop_msg, locked=False)
        self.subscribe(k.estop_operator, EStop, lambda m: None if not (m.engaged or self.graph.operator_clears_estop)
                       else self._on_estop_msg(m), locked=False)  # (a refused clear changes nothing)

        self.pub_estop = self.publisher(k.estop_operator)  # (the operator's key: what its host may send)
        self.pub_raw = {a: self.publisher(k.operator_raw(a)) for a in ARMS}
        self._raw_lock = threading.Lock()

        # The view, the handles and the GUI.
        self.robot = RobotView(self.server, self.wk)
        if self.robot.model.skipped:
            log.warning("geoms of unsupported types not drawn: %s", self.robot.model.skipped)
        self.overlays = {a: ArmOverlay(self.server, a, cfg) for a in ARMS}
        self.base_arrow = BaseArrow(self.server, cfg)
        self.handles = {a: DragHandle(self.server, a, cfg, self._on_release, self._on_drag_start) for a in ARMS}
        self.hist = {a: History(cfg.plot_s) for a in ARMS}
        self.link = ParamsLink(self._request, self._report)
        services = [n for n in SERVICES
                    if (self.graph.launch[n].enabled if n in self.graph.launch else n in DEFAULT_ENABLED)]
        self.gui = Gui(self.server, self.graph, self.link, services, self._estop)
        for s in TUNED:
            self.link.refresh(s)
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)

        self._dragging = threading.Event()
        self._render_s: deque[float] = deque(maxlen=300)
        self._handle_thread = threading.Thread(target=self._handle_loop, name="panel-handles", daemon=True)
        self._handle_thread.start()

    def _latest(self, key: str, tp: type) -> Latest:
        lt = Latest(self, key, tp)
        self._decl.append(lt)
        return lt

    def on_params(self, new: PanelConfig) -> None:
        self.cfg = new
        for o in (*self.overlays.values(), self.base_arrow):
            o.cfg = new
        for h in self.hist.values():
            h.window_s = new.plot_s

    def on_alive(self, service: str, alive: bool) -> None:
        if alive and service in TUNED:
            self.link.refresh(service)

    # ---- slow inputs -------------------------------------------------------------------------------
    def _on_diag(self, d: Diag) -> None:
        self.diags[d.service] = (d, time.monotonic())

    def _on_applied(self, m: ParamsApplied) -> None:
        if m.service in TUNED:
            self.link.on_applied(m.service, m.params)

    def _on_estop_msg(self, m: EStop) -> None:
        self.estop_msg = m

    # ---- operator actions --------------------------------------------------------------------------
    def _estop(self, engaged: bool, client_id: int | None) -> None:
        reason = f"panel button (client {client_id})" if engaged else ""
        self.pub_estop.send(EStop, engaged=engaged, source="panel", reason=reason)
        log.warning("e-stop %s from the panel (client %s)", "ENGAGED" if engaged else "cleared", client_id)

    def _request(self, service: str, change: dict | None) -> dict:
        return request_params(self.session, self.keys, service, change, wait_s=0.0,
                              timeout_s=self.cfg.params_timeout_s)

    def _report(self, service: str, text: str, ok: bool, client_id: int | None) -> None:
        self.gui.set_params_message(f"{'✓' if ok else '✗ **error**'} `{service}`: {text}")
        if not ok:
            self.count("params_rejected_by_service")
            self.last_error = f"params/{service}: {text}"[:300]
            client = self.server.get_clients().get(client_id) if client_id is not None else None
            if client is not None:
                client.add_notification(f"{service} rejected the change", text, auto_close_seconds=6.0, color="red")

    def _send_raw(self, arm: str, r, tracking: bool) -> None:
        with self._raw_lock:
            self.pub_raw[arm].send(OperatorRaw, stamp_ns=self.stamp_ns, r=[float(x) for x in r], tracking=tracking)

    def _on_drag_start(self, arm: str) -> None:
        self._dragging.set()

    def _on_release(self, arm: str) -> None:
        self._send_raw(arm, (0.0, 0.0, 0.0), tracking=False)  # zero force at once, not after a timeout

    def _handle_loop(self) -> None:
        """While a handle is dragged: publish its displacement at handle_rate_hz (bounded rate)."""
        t_next = time.perf_counter()
        while not self.stop_event.is_set():
            if not any(h.dragging for h in self.handles.values()):
                self._dragging.clear()
                self._dragging.wait(0.2)
                t_next = time.perf_counter()
                continue
            cfg = self.cfg
            for a, h in self.handles.items():
                r = h.sample(cfg.handle_gain, cfg.handle_r_max)
                if r is not None:
                    self._send_raw(a, r, tracking=True)
            t_next = max(t_next + 1.0 / cfg.handle_rate_hz, time.perf_counter())
            self.stop_event.wait(t_next - time.perf_counter())

    def _on_connect(self, client: viser.ClientHandle) -> None:
        cfg = self.cfg
        client.camera.up_direction = (0.0, 0.0, 1.0)
        client.camera.position = tuple(cfg.camera_position)
        client.camera.look_at = tuple(cfg.camera_look_at)

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        for h in self.handles.values():
            h.release_client(client.client_id)

    # ---- render loop -------------------------------------------------------------------------------
    def _render(self) -> None:
        js = self.st_joints.msg
        if self.st_joints.fresh:
            self.wk.set_state(js.names, js.q, js.pelvis_pos, js.pelvis_quat)
            self.stamp_ns = js.stamp_ns
            self.st_joints.fresh = False
        self.robot.update(self.st_scene.msg)
        R = self.wk.R_world_torso()  # (3, 3) torso_2 -> world
        v = self.st_vtr
        views = arm_views(v.msg) if v.msg is not None else {}
        for a in ARMS:
            p = self.wk.ee_pos(a)
            m = views.get(a)
            self.overlays[a].update(p, R, m, self.st_force[a].msg)
            self.handles[a].follow(p)
            if v.fresh and m is not None:
                self.hist[a].add(m.stamp_ns / 1e9, m.beta_used, m.w, m.d, m.delta)
        v.fresh = False
        if js is not None:
            b = self.st_base.msg
            self.base_arrow.update(js.pelvis_pos, js.pelvis_quat, None if b is None or b.estop else b.v)

    def _watch(self, clients: int, now: float) -> None:
        """Subscribe the fast streams while a browser is connected (and UNWATCHED_S after the last left)."""
        if clients:
            self._t_watched = now
        watch = clients > 0 or now - self._t_watched < UNWATCHED_S
        if watch == self._watching:
            return
        for lt in self._fast:
            lt.open() if watch else lt.close()
        if watch:
            for h in self.hist.values():
                h.clear()
        self._watching = watch
        self.counters["watching"] = float(watch)

    def main(self) -> None:
        t_next = time.perf_counter()
        t_plot = t_status = t_health = 0.0
        self._fast = (self.st_joints, self.st_scene, self.st_vtr, *self.st_force.values(), self.st_base,
                      self.st_mode)
        self._watching, self._t_watched = False, -UNWATCHED_S
        while not self.stop_event.is_set():
            cfg = self.cfg
            t0 = time.perf_counter()
            clients = len(self.server.get_clients())
            self._watch(clients, t0)
            for lt in self._fast:
                lt.take()
            if clients:
                with self.server.atomic():
                    self._render()
                    if t0 - t_plot >= 1.0 / cfg.plot_rate_hz:
                        self.gui.update_plots(self.hist)
                        t_plot = t0
            if t0 - t_status >= STATUS_PERIOD_S:
                b = self.st_base.msg
                self.gui.update_status(self.estop_msg, self.estopped, self.st_mode.msg, self.stamp_ns,
                                       None if b is None else b.v, clients,
                                       {a: o.states for a, o in self.overlays.items() if o.states})
                t_status = t0
            if t0 - t_health >= HEALTH_PERIOD_S:
                lower_process(cfg.nice, cfg.idle, group=False)  # threads a library started since (Zenoh's)
                with self.lock:
                    alive = set(self.alive)
                self.gui.update_health(alive, dict(self.diags))
                self._diag_counters()
                t_health = t0
            self._render_s.append(time.perf_counter() - t0)
            t_next += 1.0 / cfg.rate_hz
            late = time.perf_counter() - t_next
            if late > 0:
                if late > 1.0 / cfg.rate_hz:
                    self.count("render_late")
                t_next = time.perf_counter()
            self.stop_event.wait(max(t_next - time.perf_counter(), 0.0))

    def _diag_counters(self) -> None:
        r = np.fromiter(self._render_s, dtype=float) * 1e3 if self._render_s else np.zeros(1)
        self.counters.update(clients=float(len(self.server.get_clients())), render_ms_p50=float(np.median(r)),
                             render_ms_max=float(r.max()), pose_updates=float(self.robot.sent),
                             params_sent=float(self.link.sent), params_errors=float(self.link.errors),
                             handle_updates=float(sum(h.updates for h in self.handles.values())))

    def close(self) -> None:
        if hasattr(self, "link"):  # not if setup stopped before it
            self.link.close()
        if hasattr(self, "server"):
            self.server.stop()
