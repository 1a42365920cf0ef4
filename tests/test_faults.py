"""Faults and forged input on the real graph (issue 12): a service killed and restarted while the e-stop is
engaged, the death of one part and what the others do, forged stamps and semantic garbage. Real processes,
real Zenoh on loopback, the real MuJoCo model; lockstep where timing matters."""

from __future__ import annotations

import json
import signal

from graphs import Graph, wait_for

from locoman.schemas.messages import ArmCommand, BaseCommand, EStop


def push_file(tmp_path, r=(0.15, 0.0, 0.0)) -> str:
    """The left hand pushed along world x for as long as the graph runs."""
    p = tmp_path / "operator.jsonl"
    p.write_text(json.dumps({"t": 0.0, "arm": "left", "r": list(r), "control_point": "ee"}))
    return str(p)


def pushing(tmp_path, duration_s: float = 30.0, **over) -> dict:
    ov = {"clock": "lockstep", "ingest": {"source": "file", "file": push_file(tmp_path), "loop": False},
          "sim": {"duration_s": duration_s}}
    for k, v in over.items():
        ov[k] = {**ov.get(k, {}), **v}
    return ov


def new_process_messages(col, n0: int, seq0: int) -> list:
    """The messages of a restarted publisher: after index n0, those with a seq below seq0, the old process's last
    (its seq counts from 0 again; its first few may be sent before this session's route to it exists)."""
    return [m for m in col.snapshot()[n0:] if m.seq < seq0]


def test_a_base_restarted_while_the_estop_is_engaged_sends_estop_commands_only(tmp_path):
    with Graph(pushing(tmp_path)) as g:
        base, arm = g.collect("cmd/base", BaseCommand), g.collect("cmd/arm/left", ArmCommand)
        wait_for(lambda: (b := base.last()) is not None and b.nu[0] > 0.0, 200, "the operator to push")
        g.put("estop", EStop(engaged=True, source="test", reason="test"))
        wait_for(lambda: (b := base.last()) is not None and b.estop and (a := arm.last()) is not None and a.estop,
                 60, "the controllers to latch")
        old = g.proc("base")
        n0, seq0 = len(base), base.last().seq
        assert seq0 > 200, "(the old process's seq is far above the new one's)"
        old.send_signal(signal.SIGKILL)
        wait_for(lambda: g.proc("base") is not old, 30, "the launcher to restart the base")
        wait_for(lambda: len(new_process_messages(base, n0, seq0)) >= 100, 120, "100 commands of the restarted base")
        new = new_process_messages(base, n0, seq0)
    moving = [b for b in new if not b.estop or any(b.v)]
    assert not moving, f"{len(moving)} of {len(new)} commands of the restarted base not e-stopped, e.g. {moving[0]}"
