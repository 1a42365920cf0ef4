"""Whether a real-time graph holds its control rate, judged from the sim's diag (pure: no Zenoh).

"Holds" (the runtime's first promise) means, over a window: fewer than `LATE_PCT_MAX` % late ticks (a tick
started more than 1 ms past its schedule, or one a stall left out: `pace`) and every command stream reaching the
sim on at least `CMD_PCT_MIN` % of the ticks (the controllers ran every tick). The launcher says it in its status
line and warns once with the rate this machine holds; `locoman bench graph` reports the same criteria. `pace` is
the sim's real-time schedule itself.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from locoman.schemas.messages import Diag

LATE_PCT_MAX = 0.5  # [%] of ticks late, at most (exclusive)
LATE_S = 1e-3  # [s] a tick that starts more than this past its schedule is late
CATCHUP_PERIODS = 2  # [periods] a tick further behind than this (and LATE_S) is a stall: the schedule starts over
CMD_PCT_MIN = 99.0  # [%] of ticks on which each command stream reaches the sim, at least
RUNNABLE_SLACK = 0.02  # a measured rate this close below a runnable one counts as that one (`holds_hz`)


class Pace(NamedTuple):
    """The real-time sim's schedule at one tick (`pace`)."""

    late: bool  # this tick started more than LATE_S past its slot
    missed: int  # ticks of the schedule a stall left out (not run: late too)
    stall_s: float  # [s] how far behind a stall found the schedule (0.0: no stall)
    t_next: float  # [s] when the next tick is due


def pace(t_due: float, now: float, dt: float) -> Pace:
    """The schedule of the real-time sim's loop at a tick due at t_due [s] and started at now [s] (one clock),
    period dt [s].

    Up to CATCHUP_PERIODS periods behind (and at least LATE_S), the schedule keeps its slots: the next ticks start
    at once until it has caught up (a tick or two of scheduling jitter). Further behind, the machine stalled (the
    whole VM stopped, a debugger, a suspend). Then the ticks it left out are not run back to back to catch up: they
    would come faster than the controllers can answer, and each would be late too (four 50 ms stops of the whole
    graph at 1 kHz cost about 60-70 late ticks each that way, and 1.0-2.6 % of the window's commands). Instead the
    schedule starts over from now, and the ticks left out count as late. Sim time then falls behind the wall clock
    by the stall."""
    behind = now - t_due
    if behind > max(CATCHUP_PERIODS * dt, LATE_S):
        return Pace(True, int(behind / dt), behind, now + dt)
    return Pace(behind > LATE_S, 0, 0.0, t_due + dt)


def command_streams(d: Diag) -> list[str]:
    """The sim's command inputs (`cmd/arm`, `cmd/base`)."""
    return sorted(s for s in d.received if s.startswith("cmd/"))


@dataclass(frozen=True)
class RateWindow:
    """The sim's figures over one window between two of its diags."""

    target_hz: float
    ticks: int
    span_s: float
    late: int
    commands: dict[str, int]  # per command stream: commands received in the window (and applied)
    computed: dict[str, int] | None = None  # per command stream: received + rejected (late ones too)
    timestep_s: float = 0.0  # the sim model's timestep [s] (its diag's `timestep_us`; 0: not known)
    missed: int = 0  # ticks of the schedule stalls left out (`pace`): not run, and late
    stalls: int = 0  # times the schedule started over in the window (`pace`)

    @property
    def tick_hz(self) -> float:
        return self.ticks / self.span_s

    @property
    def late_pct(self) -> float:
        """The share of the schedule's ticks not started on time [%]: those run late and those stalls left out."""
        return late_pct(self.ticks, self.late, self.missed)

    @property
    def cmd_pct(self) -> dict[str, float]:
        """Per command stream, the share of ticks it reached the sim on [%] (at most 100)."""
        return {s: min(100.0, 100.0 * n / max(self.ticks, 1)) for s, n in self.commands.items()}

    @property
    def skipped_pct(self) -> float:
        """The share of ticks the slowest command stream missed [%]: the controllers skipped those ticks."""
        return 100.0 - min(self.cmd_pct.values(), default=0.0)

    @property
    def held(self) -> bool:
        return (self.late_pct < LATE_PCT_MAX and bool(self.commands)
                and all(v >= CMD_PCT_MIN for v in self.cmd_pct.values()))

    @property
    def holds_hz(self) -> float:
        """About the rate this machine holds [Hz]: the rate the slowest command stream reached the sim at (the
        controllers computed that many ticks a second), and no more than the ticks started on time."""
        # the commands the controllers computed, those the sim refused as too late included: at a rate too high
        # for the machine most arrive beyond the command TTL, and the ones applied alone would say 0 Hz
        cmd = min((self.computed or self.commands).values(), default=0) / self.span_s
        hz = min(self.tick_hz, cmd, self.tick_hz * (1.0 - self.late / max(self.ticks, 1)))
        # a rate the sim can run, within RUNNABLE_SLACK of the figure (249.6 ticks a second at 250 Hz: 250, not 200)
        return runnable(hz * (1.0 + RUNNABLE_SLACK), self.timestep_s) if self.timestep_s > 0 else hz

    def status(self) -> str:
        """The status line's part: held, or what is not."""
        if self.held:
            return f"rate held ({self.tick_hz:.0f} Hz)"
        return (f"rate NOT held: {self.late_pct:.1f} % late ticks, controllers skipped {self.skipped_pct:.0f} % "
                f"of ticks")


def rate_window(d0: Diag, d1: Diag, target_hz: float) -> RateWindow | None:
    """The window between two sim diags; None if it is empty or the sim restarted in between."""
    if "ticks" not in d0.counters or "ticks" not in d1.counters:
        return None
    ticks = int(d1.counters["ticks"] - d0.counters["ticks"])
    span = (d1.t_pub_ns - d0.t_pub_ns) / 1e9
    if ticks <= 0 or span <= 0:
        return None
    late = int(d1.counters.get("late_ticks", 0) - d0.counters.get("late_ticks", 0))
    missed = int(d1.counters.get("missed_ticks", 0) - d0.counters.get("missed_ticks", 0))
    stalls = int(d1.counters.get("stalls", 0) - d0.counters.get("stalls", 0))
    cmd = {s: d1.received.get(s, 0) - d0.received.get(s, 0) for s in command_streams(d1)}
    if late < 0 or missed < 0 or any(n < 0 for n in cmd.values()):
        return None
    computed = {s: n + d1.rejected.get(s, 0) - d0.rejected.get(s, 0) for s, n in cmd.items()}
    return RateWindow(target_hz, ticks, span, late, cmd, computed, d1.counters.get("timestep_us", 0.0) / 1e6, missed,
                      stalls)


def late_pct(ticks: float, late: float, missed: float = 0.0) -> float:
    """Of the schedule's ticks (`ticks` run and `missed`, left out by stalls), the share not started on time [%]:
    `late` of those run, and every one left out."""
    return 100.0 * (late + missed) / max(ticks + missed, 1)


def runnable(hz: float, timestep_s: float) -> float:
    """The highest control rate at or below `hz` [Hz] that the sim can run: its period a whole number of the
    model's timesteps `timestep_s` [s] (sim/core.py refuses any other), so 1 / (n timestep_s), and never above
    the model's own rate 1 / timestep_s."""
    n = max(1, math.ceil(1.0 / (max(hz, 1e-9) * timestep_s) - 1e-9))
    return 1.0 / (n * timestep_s)


def rate_text(hz: float) -> str:
    """A rate as `--set rate_hz=` takes it: exact enough for a period of whole timesteps (333.3333333)."""
    return f"{hz:.10g}"


def about(hz: float) -> str:
    """A rate rounded to what a user would set: 2 significant digits (380, 1200, 45)."""
    if hz <= 0:
        return "0"
    from math import floor, log10
    step = 10 ** max(floor(log10(hz)) - 1, 0)
    return f"{round(hz / step) * step:.0f}"


class RateWatch:
    """Feed it the sim's diags in order (`update`); `status` is the newest window's status, and `update` returns
    the warning once, when `persist` windows in a row after the first `warmup` ones did not hold the rate."""

    def __init__(self, target_hz: float, warmup: int = 2, persist: int = 3) -> None:
        self.target_hz = target_hz
        self.warmup, self.persist = warmup, persist
        self.prev: Diag | None = None
        self.windows = 0
        self.bad: list[RateWindow] = []
        self.last: RateWindow | None = None
        self.warned = False

    @property
    def status(self) -> str:
        return self.last.status() if self.last is not None else "rate: measuring"

    def update(self, d: Diag) -> str | None:
        prev, self.prev = self.prev, d
        w = rate_window(prev, d, self.target_hz) if prev is not None else None
        if w is None:
            return None
        self.last = w
        self.windows += 1
        if self.windows <= self.warmup:
            return None
        self.bad = [] if w.held else [*self.bad, w]
        if self.warned or len(self.bad) < self.persist:
            return None
        self.warned = True
        n = sum(x.ticks for x in self.bad)
        skipped = max(x.skipped_pct for x in self.bad)
        late = 100.0 * sum(x.late for x in self.bad) / max(n, 1)
        holds = min(x.holds_hz for x in self.bad)
        if self.bad[-1].timestep_s > 0:  # a rate the sim can run (`runnable`): set exactly as said
            shown, setting = f"{holds:.4g}", rate_text(holds)
        else:
            shown = setting = about(holds)
        return (f"the graph does not hold {self.target_hz:g} Hz: controllers skipped {skipped:.0f} % of ticks, "
                f"{late:.1f} % of ticks late: this machine holds about {shown} Hz "
                f"(--set rate_hz={setting}; `locoman bench graph --find-rate` measures it)")
