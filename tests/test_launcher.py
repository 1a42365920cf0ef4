"""The launcher supervises the graph: restart by policy, clear errors, ordered stop."""

from __future__ import annotations

import io
import re
import signal
import socket
import threading

import pytest
from graphs import Graph, free_port, wait_for

from locoman.launch import Launcher, LaunchError
from locoman.schemas.messages import ArmCommand, BaseCommand, Diag, JointState


def test_crashed_service_is_restarted_and_rejoins():
    ov = {"ingest": {"source": "none"}, "launch": {"arm": {"restart": "on-failure", "max_restarts": 2}}}
    with Graph(ov) as g:
        cmd = g.collect("cmd/arm/right", ArmCommand)
        wait_for(cmd.last, 30, "right arm commands")
        old = g.proc("arm").pid
        g.proc("arm").send_signal(signal.SIGKILL)
        wait_for(lambda: g.launcher.procs["arm"].restarts >= 1, 60, "a restart")
        assert g.proc("arm").pid != old
        wait_for(lambda: "arm" in g.launcher.alive, 60, "the restarted arm's liveliness token")
        cmd.clear()
        wait_for(lambda: len(cmd) > 10, 30, "commands from the restarted arm")
        assert cmd.last().seq < 10_000, "a new process: its seq restarted"
        assert "restarting (1/2)" in g.logs()


def test_a_restarted_sim_is_followed_by_every_controller():
    """The launcher restarts a sim that died, and the new sim's clock starts at 0 again. The controllers and the
    operator start over with it (counted as `clock_restarts`): before, they waited for stamps beyond their old
    newest one and stayed silent for as long as the old run had lasted; the robot held still meanwhile."""
    ov = {"ingest": {"source": "none"}, "launch": {"sim": {"restart": "on-failure", "max_restarts": 2}}}
    with Graph(ov) as g:
        state = g.collect("state/joints", JointState)
        arm, base, diag = g.collect("cmd/arm/left", ArmCommand), g.collect("cmd/base", BaseCommand), \
            g.collect("diag/*", Diag)
        wait_for(lambda: state.last() is not None and state.last().stamp_ns > 3_000_000_000, 60, "3 s of sim")
        g.proc("sim").send_signal(signal.SIGKILL)
        wait_for(lambda: g.launcher.procs["sim"].restarts >= 1, 60, "the sim restarted")
        # the first second of the new clock is answered: a command path waiting for > 3 s would not be
        wait_for(lambda: any(c.stamp_ns < 1_000_000_000 for c in arm.snapshot()[-200:])
                 and any(c.stamp_ns < 1_000_000_000 for c in base.snapshot()[-200:]), 60,
                 "arm and base commands on the new clock")

        def restarted():
            last = {d.service: d for d in diag.snapshot()}
            return all(n in last and last[n].counters.get("clock_restarts", 0) >= 1
                       for n in ("arm", "base", "ingest"))

        wait_for(restarted, 30, "every controller and the operator to count the new clock")
        assert "the sim clock went back" in g.logs()


def test_stop_order_is_operator_first_recorder_and_router_last():
    g = Graph({"ingest": {"source": "none"}})
    with g:
        pass
    lines = [ln for ln in g.logs().splitlines() if ln.strip().startswith("launch |") and "stopped (code" in ln]
    order = [ln.split("|", 1)[1].split()[0] for ln in lines]
    assert order[0] == "ingest" and order[-1] == "router" and order[-2] == "sim", order
    assert all("code 0" in ln for ln in lines), "every service stops cleanly on SIGINT"


def test_a_second_graph_on_a_taken_router_port_is_refused():
    """Another graph's router (here: any listener) on our router's port: the launch stops with an error that
    names the endpoint, before it starts anything (the two graphs would otherwise run as one)."""
    port = free_port()
    with socket.socket() as other:
        other.bind(("127.0.0.1", port))
        other.listen()
        ep = f"tcp/127.0.0.1:{port}"
        la = Launcher(None, {"router": {"listen": [ep]}, "zenoh": {"connect": [ep]}}, out=io.StringIO())
        with pytest.raises(LaunchError, match=f"endpoint {ep} is in use"):
            la.start()
        assert all(p.popen is None for p in la.procs.values()), "nothing was started"
        la.stop()


def test_the_launcher_says_when_the_graph_does_not_hold_its_rate_and_warns_once(tmp_path):
    """Asked for 10 kHz (a 100 us period: less than what one Zenoh message costs at each end in Python; the scene
    with a 0.1 ms timestep, so the sim can step it; the ideal base, the lighter one), no machine holds the rate.
    The status line says so, and the launcher warns once, with the rate it holds. At normal priority
    (rt_priority 0): a control path at SCHED_FIFO that cannot keep up would leave this test 5 % of the cores."""
    from locoman.robot_models import CENTAURO_SCENE_XML
    scene = tmp_path / "scene-10khz.xml"
    scene.write_text(f'<mujoco><include file="{CENTAURO_SCENE_XML}"/><option timestep="0.0001"/></mujoco>')
    with Graph({"rate_hz": 10000.0, "rt_priority": 0, "sim": {"base": "ideal", "scene": str(scene)},
                "ingest": {"rate_hz": 100.0}}) as g:
        th = threading.Thread(target=g.launcher.watch, kwargs={"period_s": 0.5}, daemon=True)
        th.start()
        wait_for(lambda: "does not hold 10000 Hz" in g.logs(), 90, "the launcher's warning")
        wait_for(lambda: "rate NOT held" in g.logs(), 30, "the status line saying so")
    logs = g.logs()
    warning = next(line for line in logs.splitlines() if "does not hold" in line)
    assert "WARNING" in warning and "controllers skipped" in warning, warning
    held = float(re.search(r"holds about ([0-9.]+) Hz", warning).group(1))
    assert 0 < held < 10000
    # and the rate it tells the user to set is one the sim can run: a period of whole timesteps of this model
    # (0.1 ms, which the sim reports: not the shipped model's 1 ms)
    n = 1.0 / float(re.search(r"--set rate_hz=([0-9.]+)", warning).group(1)) / 1e-4
    assert abs(n - round(n)) <= 1e-6 and round(n) >= 2, warning
    assert logs.count("does not hold") == 1
