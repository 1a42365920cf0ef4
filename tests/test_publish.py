"""Stream publishers and their view mirrors (`@view/<stream>`): the throttle as a pure function, then a
publisher on a real Zenoh session on loopback."""

from __future__ import annotations

import threading

import msgspec
import pytest
from graphs import free_port, wait_for

from locoman.schemas.config import ZenohConfig
from locoman.schemas.keys import VIEWED, Keys, viewed
from locoman.shell.publish import StreamPublisher, Throttle
from locoman.shell.session import open_session

MS = 1_000_000


def test_throttle_gives_its_rate_on_a_fixed_schedule():
    th = Throttle(60.0)
    due = [t for t in range(0, 3000) if th.due(t * MS)]  # a 1 kHz stream for 3 s
    assert len(due) == 180, "60 Hz on average, not 1000 / ceil(1000 / 60) = 58.8 Hz"
    gaps = {b - a for a, b in zip(due, due[1:], strict=False)}
    assert gaps == {16, 17}, gaps
    # each the first message at or after its slot k / 60 s: on the schedule, not drifting
    assert all(0 <= t * MS - k * th.period_ns < MS for k, t in enumerate(due))


def test_throttle_lets_a_slow_stream_through_and_starts_over_after_a_gap():
    th = Throttle(60.0)
    assert all(th.due(t * 50 * MS) for t in range(20)), "a 20 Hz stream is below the rate: every message"
    th = Throttle(60.0)
    assert th.due(0) and not th.due(10 * MS)
    assert th.due(500 * MS), "the first message after a gap goes at once"
    assert not th.due(501 * MS) and not th.due(516 * MS), "and the schedule starts over from it: no burst"
    assert th.due(517 * MS)


@pytest.mark.parametrize("rate", [0.0, -1.0, float("nan")])
def test_throttle_rejects_a_rate_that_is_not_positive(rate):
    with pytest.raises(ValueError, match="must be > 0 Hz"):
        Throttle(rate)


def test_viewed_streams_and_their_keys():
    k = Keys()
    for s in ("state/joints", "state/scene", "vtr", "operator/left/force", "cmd/base", "mode"):
        assert viewed(s)
        assert k.view(f"{k.prefix}/{s}") == f"{k.prefix}/@view/{s}"
    for s in ("cmd/arm", "operator/left/raw", "diag/sim", "estop", "vtr/left", "params/vtr/applied"):
        assert not viewed(s)
        with pytest.raises(ValueError, match="has no view mirror"):
            k.view(f"{k.prefix}/{s}")
    assert len(VIEWED) == 6


def test_a_viewed_stream_is_mirrored_at_the_view_rate_and_another_is_not():
    """1000 messages 1 ms apart (given clock) on a viewed stream: its mirror carries exactly the 60 the throttle
    lets through, byte for byte; a stream without a mirror declares none."""
    port = free_port()
    a = open_session(ZenohConfig(connect=[], listen=[f"tcp/127.0.0.1:{port}"]))
    b = open_session(ZenohConfig(connect=[f"tcp/127.0.0.1:{port}"], listen=[]))
    k = Keys()
    got: list[bytes] = []
    lock = threading.Lock()

    def cb(s) -> None:
        with lock:
            got.append(s.payload.to_bytes())

    sub = b.declare_subscriber(f"{k.prefix}/@view/**", cb)
    try:
        p = StreamPublisher(a, k, "state/joints", view_rate_hz=60.0)
        q = StreamPublisher(a, k, "cmd/arm", view_rate_hz=60.0)
        assert q.view is None
        wait_for(lambda: p.view.matching_status.matching, 30, "the view subscriber to match")
        th = Throttle(60.0)
        want = []
        for i in range(1000):
            m = msgspec.json.encode({"seq": i})
            due = th.due(i * MS)
            if due:
                want.append(m)
            p.put(m, now_ns=i * MS)
            q.put(m, now_ns=i * MS)
            if due:  # (the mirror is DROP: a burst that outran a loaded link would lose some; each one arrives first)
                wait_for(lambda: len(got) >= len(want), 30, f"view message {len(want)}")
        assert len(want) == 60
        assert p.mirrored == 60 and q.mirrored == 0
        with lock:
            assert got == want
        p.undeclare()
        q.undeclare()
    finally:
        sub.undeclare()
        b.close()
        a.close()
