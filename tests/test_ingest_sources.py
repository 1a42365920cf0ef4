"""Properties of the operator sources (locoman.ingest.sources): the recorded file (sample-and-hold in sim time,
looping, validation with line numbers), the latest-sample timeout, and the UDP stream on a real socket."""

from __future__ import annotations

import json
import socket
import threading

import numpy as np
import pytest

from locoman.ingest import sources
from locoman.ingest.sources import LOST, FileSource, LatestSource, Raw, UdpSource


def write(tmp_path, lines) -> str:
    p = tmp_path / "ops.jsonl"
    p.write_text("\n".join(x if isinstance(x, str) else json.dumps(x) for x in lines) + "\n")
    return str(p)


LINES = [
    {"t": 0.0, "arm": "left", "r": [0.1, 0.0, 0.0]},
    {"t": 0.0, "arm": "right", "r": [0.0, 0.0, -0.1], "control_point": "base"},
    {"t": 1.0, "arm": "left", "r": [0.2, 0.0, 0.0], "tracking": False},
    {"t": 2.0, "arm": "left", "r": [0.3, 0.0, 0.0]},
]


def test_file_source_is_sample_and_hold_in_sim_time(tmp_path):
    """get(t) is the newest sample with time <= t; before the first sample: tracking lost; after the last it
    holds (no loop); an arm without samples is lost."""
    src = FileSource(write(tmp_path, LINES), loop=False)
    assert src.get("left", -0.5) is LOST
    for t, x in [(0.0, 0.1), (0.99, 0.1), (1.0, 0.2), (1.5, 0.2), (2.0, 0.3), (50.0, 0.3)]:
        assert src.get("left", t).r[0] == x, t
    assert src.get("left", 1.2).tracking is False and src.get("left", 2.0).tracking is True
    r = src.get("right", 7.0)
    assert r.control_point == "base" and r.r[2] == -0.1
    assert src.duration == 2.0


def test_file_source_loops_over_its_duration(tmp_path):
    """loop = True: the file replays from its start after its last sample (period duration + 1 ms)."""
    src = FileSource(write(tmp_path, LINES), loop=True)
    period = src.duration + 1e-3
    for t, x in [(0.5, 0.1), (2.0005, 0.3), (period + 0.5, 0.1), (period + 1.2, 0.2), (5 * period + 1.5, 0.2)]:
        assert src.get("left", t).r[0] == x, t


def test_blank_lines_are_skipped(tmp_path):
    """Empty lines are not samples (and do not shift the line numbers)."""
    src = FileSource(write(tmp_path, ["", json.dumps(LINES[0]), "   ", json.dumps(LINES[2])]), loop=False)
    assert len(src.t["left"]) == 2


@pytest.mark.parametrize("bad", [
    "not json",
    '{"t": 0.5, "arm": "left", "r": [0.0, 0.0]}',  # wrong length
    '{"t": 0.5, "arm": "left", "r": [0.0, 0.0, 9.0]}',  # beyond +-5 m
    '{"t": 0.5, "arm": "left", "r": [0.0, 0.0, 1e999]}',  # inf
    '{"t": 0.5, "arm": "left", "r": [0.0, 0.0, 0.0], "typo": 1}',  # unknown field
    '{"t": 0.5, "arm": "left", "r": [0.0, 0.0, 0.0], "control_point": "hand"}',
    '{"t": 0.5, "arm": "middle", "r": [0.0, 0.0, 0.0]}',  # not an arm of the robot
    '{"arm": "left", "r": [0.0, 0.0, 0.0]}',  # no time
])
def test_bad_lines_are_rejected_with_their_line_number(tmp_path, bad):
    """A malformed or out-of-range line is an error naming the file and the line (3 here, after a blank)."""
    p = write(tmp_path, [json.dumps(LINES[0]), "", bad, json.dumps(LINES[3])])
    with pytest.raises(ValueError, match=rf"{tmp_path}.*:3:"):
        FileSource(p, loop=False)


def test_unsorted_times_are_rejected_with_the_line_number(tmp_path):
    """Times must not decrease per arm; the error names the arm and the line that goes back in time (4).
    Interleaved arms are fine."""
    FileSource(write(tmp_path, LINES), loop=False)  # left 0, 1, 2 with right in between: sorted
    p = write(tmp_path, [LINES[0], LINES[1], LINES[3], LINES[2]])  # left: 0, 2, then 1 on line 4
    with pytest.raises(ValueError, match="not sorted") as e:
        FileSource(p, loop=False)
    assert "left" in str(e.value)
    assert ":4" in str(e.value), f"the message does not locate the offending line: {e.value}"


class FakeClock:
    """Stands in for the `time` module inside locoman.ingest.sources."""

    def __init__(self) -> None:
        self.ns = 1_000_000_000

    def monotonic_ns(self) -> int:
        return self.ns


def test_latest_source_times_out(monkeypatch):
    """The newest sample per arm counts until timeout_s after its receipt (wall, monotonic); then tracking
    is lost. A new sample revives it. Sim time `t` plays no role."""
    clock = FakeClock()
    monkeypatch.setattr(sources, "time", clock)
    src = LatestSource(0.1)
    assert src.get("left", 0.0) is LOST
    raw = Raw(np.array([0.1, 0.2, 0.3]), True)
    src.put("left", raw)
    clock.ns += 100_000_000
    assert src.get("left", 1e9) is raw  # exactly the timeout: still fresh
    assert src.get("right", 0.0) is LOST
    clock.ns += 1
    assert src.get("left", 0.0) is LOST
    src.put("left", raw)
    assert src.get("left", 0.0) is raw


@pytest.fixture
def udp():
    cv = threading.Condition()
    rejects: list[str] = []

    def on_reject(msg: str) -> None:
        with cv:
            rejects.append(msg)
            cv.notify_all()

    src = UdpSource("127.0.0.1", 0, 30.0, on_reject)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        yield src, tx, cv, rejects
    finally:
        tx.close()
        src.close()
        src.thread.join(timeout=5.0)
        assert not src.thread.is_alive()


def _wait_rejects(cv: threading.Condition, rejects: list, n: int) -> None:
    with cv:
        assert cv.wait_for(lambda: len(rejects) >= n, timeout=5.0), f"only {len(rejects)} of {n} rejects"


def test_udp_source_receives_valid_datagrams_and_counts_malformed_ones(udp):
    """Valid DeviceSample datagrams become the newest sample of their arm; every malformed one (bad JSON,
    unknown field, wrong length, out of range, unknown arm) goes to on_reject and changes nothing. Datagrams
    from one socket on loopback arrive in order, so a trailing malformed one marks the earlier ones done."""
    src, tx, cv, rejects = udp
    assert src.port != 0
    addr = ("127.0.0.1", src.port)
    tx.sendto(json.dumps({"arm": "left", "r": [0.1, 0.0, 0.0]}).encode(), addr)
    tx.sendto(json.dumps({"arm": "right", "r": [0.0, 0.2, 0.0], "tracking": False,
                          "control_point": "base"}).encode(), addr)
    tx.sendto(json.dumps({"arm": "left", "r": [0.3, 0.0, 0.0]}).encode(), addr)
    tx.sendto(b"{not json", addr)
    _wait_rejects(cv, rejects, 1)
    assert src.received == 3
    np.testing.assert_array_equal(src.get("left", 0.0).r, [0.3, 0.0, 0.0])
    r = src.get("right", 0.0)
    assert r.tracking is False and r.control_point == "base"
    bad = [
        {"arm": "left", "r": [0.0, 0.0, 0.0], "typo": 1},
        {"arm": "left", "r": [0.0, 0.0]},
        {"arm": "left", "r": [0.0, 0.0, 50.0]},
        {"arm": "middle", "r": [0.0, 0.0, 0.0]},
    ]
    for b in bad:
        tx.sendto(json.dumps(b).encode(), addr)
    tx.sendto(b'{"arm": "left", "r": [NaN, 0, 0]}', addr)
    _wait_rejects(cv, rejects, 6)
    assert src.received == 3 and len(rejects) == 6
    np.testing.assert_array_equal(src.get("left", 0.0).r, [0.3, 0.0, 0.0])
    assert all(isinstance(m, str) and m for m in rejects)
