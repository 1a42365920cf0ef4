"""Properties of the operator inputs a controller consumes (locoman.shell.inputs.OperatorInputs): freshness in
sim time, dropping everything when the operator source dies, and lockstep readiness."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from locoman.schemas.messages import CartesianVelocity, OperatorForce
from locoman.shell.inputs import NONE, OperatorInputs, SimClock, clock_went_back

TIMEOUT_S = 0.1
TIMEOUT_NS = 100_000_000


def force(arm="left", stamp=0, f=(1.0, 2.0, 3.0), input="force", t_pub=7, **kw) -> OperatorForce:
    return OperatorForce(stamp_ns=stamp, seq=0, t_pub_ns=t_pub, arm=arm, f=list(f), input=input, **kw)


def vel(stamp=0, v=(0.1, 0.0, -0.1), t_pub=9) -> CartesianVelocity:
    return CartesianVelocity(stamp_ns=stamp, seq=0, t_pub_ns=t_pub, v=list(v))


@given(st.integers(0, 10**12), st.integers(0, 3 * TIMEOUT_NS))
@settings(max_examples=200, deadline=None)
def test_force_is_used_while_fresh_in_sim_time_and_ignored_once_stale(stamp, age):
    """A force message counts for ticks up to timeout (sim time) after its stamp; older: the NONE tick."""
    ops = OperatorInputs(TIMEOUT_S, ("left",))
    ops.on_source(True)
    ops.on_force(force(stamp=stamp))
    t = ops.tick("left", stamp + age)
    if age <= TIMEOUT_NS:
        assert t.active and t.input == "force"
        np.testing.assert_array_equal(t.f, [1.0, 2.0, 3.0])
        assert t.origin_ns == 7
    else:
        assert t is NONE


def test_velocity_input_needs_a_fresh_velocity_too():
    """input = velocity: the tick is active only while BOTH the force (the operator's tick) and the velocity
    message are fresh; the tick carries the velocity, no force, and the newer of the two publish times."""
    ops = OperatorInputs(TIMEOUT_S, ("left",))
    ops.on_source(True)
    ops.on_force(force(stamp=TIMEOUT_NS * 2, input="velocity", t_pub=5))
    assert ops.tick("left", TIMEOUT_NS * 2) is NONE  # no velocity yet
    ops.on_velocity("left", vel(stamp=0))
    assert ops.tick("left", TIMEOUT_NS * 2) is NONE  # velocity stale
    ops.on_velocity("left", vel(stamp=TIMEOUT_NS * 2, t_pub=11))
    t = ops.tick("left", TIMEOUT_NS * 2)
    assert t.input == "velocity" and t.active and np.all(t.f == 0.0) and t.origin_ns == 11
    np.testing.assert_array_equal(t.xd, [0.1, 0.0, -0.1])
    ops.on_force(force(stamp=TIMEOUT_NS * 2, input="object"))
    assert ops.tick("left", TIMEOUT_NS * 2) is NONE  # object input, no object velocity
    ops.on_object(vel(stamp=TIMEOUT_NS * 2, v=(0.0, 0.2, 0.0)))
    np.testing.assert_array_equal(ops.tick("left", TIMEOUT_NS * 2).xd, [0.0, 0.2, 0.0])


def test_tracking_lost_is_an_inactive_tick():
    """tracking = False: the tick is not active (zero motion downstream), but mode and control point pass."""
    ops = OperatorInputs(TIMEOUT_S, ("left",))
    ops.on_force(force(tracking=False, mode="baseline", control_point="base"))
    t = ops.tick("left", 0)
    assert not t.active and t.mode == "baseline" and t.control_point == "base"


def test_source_death_drops_every_input_at_once():
    """When the operator source's liveliness token goes, nothing it sent counts, even if fresh."""
    ops = OperatorInputs(TIMEOUT_S, ("left", "right"))
    ops.on_source(True)
    ops.on_force(force("left", stamp=10, input="velocity"))
    ops.on_force(force("right", stamp=10, input="object"))
    ops.on_velocity("left", vel(stamp=10))
    ops.on_object(vel(stamp=10))
    assert ops.tick("left", 10).active and ops.tick("right", 10).active
    ops.on_source(False)
    assert ops.tick("left", 10) is NONE and ops.tick("right", 10) is NONE
    ops.on_source(True)  # a new source starts from nothing
    assert ops.tick("left", 10) is NONE


def test_ready_waits_only_for_operator_arms():
    """Lockstep: an arm the operator source does not drive is never waited for; a driven arm is ready once
    its force message of that tick (or newer) has arrived."""
    ops = OperatorInputs(TIMEOUT_S, ("left",))
    ops.on_source(True)
    assert ops.ready(("right",), 1000)
    assert not ops.ready(("left",), 1000)
    assert not ops.ready(("left", "right"), 1000)
    ops.on_force(force(stamp=999))
    assert not ops.ready(("left",), 1000)  # an older tick's input
    ops.on_force(force(stamp=1000))
    assert ops.ready(("left",), 1000) and ops.ready(("left", "right"), 1000)
    ops.on_force(force(stamp=1001))
    assert ops.ready(("left",), 1000)


def test_ready_waits_for_velocity_and_object_streams_only_when_the_force_says_so():
    """The force message names the input: velocity -> wait for that arm's velocity of the tick, object -> for
    the object velocity; force -> for nothing else."""
    ops = OperatorInputs(TIMEOUT_S, ("left",))
    ops.on_source(True)
    ops.on_force(force(stamp=50, input="force"))
    assert ops.ready(("left",), 50)  # no velocity needed
    ops.on_force(force(stamp=50, input="velocity"))
    assert not ops.ready(("left",), 50)
    ops.on_object(vel(stamp=50))
    assert not ops.ready(("left",), 50)  # the object stream does not stand in for the arm's velocity
    ops.on_velocity("left", vel(stamp=49))
    assert not ops.ready(("left",), 50)
    ops.on_velocity("left", vel(stamp=50))
    assert ops.ready(("left",), 50)
    ops.on_force(force(stamp=60, input="object"))
    assert not ops.ready(("left",), 60)
    ops.on_object(vel(stamp=60))
    assert ops.ready(("left",), 60)


def test_ready_is_true_when_no_source_is_alive():
    """Nothing to wait for without an operator source, before it appears and after it dies."""
    ops = OperatorInputs(TIMEOUT_S, ("left", "right"))
    assert ops.ready(("left", "right"), 123)
    ops.on_source(True)
    assert not ops.ready(("left",), 123)
    ops.on_source(False)
    assert ops.ready(("left", "right"), 123)


@given(st.integers(0, 10**12), st.integers(TIMEOUT_NS + 1, 10**12))
@settings(max_examples=200, deadline=None)
def test_a_force_far_ahead_of_the_tick_is_stale(stamp, ahead):
    """A message stamped more than the timeout ahead of the tick is from a sim clock that has since started
    over: not fresh (it was, for as long as the old run had lasted)."""
    ops = OperatorInputs(TIMEOUT_S, ("left",))
    ops.on_source(True)
    ops.on_force(force(stamp=stamp + ahead))
    assert ops.tick("left", stamp) is NONE
    ops.on_force(force(stamp=stamp + TIMEOUT_NS))  # a little ahead (real time: the operator's newer tick): used
    assert ops.tick("left", stamp).active


def test_drop_ahead_makes_lockstep_wait_for_the_new_clocks_input():
    ops = OperatorInputs(TIMEOUT_S, ("left", "right"))
    ops.on_source(True)
    ops.on_force(force("left", stamp=50 * 10**9, input="velocity"))
    ops.on_velocity("left", vel(stamp=50 * 10**9))
    ops.on_force(force("right", stamp=2_000_000))
    assert ops.ready(("left",), 3_000_000), "the old clock's input looks like it arrived"
    ops.drop_ahead(3_000_000)
    assert ops.force["left"] is None and ops.vel["left"] is None
    assert ops.force["right"] is not None, "input of the new clock stays"
    assert not ops.ready(("left",), 3_000_000)


def test_clock_went_back_only_beyond_100_ms():
    assert not clock_went_back(5, -1), "nothing handled yet"
    assert not clock_went_back(10**9, 10**9) and not clock_went_back(10**9 - TIMEOUT_NS, 10**9)
    assert clock_went_back(10**9 - TIMEOUT_NS - 1, 10**9)
    assert clock_went_back(0, 50 * 10**9)


def test_the_sim_clock_moves_back_only_on_a_confirmed_restart_and_not_implausibly_ahead():
    """SimClock: a stamp > 100 ms back is a restart only after the sim's token went and came back; a stamp ahead
    of the wall time elapsed (+ 20 ms + 2 ticks) is rejected; ticks at the wall clock's pace, a stall of
    seconds, and a lockstep burst (ticks faster than the wall clock, each one tick on) are taken."""
    ms = 1_000_000
    c = SimClock(dt_ns=ms)
    assert c.take(5000 * ms, 0) == (None, False)
    for k in range(1, 50):  # real time: one tick per ms
        assert c.take((5000 + k) * ms, k * ms) == (None, False)
    err, restart = c.take(0, 50 * ms)
    assert err and "no sim restart" in err and not restart
    err, _ = c.take(10**18, 51 * ms)
    assert err and "ahead" in err
    err, _ = c.take((5049 + 90) * ms, 52 * ms)  # a vtr forged 90 ms ahead
    assert err and "ahead" in err
    assert c.newest_ns == 5049 * ms, "the rejected stamps did not move the clock"
    for k in range(50, 150):  # lockstep: a tick every 0.1 ms of wall time
        assert c.take((5000 + k) * ms, 52 * ms + (k - 49) * ms // 10)[0] is None
    assert c.take(9000 * ms, 4000 * ms)[0] is None, "a service stalled for 4 s takes the newest state"
    c.on_sim(True)
    assert c.take(0, 4001 * ms)[0] is not None, "the sim's token seen again without going: no restart"
    c.on_sim(False)
    c.on_sim(True)
    assert c.take(0, 4002 * ms) == (None, True), "the sim came back: a new clock"
    assert c.take(ms, 4003 * ms) == (None, False)


def test_a_late_message_does_not_latch_the_sim_clock_against_the_fresh_ones():
    """A message that arrived late (its publisher stalled after taking it: a loaded machine, a SIGSTOPped vtr
    resumed) is taken, and the fresh messages after it, whose stamps run as far ahead of it as it was late, are
    taken too: the plausible stamp follows the least delayed recent messages, not the newest one. (It was the
    newest: after one message 300 ms late, every fresh one was rejected as "ahead" for as long as the stream
    kept its delay, on a loaded machine for tens of seconds, and for ever after a SIGSTOP / SIGCONT of vtr.)
    A forged stamp 90 ms ahead of the stream is still rejected."""
    ms = 1_000_000
    for late_ms in (300, 5000):  # a stall of a loaded machine; a SIGSTOP of seconds
        c = SimClock(dt_ns=ms)
        for k in range(200):  # real time, 0.5 ms of delay
            assert c.take((1000 + k) * ms, k * ms + ms // 2) == (None, False)
        rx = 200 * ms + late_ms * ms  # the publisher stalled: tick 1200 arrives late_ms late
        assert c.take(1200 * ms, rx) == (None, False)
        for j in range(1, 100):  # then it takes the newest tick again: fresh messages, 0.5 ms of delay
            k = 200 + late_ms + j
            assert c.take((1000 + k) * ms, k * ms + ms // 2)[0] is None, f"fresh tick {j} after {late_ms} ms late"
        k = 200 + late_ms + 99
        err, _ = c.take((1000 + k + 90) * ms, k * ms + ms)
        assert err and "ahead" in err, "a stamp forged 90 ms ahead"
    # A link cut for 1 s: the 1000 ticks queued meanwhile arrive in a burst (0.05 ms apart), then fresh ones.
    c = SimClock(dt_ns=ms)
    for k in range(2000):
        assert c.take((1000 + k) * ms, k * ms + ms // 2)[0] is None
    for j in range(1000):
        assert c.take((3000 + j) * ms, 3000 * ms + j * ms // 20)[0] is None, "a queued tick"
    for k in range(4000, 4100):
        assert c.take((1000 + k) * ms, k * ms + ms // 2)[0] is None, f"fresh tick {k} after the cut's backlog"


def test_a_stream_whose_delay_fell_is_taken_again_within_the_reanchor_window():
    """A stream that was late for seconds (a lossy link: TCP's retransmissions held every message back 200 ms,
    and the least-delay reference came down to them) and then fresh again: its fresh messages are ahead of both
    the newest late one and the reference, so each is rejected; before, for ever (a two-host CI run: the
    operator side's ingest rejected 7228 states after 3 s of 30 % loss, its clock 29 s behind by then, and the
    base never drove again). A run of such rejections that agree with one another (stamps growing, the same
    delay within the slack) for SimClock.REANCHOR_NS of wall time is the sim's clock: taken, and counted
    (`reanchors`). The same for a service whose first state was late (a restarted process still starting up).
    A forged stream between the sim's own fresh messages never gets there: each message taken ends the run."""
    ms = 1_000_000
    win = SimClock.REANCHOR_NS // ms
    for first_late_ms in (0, 150):
        c = SimClock(dt_ns=ms)
        k = 0
        if first_late_ms:  # a restarted service: its first state taken late, then fresh ones
            assert c.take(1000 * ms, first_late_ms * ms) == (None, False)
            k = first_late_ms
        else:
            for k in range(1000):  # real time, 0.5 ms of delay
                assert c.take((1000 + k) * ms, k * ms + ms // 2) == (None, False)
            for k in range(1200, 4000):  # 3 s of a lossy link: nothing for 200 ms, then every message 200 ms late
                assert c.take((1000 + k - 200) * ms, k * ms)[0] is None
        rejected = 0
        for j in range(1, win + 100):  # fresh again: 0.5 ms of delay
            err, restart = c.take((1000 + k + j) * ms, (k + j) * ms + ms // 2)
            assert not restart
            if err is None:
                break
            assert "ahead" in err
            rejected += 1
        else:
            raise AssertionError(f"{rejected} fresh messages rejected after the stream's delay fell, and more")
        assert win - 5 <= rejected <= win + 5, f"{rejected} rejected ({win} ms of wall time to re-anchor)"
        assert c.reanchors == 1
        for j2 in range(j + 1, j + 100):
            assert c.take((1000 + k + j2) * ms, (k + j2) * ms + ms // 2) == (None, False), "fresh, after"
    # a forger's stream 90 ms ahead, between the sim's own messages: rejected, every one, for as long as it goes
    c = SimClock(dt_ns=ms)
    for k in range(3000):
        assert c.take((1000 + k) * ms, k * ms + ms // 2)[0] is None
        err, _ = c.take((1000 + k + 90) * ms, k * ms + ms * 3 // 4)
        assert err and "ahead" in err
    assert c.reanchors == 0 and c.newest_ns == 3999 * ms
