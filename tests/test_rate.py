"""`locoman.shell.rate`: whether a real-time graph holds its rate, from the sim's diag (pure, no Zenoh)."""

from __future__ import annotations

import pytest

from locoman.schemas.config import load_graph
from locoman.schemas.messages import Diag
from locoman.shell.rate import CATCHUP_PERIODS, LATE_S, RateWatch, about, pace, rate_text, rate_window, runnable


def sim_diag(i: int, ticks: int, late: int, cmd: dict[str, int], timestep_us: float | None = None) -> Diag:
    """The sim's diag number i (1 s apart) with cumulative counters (and the model's timestep, as the sim
    reports it, if given)."""
    c = {"ticks": float(ticks), "late_ticks": float(late)} | ({} if timestep_us is None else
                                                              {"timestep_us": timestep_us})
    return Diag(service="sim", t_pub_ns=i * 10**9, seq=i, uptime_s=float(i), rates_hz={}, ages_ms={},
                received=dict(cmd), rejected={}, published={}, latency={}, counters=c)


def run(per_s: list[tuple[int, int, int, int]], target: float = 1000.0,
        timestep_us: float | None = None) -> tuple[RateWatch, list[str]]:
    """Feed windows of (ticks, late, cmd/arm, cmd/base) per second; the warnings returned."""
    w, out = RateWatch(target), []
    tot = [0, 0, 0, 0]
    for i, x in enumerate([(0, 0, 0, 0), *per_s]):
        tot = [a + b for a, b in zip(tot, x, strict=True)]
        d = sim_diag(i, tot[0], tot[1], {"cmd/arm": tot[2], "cmd/base": tot[3]}, timestep_us)
        if (msg := w.update(d)) is not None:
            out.append(msg)
    return w, out


def test_a_held_rate_never_warns_and_says_held():
    w, out = run([(1000, 2, 1000, 995)] * 10)
    assert out == [] and w.status == "rate held (1000 Hz)" and w.last.held


def test_skipped_ticks_warn_once_with_the_rate_the_machine_holds():
    """Controllers answering 380 of 1000 ticks a second: one warning (after the warm-up and 3 bad windows),
    naming the share skipped and about 380 Hz; the status says NOT held."""
    w, out = run([(1000, 3, 380, 400)] * 12)
    assert len(out) == 1
    assert "does not hold 1000 Hz: controllers skipped 62 % of ticks" in out[0]
    assert "this machine holds about 380 Hz" in out[0] and "--set rate_hz=380" in out[0]
    assert w.status.startswith("rate NOT held:") and "skipped 62 %" in w.status


def test_late_ticks_alone_fail_the_rate_and_the_estimate_leaves_them_out():
    w, out = run([(1000, 80, 1000, 1000)] * 6)  # every command in, but 8 % of ticks late
    assert len(out) == 1 and "8.0 % of ticks late" in out[0] and "about 920 Hz" in out[0]


def test_a_transient_at_start_or_one_bad_window_does_not_warn():
    _, out = run([(500, 200, 100, 100)] * 2 + [(1000, 0, 1000, 1000)] * 5)  # the warm-up windows
    assert out == []
    _, out = run([(1000, 0, 1000, 1000)] * 3 + [(1000, 50, 500, 500)] * 2 + [(1000, 0, 1000, 1000)] * 5)
    assert out == []


def test_a_window_across_a_sim_restart_or_without_ticks_is_skipped():
    a = sim_diag(1, 5000, 0, {"cmd/arm": 5000})
    assert rate_window(a, sim_diag(2, 100, 0, {"cmd/arm": 100}), 1000.0) is None  # counters went back
    assert rate_window(a, a, 1000.0) is None
    w = rate_window(sim_diag(0, 0, 0, {"cmd/arm": 0}), a, 1000.0)
    assert w.cmd_pct == {"cmd/arm": 100.0} and w.tick_hz == 5000.0


@pytest.mark.parametrize(("hz", "txt"), [(383.2, "380"), (1234.0, "1200"), (46.4, "46"), (7.2, "7"), (0.0, "0")])
def test_about_rounds_to_two_significant_digits(hz, txt):
    assert about(hz) == txt


def test_commands_refused_as_too_late_count_toward_the_rate_the_machine_holds():
    """At 10 kHz on a loaded machine every command can reach the sim beyond its TTL and be refused (none applied):
    the warning's estimate counts the commands the controllers computed (received + rejected), not 0 Hz."""
    d0 = Diag(service="sim", t_pub_ns=0, seq=0, uptime_s=0.0, rates_hz={}, ages_ms={}, received={"cmd/arm": 0},
              rejected={"cmd/arm": 0}, published={}, latency={}, counters={"ticks": 0.0, "late_ticks": 0.0})
    d1 = Diag(service="sim", t_pub_ns=10**9, seq=1, uptime_s=1.0, rates_hz={}, ages_ms={}, received={"cmd/arm": 0},
              rejected={"cmd/arm": 420, "cmd/arm/left": 3}, published={}, latency={},
              counters={"ticks": 9000.0, "late_ticks": 3000.0})
    w = rate_window(d0, d1, 10000.0)
    assert not w.held and w.cmd_pct == {"cmd/arm": 0.0} and w.holds_hz == pytest.approx(420.0)


@pytest.mark.parametrize(("hz", "want"), [(1000.0, 1000.0), (1500.0, 1000.0), (999.0, 500.0), (500.0, 500.0),
                                          (450.0, 1000 / 3), (380.0, 1000 / 3), (270.0, 250.0), (95.0, 1000 / 11),
                                          (0.5, 0.5), (0.0, 1e-9)])
def test_a_runnable_rate_is_the_highest_with_a_period_of_whole_model_timesteps(hz, want):
    got = runnable(hz, 0.001)
    assert got == pytest.approx(want) and got <= max(hz, 1e-9) + 1e-9
    if hz >= 1.0:  # what the warning tells the user to set is accepted as it is written
        g = load_graph(None, {"rate_hz": float(rate_text(got)), "ingest": {"rate_hz": 0.0}})
        n = g.dt / 0.001
        assert abs(n - round(n)) <= 1e-6 and round(n) >= 1  # (the sim's own check, sim/core.py)


def test_the_warning_names_a_rate_the_sim_can_run_when_it_knows_the_model_timestep():
    """380 of 1000 ticks answered, on a model with a 1 ms timestep: 380 Hz is no whole number of 1 ms periods (the
    sim would refuse `--set rate_hz=380`), so the warning says 333.3 Hz and the setting that gives it."""
    _, out = run([(1000, 3, 380, 400)] * 12, timestep_us=1000.0)
    assert len(out) == 1 and "this machine holds about 333.3 Hz" in out[0] and "--set rate_hz=333.3333333" in out[0]


def test_a_rate_held_all_but_a_few_ticks_is_that_rate_not_the_next_runnable_one_down():
    """249.6 ticks a second at 250 Hz (the window's span a little over 1 s, as measured): about 250 Hz, not 200."""
    w = rate_window(sim_diag(0, 0, 0, {"cmd/arm": 0}, 1000.0), sim_diag(1, 248, 0, {"cmd/arm": 248}, 1000.0), 250.0)
    assert w.holds_hz == pytest.approx(250.0)
    w = rate_window(sim_diag(0, 0, 0, {"cmd/arm": 0}, 1000.0), sim_diag(1, 240, 0, {"cmd/arm": 240}, 1000.0), 250.0)
    assert w.holds_hz == pytest.approx(200.0)  # (4 % short: the next one down)


def test_the_schedule_catches_up_a_tick_or_two_of_jitter_and_starts_over_after_a_stall():
    """`pace`, the real-time sim's schedule: on time, and behind by a little, the next tick keeps its slot (the
    ticks after it start at once until caught up); behind by more than CATCHUP_PERIODS periods (the machine
    stalled) the schedule starts over from now, with no burst of ticks to catch up, and the ticks it left out
    are counted (late, in the rate's figures)."""
    dt = 0.001
    assert pace(10.0, 10.0, dt) == (False, 0, 0.0, 10.0 + dt)  # on time
    assert pace(10.0, 10.0008, dt) == (False, 0, 0.0, 10.0 + dt)  # behind, not late
    assert pace(10.0, 10.0015, dt) == (True, 0, 0.0, 10.0 + dt)  # late, and caught up: the next tick at once
    p = pace(10.0, 10.050, dt)  # a 50 ms stall: this tick late, 50 left out; from now on
    assert p.late and p.missed == 50 and p.stall_s == pytest.approx(0.050) and p.t_next == pytest.approx(10.051)
    edge = CATCHUP_PERIODS * dt
    assert pace(10.0, 10.0 + edge * 0.99, dt).stall_s == 0.0 and pace(10.0, 10.0 + edge * 1.01, dt).stall_s > 0
    slow = 0.004  # 250 Hz: 6 ms behind is late but under 2 periods: caught up, no stall
    assert pace(10.0, 10.006, slow) == (True, 0, 0.0, 10.0 + slow)
    fast = 0.0002  # 5 kHz: 2 periods are under LATE_S; a stall is at least LATE_S behind
    assert pace(10.0, 10.0 + 0.9 * LATE_S, fast) == (False, 0, 0.0, 10.0 + fast)
    assert pace(10.0, 10.0 + 1.1 * LATE_S, fast).stall_s > 0


def test_ticks_a_stall_left_out_count_as_late_but_not_against_the_rate_the_ticks_run_hold():
    """A window of 1000 ticks run at 1 kHz and 50 a stall left out: 5 % of the schedule late (not held), while the
    rate the machine holds, by the ticks that ran, is still 1000 Hz; and a sim too slow for its rate, stalling
    again and again, is not held with late ticks under 100 %."""
    d0 = sim_diag(0, 0, 0, {"cmd/arm": 0, "cmd/base": 0}, 1000.0)
    d1 = sim_diag(1, 1000, 1, {"cmd/arm": 1000, "cmd/base": 1000}, 1000.0)
    d1.counters["missed_ticks"] = 50.0
    d0.counters["stalls"], d1.counters["stalls"] = 2.0, 3.0  # (counted since the sim started)
    w = rate_window(d0, d1, 1000.0)
    assert w.late_pct == pytest.approx(100 * 51 / 1050) and not w.held and w.holds_hz == 1000.0
    assert w.stalls == 1 and w.missed == 50
    d2 = sim_diag(1, 2000, 700, {"cmd/arm": 2000, "cmd/base": 2000}, 100.0)
    d2.counters["missed_ticks"] = 8000.0  # 10 kHz asked, 2000 ticks run
    w = rate_window(sim_diag(0, 0, 0, {"cmd/arm": 0, "cmd/base": 0}, 100.0), d2, 10000.0)
    assert 80.0 < w.late_pct < 100.0 and not w.held and 0 < w.holds_hz <= 2000.0
