"""The panel service's process (no browser): a taken port is refused with a clear error instead of viser's
silent move to the next port, and panel.idle runs every thread of it SCHED_IDLE (and its session's group at
nice 19) while it still serves."""

from __future__ import annotations

import os
import socket
from pathlib import Path

import pytest
from graphs import Graph, wait_for

from locoman.bench.graph_bench import Viewers
from locoman.registry import SERVICES
from locoman.schemas.messages import Diag
from locoman.shell.session import free_port

ONLY_PANEL = tuple(n for n in SERVICES if n not in ("router", "panel"))


def test_a_taken_port_is_refused_saying_so():
    with socket.socket() as held:
        held.bind(("127.0.0.1", 0))
        held.listen()
        port = held.getsockname()[1]
        g = Graph({"panel": {"port": port}}, enable=("panel",), disable=ONLY_PANEL)
        with pytest.raises(AssertionError, match="graph did not start") as e:
            with g:
                pass
    text = str(e.value)
    assert "'panel' exited with code 2 before it was ready" in text, text
    assert f"port {port} on 127.0.0.1 is taken" in text, text
    assert "Traceback" not in text, "a refusal, not a crash"


def test_an_idle_panel_runs_every_thread_sched_idle_and_still_serves():
    port = free_port()
    with Graph({"rate_hz": 250.0, "panel": {"port": port, "idle": True}}, enable=("panel",)) as g:
        diag = g.collect("diag/panel", Diag)
        with Viewers(f"http://127.0.0.1:{port}/", 1, idle=False) as vw:
            wait_for(lambda: vw.received()[0][0] >= 30, 30, "30 websocket messages from the idle panel")
        wait_for(lambda: diag.last() is not None, 10, "diag/panel")
        assert diag.last().counters["sched_idle"] == 1.0
        pid = g.proc("panel").pid
        tasks = list(Path(f"/proc/{pid}/task").iterdir())
        assert len(tasks) > 5  # main, viser's, Zenoh's
        policies = set()
        for t in tasks:
            try:
                policies.add(os.sched_getscheduler(int(t.name)))
            except ProcessLookupError:  # a thread that ended meanwhile
                pass
        assert policies == {os.SCHED_IDLE}
        # and its session's group (the launcher starts each service in a session of its own): with autogroup
        # scheduling that group competes with each controller's as an equal unless lowered
        if Path("/proc/self/autogroup").exists():
            assert Path(f"/proc/{pid}/autogroup").read_text().split()[-1] == "19"
            assert diag.last().counters["autogroup_nice"] == 19.0
            assert Path(f"/proc/{g.proc('vtr').pid}/autogroup").read_text().split()[-1] == "0"
        # not lowered (SCHED_FIFO where the control path may be raised: tests/test_sched.py)
        assert os.sched_getscheduler(g.proc("vtr").pid) in (os.SCHED_OTHER, os.SCHED_FIFO)
