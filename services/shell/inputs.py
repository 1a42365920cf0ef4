"""The operator inputs a controller consumes (arm, base): newest message per stream, freshness in sim time,
and, in lockstep, whether tick k's operator input has arrived.

Safety: an input older than `timeout_ns` of sim time is ignored (zero motion); when the operator source
(`ingest`) loses its liveliness token, its inputs are dropped at once.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from locoman.schemas.graph import OPERATOR
from locoman.schemas.keys import ARMS
from locoman.schemas.messages import ArmsState, CartesianVelocity, OperatorForce
from locoman.shell.checks import check_arms_state

OPERATOR_SERVICE = OPERATOR  # the graph's operator source (schemas/graph.py: lockstep = "operator")
ZERO3 = np.zeros(3)
CLOCK_BACK_NS = 100_000_000  # [ns] of sim time


def clock_went_back(stamp_ns: int, last_ns: int) -> bool:
    """A stamp more than CLOCK_BACK_NS (100 ms) before the newest one handled: the sim's clock started over (the
    launcher restarted a sim that failed; a new lockstep run). Stamps only grow otherwise (per stream, in
    order), so a controller that kept waiting for stamps beyond its old newest would stay silent for as long
    as the old run lasted."""
    return last_ns >= 0 and stamp_ns < last_ns - CLOCK_BACK_NS


CLOCK_AHEAD_SLACK_NS = 20_000_000  # [ns] of sim time a stream may jump ahead beyond the wall time elapsed


class SimClock:
    """The sim's clock as one service sees it on its latest-value (state) inputs; no Zenoh.

    One message cannot move it: a stamp more than CLOCK_BACK_NS (100 ms) back is a restarted sim only once the
    sim's liveliness token has gone and come back since the clock was last taken (`on_sim`), else the message is
    rejected; a stamp further ahead than the wall time since the newest one (+ 20 ms + two ticks) is
    rejected too (the sim paces sim time to the wall clock in real time, catching up at most 0.1 s; in lockstep each
    message is one tick on). A forged `state/joints` stamped 0 or 1e18, a `vtr/<arm>` stamped 90 ms ahead:
    rejected and counted, the controllers carry on.

    "The wall time since the newest one" is measured from the least delayed of the messages taken (the largest
    stamp - receive time, `ref_ns`), not from the newest alone: a message that arrived late (its publisher
    stalled between taking a state and sending what it made of it: a loaded machine, a SIGSTOPped vtr resumed;
    the backlog of a link that was cut) would otherwise make every fresh message after it look as far ahead as
    it was late, and so reject them all for as long as the stream kept its usual delay (seen: a two-host graph
    whose controllers rejected half their `vtr` for tens of seconds; the base never driving again after a
    SIGSTOP / SIGCONT of vtr). That reference comes down by REF_DECAY of the wall time between messages taken
    (each interval counted up to REF_GAP_NS, so a stall of any length costs nothing): a sim that fell behind for
    good (re-anchored) is followed within seconds, a backlog of late messages leaves it where it was.

    But a stream late for longer brings the reference down to its delay (a lossy link: TCP's retransmissions
    held every message back), and a service's first message may be late (a restarted process still starting
    up): the fresh messages after it are then ahead of both, and nothing taken would ever move either (seen: a
    two-host graph's ingest rejected 7228 states after 3 s of 30 % loss, its clock 29 s behind by then). So a
    run of "ahead" rejections that agree with one another (stamps growing, their delays within the slack of the
    run's least) and spans REANCHOR_NS (0.25 s) of wall time, the sim's token present, is the sim's clock: taken
    as a first message, and counted (`reanchors`). Meanwhile the stream's inputs go stale: zero motion. A forged
    stream between the sim's own messages never gets there (each one taken ends the run)."""

    REF_DECAY = 0.05  # the reference comes down 5 % of the wall time between messages taken
    REF_GAP_NS = 10_000_000  # [ns] ... each interval counted up to 10 ms
    REANCHOR_NS = 250_000_000  # [ns] of wall time a run of agreeing "ahead" rejections spans to be taken

    def __init__(self, dt_ns: int) -> None:
        self.newest_ns = -1  # [ns] sim time of the newest stamp taken
        self._rx_ns = 0  # [ns] monotonic receive time of that message
        self._slack_ns = CLOCK_AHEAD_SLACK_NS + 2 * dt_ns
        self._epoch = 0  # sim processes seen to come back
        self._epoch_taken = 0
        self._gone = False
        self._lock = threading.Lock()
        self.ref_ns = 0  # [ns] the least delay's stamp - receive time (see the class doc)
        self._rx_taken_ns = 0  # [ns] receive time of the last message taken
        self.reanchors = 0  # runs of "ahead" rejections taken as the sim's clock (see `take`)
        self._run: tuple[int, int, int] | None = None  # that run: (first rx, last stamp, least delay's offset)

    def on_sim(self, alive: bool) -> None:
        """The sim's liveliness token appeared (alive) or went."""
        with self._lock:
            if not alive:
                self._gone = True
            elif self._gone:
                self._gone = False
                self._epoch += 1

    def _anchor(self, stamp_ns: int, rx_ns: int) -> None:
        """The clock taken from this message alone, as from a first one (the first message, a confirmed restart,
        a run of agreeing "ahead" rejections): the newest stamp and the reference are its."""
        self.newest_ns, self._rx_ns, self._epoch_taken = stamp_ns, rx_ns, self._epoch
        self.ref_ns, self._rx_taken_ns = stamp_ns - rx_ns, rx_ns
        self._run = None

    def _note(self, stamp_ns: int, rx_ns: int) -> None:
        """A message taken: the reference follows it up at once, and comes down slowly."""
        decay = int(self.REF_DECAY * min(max(rx_ns - self._rx_taken_ns, 0), self.REF_GAP_NS))
        self.ref_ns = max(self.ref_ns - decay, stamp_ns - rx_ns)
        self._rx_taken_ns = rx_ns

    def _ahead_run(self, stamp_ns: int, rx_ns: int) -> bool:
        """A message rejected as ahead extends the run of those before it if it agrees with them (its stamp beyond
        the run's last, its delay within the slack of the run's least), starts a new run if it is further ahead
        still, and else leaves the run as it was (one more delayed: a loaded machine's jitter); whether the run
        now spans REANCHOR_NS of wall time (the stream's delay fell for good: see `take`). Never while the sim's
        token is gone."""
        off, r = stamp_ns - rx_ns, self._run
        if self._gone:
            self._run = None
            return False
        if r is None or off > r[2] + self._slack_ns:
            self._run = r = (rx_ns, stamp_ns, off)
        elif stamp_ns > r[1] and off >= r[2] - self._slack_ns:
            self._run = r = (r[0], stamp_ns, max(r[2], off))
        return rx_ns - r[0] >= self.REANCHOR_NS

    def take(self, stamp_ns: int, rx_ns: int) -> tuple[str | None, bool]:
        """(why the stamp is rejected or None, whether it starts the clock over) for a message received at
        monotonic `rx_ns` [ns]."""
        with self._lock:
            if self.newest_ns < 0:
                self._anchor(stamp_ns, rx_ns)
                return None, False
            if clock_went_back(stamp_ns, self.newest_ns):
                if self._epoch == self._epoch_taken:
                    return (f"stamped {stamp_ns / 1e9:.3f} s, back from {self.newest_ns / 1e9:.3f} s with no sim "
                            "restart (its liveliness token did not go and come back)"), False
                self._anchor(stamp_ns, rx_ns)
                return None, True
            # ahead of the newest by more than the wall time since it (lockstep: one tick on), and ahead of the
            # least delayed message's clock (real time, after a late message): implausible
            allowed = self._slack_ns + max(rx_ns - self._rx_ns, 0)
            if stamp_ns - self.newest_ns > allowed and stamp_ns - rx_ns - self.ref_ns > self._slack_ns:
                if not self._ahead_run(stamp_ns, rx_ns):
                    return (f"stamped {stamp_ns / 1e9:.3f} s, {(stamp_ns - self.newest_ns) / 1e6:.0f} ms ahead of "
                            f"the stream's clock ({allowed / 1e6:.0f} ms plausible)"), False
                self.reanchors += 1  # the run is the sim's clock: taken from here on, as a first message
                self._anchor(stamp_ns, rx_ns)
                return None, False
            self._run = None
            if stamp_ns > self.newest_ns:
                self.newest_ns, self._rx_ns = stamp_ns, rx_ns
            self._note(stamp_ns, rx_ns)
            return None, False


@dataclass(frozen=True)
class OperatorTick:
    """What drives one arm at one tick."""

    input: str  # "force" | "velocity" | "object" | "none"
    f: np.ndarray  # (3,) [N] torso_2
    xd: np.ndarray  # (3,) [m/s] torso_2 (velocity/object input)
    mode: str  # "shared" | "baseline"
    control_point: str  # "ee" | "base"
    active: bool  # operator tracking and input fresh
    origin_ns: int  # t_pub_ns of the operator message


NONE = OperatorTick("none", ZERO3, ZERO3, "shared", "ee", False, 0)


class OperatorInputs:
    def __init__(self, timeout_s: float, operator_arms, tick_ns=lambda stamp_ns: stamp_ns) -> None:
        self.timeout_ns = int(timeout_s * 1e9)
        self.tick_ns = tick_ns  # tick stamp -> the operator tick in effect then (GraphConfig.operator_tick_ns)
        self.operator_arms = tuple(operator_arms)  # arms the operator source sends input for (ingest.arms)
        self.force: dict[str, OperatorForce | None] = {a: None for a in ARMS}
        self.vel: dict[str, CartesianVelocity | None] = {a: None for a in ARMS}
        self.obj: CartesianVelocity | None = None
        self.source_alive = False

    def on_force(self, m: OperatorForce) -> None:
        self.force[m.arm] = m

    def on_velocity(self, arm: str, m: CartesianVelocity) -> None:
        self.vel[arm] = m

    def on_object(self, m: CartesianVelocity) -> None:
        self.obj = m

    def on_source(self, alive: bool) -> None:
        self.source_alive = alive
        if not alive:  # the operator is gone: nothing it sent still counts
            self.force = {a: None for a in ARMS}
            self.vel = {a: None for a in ARMS}
            self.obj = None

    def _fresh(self, m, stamp_ns: int) -> bool:
        """Within the timeout of the tick, either side (an operator tick can be a little ahead of a controller's
        tick in real time; one far ahead is from a sim clock that has since started over)."""
        return m is not None and abs(stamp_ns - m.stamp_ns) <= self.timeout_ns

    def drop_ahead(self, stamp_ns: int) -> None:
        """The sim clock started over at `stamp_ns`: inputs stamped beyond it (+ the timeout) are from the old
        clock; dropped, so lockstep waits for the new clock's input instead of taking them as arrived."""
        lim = stamp_ns + self.timeout_ns

        def keep(m):
            return m if m is None or m.stamp_ns <= lim else None

        self.force = {a: keep(m) for a, m in self.force.items()}
        self.vel = {a: keep(m) for a, m in self.vel.items()}
        self.obj = keep(self.obj)

    def ready(self, arms, stamp_ns: int) -> bool:
        """Lockstep: has the operator input of tick `stamp_ns` arrived for `arms`? True when no operator
        source is alive (nothing to wait for)."""
        if not self.source_alive:
            return True
        stamp_ns = self.tick_ns(stamp_ns)  # the operator runs at its own (lower) rate: wait for its newest tick
        for a in arms:
            if a not in self.operator_arms:
                continue
            f = self.force[a]
            if f is None or f.stamp_ns < stamp_ns:
                return False
            if f.input == "velocity" and (self.vel[a] is None or self.vel[a].stamp_ns < stamp_ns):
                return False
            if f.input == "object" and (self.obj is None or self.obj.stamp_ns < stamp_ns):
                return False
        return True

    def driven_but_stale(self, arm: str, op: OperatorTick) -> bool:
        """Whether `op`, this tick's input of `arm`, is missing or stale though the operator drives that arm (its
        source alive, the arm in `ingest.arms`): counted as `operator_stale` by the controllers; in normal
        operation, never."""
        return op.input == "none" and self.source_alive and arm in self.operator_arms

    def tick(self, arm: str, stamp_ns: int) -> OperatorTick:
        f = self.force[arm]
        if not self._fresh(f, stamp_ns):
            return NONE
        if f.input == "force":
            return OperatorTick("force", np.asarray(f.f), ZERO3, f.mode, f.control_point, f.tracking, f.t_pub_ns)
        src = self.vel[arm] if f.input == "velocity" else self.obj
        if not self._fresh(src, stamp_ns):
            return NONE
        return OperatorTick(f.input, ZERO3, np.asarray(src.v), f.mode, f.control_point, f.tracking,
                            max(f.t_pub_ns, src.t_pub_ns))


def subscribe_operator(svc, ops: OperatorInputs, then: Callable[[], None]) -> None:
    """Subscribe service `svc` to the operator's inputs into `ops`: each arm's force (only on its own key) and
    velocity, and the object velocity; `then()` after each one taken (under the service's lock)."""
    def force(m: OperatorForce) -> None:
        ops.on_force(m)
        then()

    def velocity(m: CartesianVelocity, arm: str) -> None:
        ops.on_velocity(arm, m)
        then()

    def obj(m: CartesianVelocity) -> None:
        ops.on_object(m)
        then()

    for a in ARMS:
        svc.subscribe(svc.keys.operator_force(a), OperatorForce, force,
                      validate=lambda m, a=a: None if m.arm == a else f"arm {m.arm} on the {a} key")
        svc.subscribe(svc.keys.operator_velocity(a), CartesianVelocity, lambda m, a=a: velocity(m, a))
    svc.subscribe(svc.keys.operator_object_velocity, CartesianVelocity, obj)


class VtrTicks:
    """What the controllers (arm, base) share, mixed in before `Service`: their operator inputs (`ops`) and their
    tick. `_try` runs on each new `vtr` (both arms) and, in lockstep, on each operator input too (a tick waits for
    both there); `_begin()` says which tick to run. Its hooks (`on_params`, `on_alive`, `on_new_clock`) do their
    part and call on (`super()`)."""

    def _try(self) -> None:
        raise NotImplementedError

    def start_ticks(self) -> None:
        """In `setup`, once what `_try` uses exists: the operator inputs, no tick run yet, and the subscriptions to
        `vtr` and the operator inputs (each arm's force, only on its own key, and velocity; the object velocity)."""
        self.ops = OperatorInputs(self.cfg.input_timeout_s, self.graph.ingest.arms, self.graph.operator_tick_ns)
        self.vtr: ArmsState | None = None
        self.last_k = -1  # the last tick run [ns]
        self.lockstep = self.graph.clock == "lockstep"
        self.subscribe(self.keys.vtr, ArmsState, self._on_vtr, validate=check_arms_state)
        subscribe_operator(self, self.ops, self._try if self.lockstep else lambda: None)

    def on_params(self, new) -> None:
        self.ops.timeout_ns = int(new.input_timeout_s * 1e9)
        super().on_params(new)

    def on_alive(self, service: str, alive: bool) -> None:
        if service == OPERATOR_SERVICE:
            self.ops.on_source(alive)
            self._try()
        super().on_alive(service, alive)

    def on_new_clock(self, stamp_ns: int) -> None:
        self.ops.drop_ahead(stamp_ns)
        self.last_k = -1
        super().on_new_clock(stamp_ns)

    def _on_vtr(self, m: ArmsState) -> None:
        self.vtr = m
        self._try()

    def _begin(self) -> tuple[int, int] | None:
        """(the tick [ns] to run now, the one run before it or -1), taken as run (`last_k`, `stamp_ns`); or None."""
        v = self.vtr
        if v is None or v.stamp_ns <= self.last_k:
            return None
        k = v.stamp_ns
        if self.lockstep and not self.ops.ready(ARMS, k):
            return None
        prev, self.last_k, self.stamp_ns = self.last_k, k, k
        return k, prev
