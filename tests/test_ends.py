"""The graph's message ends per tick (`locoman bench ends`), counted in a lockstep run with the recorder: the
design's cost per tick, independent of the machine's load. One Zenoh-Python message costs about the same CPU at
each end whatever its size, so this count is what a control rate costs."""

from __future__ import annotations

import pytest
import zenoh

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
    its input is declared `watch`, so in real time its session takes it at WATCH_HZ (not one more delivery per
    tick), and in lockstep not at all (the sim waits for every participant's command of each tick)."""
    from types import SimpleNamespace

    from locoman.schemas.config import load_graph
    from locoman.schemas.graph import WATCH_HZ, node
    from locoman.schemas.keys import Keys
    from locoman.shell.service import Service

    assert [(n, i.stream) for n in ("sim", "vtr", "arm", "base", "ingest") for i in node(n).inputs if i.watch] == [
        ("base", "cmd/arm")]

    def rules(name: str, **ov) -> dict[str, float]:
        return Service._downsampled(SimpleNamespace(node=node(name), graph=load_graph(None, ov), keys=Keys()))

    k = Keys()
    assert WATCH_HZ == 50.0 and rules("base") == {k.cmd_arm: 50.0}
    assert rules("base", clock="lockstep") == {} and rules("base", rate_hz=40.0, ingest={"rate_hz": 20.0}) == {}
    assert rules("ingest") == {} and rules("arm") == {}  # (ingest's state: the operator-rate copy, not a rule)


def test_a_downsampled_input_reaches_python_at_most_at_its_rate():
    """The shell's ingress downsampling (`open_session(downsample=...)`): of a stream put as fast as this machine
    can, a session with a 100 Hz rule on it gets at most about 100 samples a second in its callback, and every
    sample of another key; counted, not timed (the rule is Zenoh's, applied before Python)."""
    import threading
    import time

    from locoman.schemas.config import ZenohConfig
    from locoman.shell.session import free_port, open_session

    ep = f"tcp/127.0.0.1:{free_port()}"
    pub_s = open_session(ZenohConfig(mode="peer", listen=[ep], connect=[]))
    sub_s = open_session(ZenohConfig(mode="peer", listen=[], connect=[ep]), downsample={"t/fast": 100.0})
    got = {"t/fast": 0, "t/other": 0}
    lock = threading.Lock()

    def cb(s) -> None:
        with lock:
            got[str(s.key_expr)] += 1

    subs = [sub_s.declare_subscriber(k, cb) for k in got]
    try:
        deadline = time.monotonic() + 10
        while not got["t/other"] and time.monotonic() < deadline:  # the route is up
            pub_s.put("t/other", b"x")
            time.sleep(0.01)
        with lock:
            got.update({"t/fast": 0, "t/other": 0})
        t0, n = time.monotonic(), 0
        while time.monotonic() - t0 < 1.0:
            pub_s.put("t/fast", b"x" * 1000)
            n += 1
            if n % 10 == 0:  # (blocking: as fast as this, the default drop policy loses some to congestion)
                pub_s.put("t/other", b"y", congestion_control=zenoh.CongestionControl.BLOCK)
        span = time.monotonic() - t0
        deadline = time.monotonic() + 10
        while got["t/other"] < n // 10 and time.monotonic() < deadline:  # (delivered in order per key)
            time.sleep(0.01)
    finally:
        for s in subs:
            s.undeclare()
        sub_s.close()
        pub_s.close()
    assert n > 1000, f"only {n} puts in {span:.1f} s"
    assert got["t/other"] == n // 10, got
    assert 10 <= got["t/fast"] <= 100 * span * 1.1 + 2, f"{got['t/fast']} of {n} in {span:.1f} s"
