"""Faults and forged input on the real graph (issue 12): a service killed and restarted while the e-stop is
engaged, the death of one part and what the others do, forged stamps and semantic garbage. Real processes,
real Zenoh on loopback, the real MuJoCo model; lockstep where timing matters."""

from __future__ import annotations

import json
import signal
import time

import msgspec
import pytest
from graphs import Graph, sim_time_at, wait_for

from locoman.graph_client import ParamsError
from locoman.schemas.graph import ARM
from locoman.schemas.keys import OPERATOR_COPY
from locoman.schemas.messages import ArmCommand, ArmsState, BaseCommand, Diag, EStop, JointState, OperatorForce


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


def test_a_lockstep_participant_that_joins_late_gets_the_stalled_ticks_operator_input_on_the_nudge(tmp_path):
    """Lockstep, the left hand pushed, and a base that is alive (its liveliness token, declared by the test) but
    never answers: the sim stalls at its first tick and nudges (re-sends that tick's state every 2 s). A
    subscriber to the operator input that joins now, as a restarted controller does, gets that tick's operator
    input on the nudge: ingest re-sends it. (It did not: ingest skipped the repeated state, so a restarted base
    or arm controller could wait for an operator tick that never came, and the graph stood still: seen as a
    restarted base that sent 2 commands in 120 s.)"""
    with Graph(pushing(tmp_path), disable=("recorder", "panel", "base")) as g:
        state = g.collect("state/joints", JointState)
        token = g.session.liveliness().declare_token(g.keys.alive("base"))
        try:
            # the first nudge: the same state twice (nothing new is published until the base answers)
            k = wait_for(lambda: (s := state.snapshot()) and len(s) > 1 and s[-1].stamp_ns == s[-2].stamp_ns
                         and (s[-1].stamp_ns,), 30, "the sim to stall and nudge")[0]
            late = g.collect("operator/left/force", OperatorForce)
            got = wait_for(lambda: late.last(), 20, "the stalled tick's operator input on the nudge")
        finally:
            token.undeclare()
    assert got.stamp_ns == g.graph.operator_tick_ns(k), (got.stamp_ns, k)
    assert got.tracking and got.seq == 0, got  # tick 0's message, as it was sent


def test_a_dead_arm_controller_stops_the_base_and_a_dead_operator_source_makes_the_arms_hold(tmp_path):
    """Both hands pushed forward. SIGKILL the arm controller (both arms; the launcher restarts it): the base stops
    while it is gone (it drove on for 3.2 s before the death watch). Then SIGKILL ingest (not restarted): both
    arms hold their posture (they drifted back toward their rest posture at up to 0.68 rad/s)."""
    p = tmp_path / "both.jsonl"
    p.write_text("\n".join(json.dumps({"t": 0.0, "arm": a, "r": [0.15, 0.0, 0.0], "control_point": "ee"})
                           for a in ("left", "right")))
    ov = {"clock": "lockstep", "ingest": {"source": "file", "file": str(p), "loop": False, "arms": ["left", "right"]},
          "sim": {"duration_s": 120.0}, "launch": {"ingest": {"restart": "never"}}}
    with Graph(ov) as g:
        base = g.collect("cmd/base", BaseCommand)
        arm = {a: g.collect(f"cmd/arm/{a}", ArmCommand) for a in ("left", "right")}
        wait_for(lambda: (b := base.last()) is not None and b.v[0] > 0.02, 200, "the base to move forward")
        k_kill = base.last().stamp_ns
        old = g.proc("arm")
        n0, seq0 = len(arm["left"]), arm["left"].last().seq
        old.send_signal(signal.SIGKILL)
        wait_for(lambda: g.proc("arm") is not old, 30, "the launcher to restart the arm controller")
        back = wait_for(lambda: new_process_messages(arm["left"], n0, seq0), 120, "the restarted arm's commands")
        k_back = back[0].stamp_ns
        dead = [b for b in base.snapshot() if k_kill + 150_000_000 < b.stamp_ns < k_back - 100_000_000]
        # (empty when the launcher had the arm back within 250 ms of sim time: then there is no gap to check; the
        # frozen-arm test below checks the same stop in real time)
        assert all(b.v == [0.0, 0.0, 0.0] for b in dead), "the base stopped within 150 ms, until it was back"
        wait_for(lambda: (b := base.last()) is not None and b.v[0] > 0.02, 200, "the base to move again")
        k_kill = arm["right"].last().stamp_ns
        g.proc("ingest").send_signal(signal.SIGKILL)
        wait_for(lambda: arm["right"].last().stamp_ns > k_kill + 1_000_000_000, 120, "1 s of arm commands after")
        held = {a: [m for m in c.snapshot() if m.stamp_ns > k_kill + 150_000_000] for a, c in arm.items()}
    for a, ms in held.items():
        assert ms and all(m.q_ref == ms[0].q_ref and not any(m.qd_ref) for m in ms), f"the {a} arm holds its posture"


def test_a_frozen_arm_controller_stops_the_base_and_after_a_frozen_vtr_the_base_drives_again(tmp_path):
    """Real time (a SIGSTOPped participant stalls a lockstep graph: nothing moves there), 250 Hz, the left hand
    pushed so the base drives. SIGSTOP the arm controller for 1 s: its liveliness token stays, but its commands
    stop, and the base stops within the stale timeout plus its ramp (it kept driving: it watched only the
    token). SIGCONT: the base drives again. SIGSTOP vtr for 1 s, SIGCONT: the base drives again (it did not
    within 90 s: the controllers' sim clock took vtr's first, late message as the stream's pace and rejected
    every fresh one)."""
    with Graph(pushing(tmp_path, 600.0) | {"clock": "realtime", "rate_hz": 250.0}) as g:
        base, state = g.collect("cmd/base", BaseCommand), g.collect("state/joints", JointState)
        c = g.graph.base
        bound_ns = int((c.input_timeout_s + max(v / a for v, a in zip(c.v_max[:2], c.a_max[:2], strict=True))
                        + 0.05) * 1e9)  # the stale timeout, the ramp down from v_max, a few ticks

        def drives(after_ns: int = 0) -> bool:
            b = base.last()
            return b is not None and b.stamp_ns > after_ns and b.v[0] > 0.05

        def sim_past(k_ns: int, what: str) -> None:
            wait_for(lambda: (s := state.last()) is not None and s.stamp_ns > k_ns, 60, what)

        wait_for(drives, 120, "the base to drive")
        for svc in (ARM, "vtr"):
            proc = g.proc(svc)
            t_stop = time.monotonic_ns()
            proc.send_signal(signal.SIGSTOP)
            try:
                k0 = sim_time_at(state, t_stop)  # (the sim's time at the stop, not this observer's newest state)
                sim_past(k0 + 1_000_000_000, f"1 s of sim with {svc} stopped")
                k1 = state.last().stamp_ns
            finally:
                proc.send_signal(signal.SIGCONT)
            if svc == ARM:
                late = [b for b in base.snapshot() if k0 + bound_ns < b.stamp_ns <= k1 and any(b.v)]
                assert not late, (f"the base drove on with the arm controller frozen: {len(late)} commands of motion "
                                  f"{bound_ns / 1e6:.0f} ms after the SIGSTOP, e.g. {late[0].v}")
            wait_for(lambda k1=k1: drives(k1), 30, f"the base to drive again after {svc} was SIGCONTed")


# ---- forged and semantically wrong input on a running graph (real time, no operator) --------------------------
# (module-scoped: the tests below share one graph; the ones above start their own, so they come first)
CONTROLLERS = ("vtr", "arm", "base", "ingest")


@pytest.fixture(scope="module")
def idle_graph():
    with Graph({"ingest": {"source": "none"}}) as g:
        g.state, g.diag = g.collect("state/joints", JointState), g.collect("diag/*", Diag)
        g.vtr = g.collect("vtr", ArmsState)
        wait_for(lambda: (s := g.state.last()) is not None and s.stamp_ns > 500_000_000 and g.vtr.last(), 60,
                 "0.5 s of sim")
        yield g


def last_diags(g, after_ns: int) -> dict[str, Diag]:
    """Each service's newest diag published after monotonic time `after_ns`."""
    out = {}
    for d in g.diag.snapshot():
        if d.t_pub_ns > after_ns:
            out[d.service] = d
    return out


def test_wrong_joint_names_and_lengths_are_rejected_and_counted_not_handler_errors(idle_graph):
    g = idle_graph
    s, v = g.state.last(), g.vtr.last()
    names = ["bogus_" + n if n.startswith("j_arm1") else n for n in s.names]  # lengths right, names wrong
    bad_state = msgspec.structs.replace(s, names=names, seq=s.seq + 1)
    # 3 q values for the left arm's 6 joints: the message of both arms rejected, counted for the left arm
    left = msgspec.structs.replace(v.arms["left"], q=v.arms["left"].q[:3])
    bad_vtr = msgspec.structs.replace(v, arms={**v.arms, "left": left}, seq=v.seq + 1)
    t0 = time.monotonic_ns()
    for _ in range(20):
        g.put("state/joints", bad_state)
        g.put(OPERATOR_COPY.format(stream="state/joints"), bad_state)  # (what ingest takes in real time)
        g.put("vtr", bad_vtr)

    def counted():
        d = last_diags(g, t0)
        ok = all(n in d for n in CONTROLLERS) and d["vtr"].rejected.get("state/joints", 0) >= 20 \
            and d["ingest"].rejected.get("state/joints", 0) >= 20
        return ok and all(d[n].rejected.get("vtr/left", 0) >= 20 and d[n].rejected.get("vtr", 0) >= 20
                          and not d[n].rejected.get("vtr/right") for n in ("arm", "base")) and d

    d = wait_for(counted, 30, lambda: "the wrong joints counted as rejects at vtr, ingest, arm and base (per arm); "
                 f"rejected: { {n: x.rejected for n, x in last_diags(g, t0).items()} }")
    for n in CONTROLLERS:
        assert d[n].counters.get("handler_errors", 0) == 0, f"{n}: {d[n].last_error}"


def test_one_forged_stamp_neither_restarts_the_controllers_clock_nor_mutes_the_arm(idle_graph):
    """A state stamped 0 (the clock gone back) or 1e18 is no clock restart: that needs the sim's liveliness token
    to go and come back; a vtr stamped 90 ms ahead of the stream is rejected, so the arm's commands keep the
    sim's clock (the sim rejected 637 of them)."""
    g = idle_graph
    t0 = time.monotonic_ns()
    before = wait_for(lambda: (d := last_diags(g, t0)).get("sim") and d, 30, "a sim diag")["sim"]
    s, v = g.state.last(), g.vtr.last()
    for stamp in (0, 10**18, 0, 10**18):
        for stream in ("state/joints", OPERATOR_COPY.format(stream="state/joints")):  # (the latter: ingest's)
            g.put(stream, msgspec.structs.replace(s, stamp_ns=stamp, seq=s.seq + 1))
    n_forged = 10
    for _ in range(n_forged):
        v = g.vtr.last()
        g.put("vtr", msgspec.structs.replace(v, stamp_ns=v.stamp_ns + 90_000_000, seq=v.seq + 1))
    t1 = time.monotonic_ns()

    def sim_now() -> int:  # (this session's subscriber gets its own forged states too)
        return max(m.stamp_ns for m in g.state.snapshot()[-50:] if m.stamp_ns < 10**15)

    t_sim = sim_now()
    wait_for(lambda: sim_now() > t_sim + 300_000_000, 30, "0.3 s more of sim")
    d = wait_for(lambda: (d := last_diags(g, t1 + 1_100_000_000)) and all(n in d for n in (*CONTROLLERS, "sim"))
                 and d, 30, "fresh diags")
    for n in CONTROLLERS:
        assert d[n].counters.get("clock_restarts", 0) == 0, f"{n} took a forged stamp for a restarted sim"
    assert d["vtr"].rejected.get("state/joints", 0) >= 4, "vtr did not count the forged states"
    assert d["ingest"].rejected.get("state/joints", 0) >= 4, "ingest did not count the forged states"
    assert d["arm"].rejected.get("vtr", 0) >= n_forged
    # The arm is not muted: the sim takes its commands after the forged ones (it rejected every one of them, 637 in
    # 2.5 s, when the arm's clock had jumped). (Under load an arm command can arrive older than the TTL: counted as
    # cmd_stale, not this.) The forged ones themselves may cost a few: each is 90 ms ahead of the newest vtr this
    # observer had, which on a busy host lags the stream, and a forged vtr that the arm or the base then found
    # plausible makes one command stamped ahead of the sim (a CI run: 2). At most one per forged vtr and controller.
    rej = d["sim"].counters.get("cmd_ahead", 0) - before.counters.get("cmd_ahead", 0)
    assert rej <= 2 * n_forged, f"the sim rejected {rej} commands stamped ahead of its clock"
    d2 = wait_for(lambda: (x := last_diags(g, d["sim"].t_pub_ns + 1_500_000_000)).get("sim") and x, 30,
                  "a sim diag 1.5 s later")["sim"]
    later = d2.counters.get("cmd_ahead", 0) - d["sim"].counters.get("cmd_ahead", 0)
    assert later == 0, f"the sim rejected {later} more commands stamped ahead of its clock, well after the forged ones"


@pytest.mark.parametrize(("service", "change"), [
    ("base", {"v_max": [5.0, 5.0, 0.1]}), ("base", {"a_max": [40.0, 4.0, 2.0]}),
    ("sim", {"base_v_max": 5.0}), ("sim", {"cmd_timeout_s": 10.0}), ("sim", {"squat_min": -0.18}),
    ("arm", {"input_timeout_s": 10.0}), ("sim", {"paused": True}), ("sim", {"duration_s": 0.001})])
def test_params_beyond_the_launch_bounds_or_that_end_or_pause_the_run_are_refused(idle_graph, service, change):
    g = idle_graph
    before = g.params(service)
    with pytest.raises(ParamsError, match="launch|cannot change"):
        g.params(service, change)
    assert g.params(service) == before
    assert g.proc("sim").poll() is None


def test_params_may_move_to_the_safe_side_of_the_launch_bounds(idle_graph):
    g = idle_graph
    assert g.params("base", {"v_max": [0.2, 0.2, 0.05]})["v_max"] == [0.2, 0.2, 0.05]
    assert g.params("base", {"v_max": [0.4, 0.4, 0.1]})["v_max"] == [0.4, 0.4, 0.1], "and back up to the launch value"
    assert g.params("sim", {"base_v_max": 0.5})["base_v_max"] == 0.5
