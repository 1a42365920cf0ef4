"""The graph's message ends per tick (`locoman bench ends`), counted in a lockstep run with the recorder: the
design's cost per tick, independent of the machine's load. One Zenoh-Python message costs about the same CPU at
each end whatever its size, so this count is what a control rate costs."""

from __future__ import annotations

import pytest

from locoman.bench.ends_bench import count_ends


@pytest.fixture(scope="module")
def ends():
    return count_ends(ticks=300)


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
