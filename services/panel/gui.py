"""The panel's control column (no Zenoh): e-stop / clear (always on top), status, live plots, tuning of the
live params and the services' health."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
import viser

from locoman.schemas.config import GraphConfig
from locoman.schemas.graph import BASE, INGEST, VTR_SERVICE
from locoman.schemas.keys import ARMS
from locoman.schemas.messages import Diag, EStop, ModeState

from .history import History
from .params import ParamGroup, ParamsLink

AXES = ("x", "y", "z")
AXIS_STROKE = ("#e01e1e", "#1eb41e", "#2850f0")
D_MAX = 1.0  # [m/rad] (or normalised) slider range of d
DELTA_MAX = 0.5
K_NU_MAX = 0.05  # [(m/s)/N]
STEP = 0.005
K_STEP = 0.0005
PLOT_TOL = 1e-5  # [m/rad] plot data closer than this to what the browser shows is not re-sent


def _top(default: float, values) -> float:
    """Slider maximum: the default range, widened to hold a configured value beyond it."""
    return max(default, 2.0 * max(values))


def _plot_series(axis: int) -> tuple[dict, ...]:
    c = AXIS_STROKE[axis]
    dash = {"stroke": "#888888", "dash": [6, 4], "width": 1, "points": {"show": False}}
    return ({"label": "t [s]"}, {"label": f"β_{AXES[axis]}", "stroke": c, "width": 2, "points": {"show": False}},
            {"label": "d-Δ", **dash}, {"label": "d", **dash, "stroke": "#444444"}, {"label": "d+Δ", **dash})


class Gui:
    """Builds the GUI on `server.gui` and updates its read-only parts (`status`, plots, `health`)."""

    def __init__(self, server: viser.ViserServer, graph: GraphConfig, link: ParamsLink, services: list[str],
                 on_estop: Callable[[bool, int | None], None]) -> None:
        self.server, self.graph, self.services = server, graph, services
        gui = server.gui
        gui.configure_theme(control_width="large", dark_mode=False, show_logo=False)
        self.estop_btn = gui.add_button("E-STOP", color="red", icon=viser.Icon.HAND_STOP, order=0,
                                        hint="Latch every controller to zero motion")
        may = graph.operator_clears_estop
        self.clear_btn = gui.add_button("Clear e-stop", color="green", order=1, disabled=not may,
                                        hint=None if may else "This graph clears the e-stop from the robot side "
                                        "only (operator_clears_estop = false)")
        self.estop_btn.on_click(lambda ev: on_estop(True, ev.client_id))
        self.clear_btn.on_click(lambda ev: on_estop(False, ev.client_id))
        self.status = gui.add_markdown("waiting for the graph ...", order=2)
        tabs = gui.add_tab_group(order=3)

        with tabs.add_tab("Plots", viser.Icon.CHART_LINE):
            first = graph.ingest.arms[0] if graph.ingest.arms else ARMS[0]
            self.plot_arm = gui.add_dropdown("arm", ARMS, initial_value=first)
            empty = (np.zeros(1), np.zeros(1), np.zeros(1), np.zeros(1), np.zeros(1))
            x_scale = {"x": {"time": False}}
            self.beta_plots = [gui.add_uplot(empty, _plot_series(i), title=f"VTR β_{AXES[i]} [m/rad] (Eq. 4)",
                                             scales=x_scale, aspect=2.2) for i in range(3)]
            self.w_plot = gui.add_uplot(
                empty[:4], ({"label": "t [s]"}, *({"label": f"w_{a}", "stroke": c, "width": 2,
                                                    "points": {"show": False}} for a, c in zip(AXES, AXIS_STROKE,
                                                                                             strict=True))),
                title="weight w (Eq. 5)", scales={"x": {"time": False}, "y": {"auto": False, "range": [-0.05, 1.05]}},
                aspect=2.2)

        with tabs.add_tab("Tuning", viser.Icon.ADJUSTMENTS):
            self.params_msg = gui.add_markdown("")
            self.mode = link.bind(ParamGroup(
                INGEST, [gui.add_dropdown("mode", ("shared", "baseline"), initial_value=graph.ingest.mode,
                                            hint="shared: the paper (Eq. 10-11); baseline: switch by hand")],
                read=lambda p: [p["mode"]], change=lambda v: {"mode": v[0]}))
            self.thresholds: dict[str, ParamGroup] = {}
            for arm in ARMS:
                th = graph.vtr.thresholds[arm]
                with gui.add_folder(f"thresholds {arm} (Eq. 5)", expand_by_default=arm == first):
                    hs = [gui.add_slider(f"{arm} d_{a}", 0.0, _top(D_MAX, th.d), STEP, float(th.d[i]))
                          for i, a in enumerate(AXES)]
                    hs += [gui.add_slider(f"{arm} Δ_{a}", 0.0, _top(DELTA_MAX, th.delta), STEP, float(th.delta[i]))
                           for i, a in enumerate(AXES)]
                self.thresholds[arm] = link.bind(ParamGroup(
                    VTR_SERVICE, hs,
                    read=lambda p, arm=arm: [*p["thresholds"][arm]["d"], *p["thresholds"][arm]["delta"]],
                    change=lambda v, arm=arm: {"thresholds": {arm: {"d": v[:3], "delta": v[3:]}}}))
            with gui.add_folder("base (Eq. 11)"):
                ks = [gui.add_slider(f"K_nu {a} [(m/s)/N]", 0.0, _top(K_NU_MAX, graph.base.K_nu), K_STEP,
                                     float(graph.base.K_nu[i])) for i, a in enumerate(AXES)]
            self.k_nu = link.bind(ParamGroup(BASE, ks, read=lambda p: list(p["K_nu"]),
                                             change=lambda v: {"K_nu": v}))

        with tabs.add_tab("Health", viser.Icon.HEART_RATE_MONITOR):
            self.health = gui.add_markdown("")
        self._status_text = ""
        self._health_text = ""
        self._plotted: tuple = (None, None)

    # ---- read-only parts -------------------------------------------------------------------------
    def set_params_message(self, text: str) -> None:
        self.params_msg.content = text

    def update_plots(self, hist: dict[str, History]) -> None:
        """Send the plot data of the chosen arm, unless nothing but the time axis changed (a still robot):
        redrawing uPlot is most of what a browser spends on the panel."""
        arm = self.plot_arm.value
        h = hist[arm]
        if len(h) < 2:
            return
        _, X = h.arrays()
        key = (arm, X.shape)
        if key == self._plotted[0] and np.allclose(X, self._plotted[1], rtol=0.0, atol=PLOT_TOL):
            return
        self._plotted = (key, X)
        for i, p in enumerate(self.beta_plots):
            p.data = tuple(a.astype(np.float32) for a in h.beta_series(i))
        self.w_plot.data = tuple(a.astype(np.float32) for a in h.w_series())

    def update_status(self, estop: EStop | None, estopped: bool, mode: ModeState | None, stamp_ns: int,
                      v_base: list[float] | None, n_clients: int, states: dict[str, list[str]]) -> None:
        if estopped:
            who = f" by {estop.source}" if estop is not None and estop.source else ""
            why = f": {estop.reason}" if estop is not None and estop.reason else ""
            e = f"**E-STOP ENGAGED**{who}{why}"
        else:
            e = "e-stop: clear"
        lines = [e]
        if mode is not None:
            cp = ", ".join(f"{a}: {c}" for a, c in mode.control_point.items())
            lines.append(f"mode **{mode.mode}** · control point {cp} · switches **{mode.switches}**")
        else:
            lines.append("mode: (no `mode` yet)")
        for arm, st in states.items():
            lines.append(f"{arm} axes x/y/z: " + " / ".join(st))
        v = "—" if v_base is None else ", ".join(f"{x:+.3f}" for x in v_base)
        lines.append(f"base v [m/s] {v} · sim t {stamp_ns / 1e9:.2f} s · {n_clients} viewer(s)")
        text = "  \n".join(lines)
        if text != self._status_text:
            self.status.content = text
            self._status_text = text

    def update_health(self, alive: set[str], diags: dict[str, tuple[Diag, float]]) -> None:
        now = time.monotonic()
        rows = ["| service | alive | in [Hz] | age [ms] | rejects | note |", "|---|---|---|---|---|---|"]
        for s in sorted(set(self.services) | alive | set(diags)):
            d, t_rx = diags.get(s, (None, 0.0))
            up = "●" if s in alive else "○ down"
            if d is None or now - t_rx > 3.0:
                rows.append(f"| {s} | {up} | — | — | — | {'no diag' if d is None else 'diag stale'} |")
                continue
            main = max(d.rates_hz, key=d.rates_hz.get, default=None)  # the busiest input stream
            rate = d.rates_hz[main] if main else 0.0
            age = f"{d.ages_ms[main]:.0f}" if main and d.ages_ms.get(main, -1) >= 0 else "—"
            rej = sum(d.rejected.values())
            note = "e-stop" if d.counters.get("estop") else ""
            if d.last_error:
                note = (note + " " + d.last_error[:60].replace("|", "/")).strip()
            rows.append(f"| {s} | {up} | {rate:.0f} | {age} | {rej} | {note} |")
        text = "\n".join(rows) + "\n\n*in, age: rate and age of the service's busiest input stream*"
        if text != self._health_text:
            self.health.content = text
            self._health_text = text
