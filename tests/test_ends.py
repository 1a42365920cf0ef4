"""The graph's message ends per tick (`locoman bench ends`), counted in a lockstep run with the recorder: the
design's cost per tick, independent of the machine's load. One Zenoh-Python message costs about the same CPU at
each end whatever its size, so this count is what a control rate costs."""

from __future__ import annotations

import pytest

from locoman.bench.ends_bench import count_ends


@pytest.fixture(scope="module")
def ends():
    """At 1 kHz, the rate the counts below (and their history in docs/performance.md) were made at: the operator's
    streams at 100 Hz are 0.1 of a message per tick there (0.2 at the default 500 Hz)."""
    return count_ends(overrides={"rate_hz": 1000.0}, ticks=300)


def test_both_arms_travel_in_one_vtr_and_one_command_message_per_tick(ends):
    """`vtr` and `cmd/arm` are one message per tick for both arms (before: one per arm, 4 publications), taken by
    one arm process; the per-arm streams are gone."""
    per = {s: ends.per_tick(sum(p.values())) for s, p in ends.pubs.items()}
    assert per["vtr"] == pytest.approx(1.0, abs=0.01) and per["cmd/arm"] == pytest.approx(1.0, abs=0.01)
    assert not [s for s in (*ends.pubs, *ends.subs) if s.startswith(("vtr/", "cmd/arm/"))]
    assert set(ends.subs["vtr"]) == {"arm", "base", "recorder"}
    assert set(ends.subs["cmd/arm"]) == {"sim", "recorder"}
    assert set(ends.pubs["cmd/arm"]) == {"arm"}


def test_the_graph_costs_at_most_15_message_ends_per_tick(ends):
    """21.7 per tick on the per-arm design (main at bfb1e39, the same count): 6.2 publications and 15.5
    deliveries. Now about 4.2 + 10.5."""
    assert ends.publications <= 4.3, ends.lines()
    assert ends.total <= 15.0, ends.lines()



def test_in_real_time_ingest_takes_the_operator_ticks_states_only_and_in_lockstep_every_one():
    """ingest acts once per operator tick (ingest.rate_hz = 100 Hz in deploy/local.toml) and took every
    state/joints (1000/s at 1 kHz): its input is declared `operator_rate`, so in real time it subscribes to the
    sim's operator-rate copy of it (`@op/state/joints`, the operator ticks' states only: tests/test_runtime.py runs
    it); in lockstep (every operator tick's state answered, a repeated one a nudge) and for an operator at the
    control rate, to the stream itself."""
    from locoman.schemas.config import CONTROL_RATE_HZ, load_graph
    from locoman.schemas.graph import OPERATOR_RATE_STREAMS, node

    assert [i.stream for i in node("ingest").inputs if i.operator_rate] == ["state/joints"]
    assert not [i for n in ("sim", "vtr", "arm", "base") for i in node(n).inputs if i.operator_rate]
    assert OPERATOR_RATE_STREAMS == {"state/joints"}
    g = load_graph(None, {})
    assert (g.clock, g.rate_hz, g.ingest.rate_hz, g.operator_copies) == ("realtime", CONTROL_RATE_HZ, 100.0, True)
    assert not load_graph(None, {"clock": "lockstep"}).operator_copies
    assert not load_graph(None, {"ingest": {"rate_hz": 0.0}}).operator_copies
    assert not load_graph(None, {"rate_hz": 100.0}).operator_copies  # the operator at the control rate
    assert load_graph(None, {"rate_hz": 150.0}).operator_copies  # every other tick (round(1.5) = 2)


def test_the_base_watches_the_arm_controllers_commands_at_50_hz_in_real_time_and_not_in_lockstep():
    """The base reads the arm controller's `cmd/arm` only for its freshness (a frozen controller stops the base):
    its input is declared `watch`, so in real time it takes the arm controller's watch copy of it
    (`@watch/cmd/arm`, the newest at most WATCH_HZ: tests/test_runtime.py runs it), not one more delivery per
    tick, and in lockstep nothing (the sim waits for every participant's command of each tick)."""
    from locoman.schemas.config import load_graph
    from locoman.schemas.graph import WATCH_HZ, WATCH_STREAMS, node

    assert [(n, i.stream) for n in ("sim", "vtr", "arm", "base", "ingest") for i in node(n).inputs if i.watch] == [
        ("base", "cmd/arm")]
    assert WATCH_HZ == 50.0 and WATCH_STREAMS == {"cmd/arm"}
    assert load_graph(None, {}).watch_copies
    assert not load_graph(None, {"clock": "lockstep"}).watch_copies
    assert not load_graph(None, {"rate_hz": 40.0, "ingest": {"rate_hz": 20.0}}).watch_copies  # (below WATCH_HZ)
