"""The README's fault table as tests (issue 12): on ONE real-time graph (recorder on, the left hand pushed to
the left so that the base drives sideways), each service in turn SIGKILLed (the launcher restarts it by policy)
and SIGSTOPped (then SIGCONTed), one fault at a time, each followed by recovery. (The bounded flood of bad
payloads on every subscribed key is tests/test_flood.py.)

Per fault, a row (shown with `pytest -s`): what the robot did, the stop latency in sim time from the fault to
the base at rest (planar pelvis speed below V_EPS, from `state/joints`) and to the arms at rest (every arm
joint's |dq| below QD_EPS), what the controllers commanded meanwhile (`cmd/*`), and the recorder's sequence gaps
over the fault (data lost). Real processes, real Zenoh on loopback, the real MuJoCo model."""

from __future__ import annotations

import json
import math
import signal
import time

import msgspec
import numpy as np
import pytest
import zenoh
from graphs import Graph, sim_time_at, wait_for

from locoman.schemas.graph import NODES, RECORDER
from locoman.schemas.keys import service_of_alive
from locoman.schemas.messages import ArmCommand, BaseCommand, Diag, JointState

RATE_HZ = 250.0  # the probe's rate: real time on a loaded 2-core machine
V_EPS = 0.02  # [m/s] planar pelvis speed taken as "the base is at rest"
QD_EPS = 0.05  # [rad/s] arm joint speed taken as "the arm is at rest"
MARGIN_S = 0.1  # [s] on top of the config's stop time: the observer's lag and the wheels' settling
STOP_S = 1.0  # [s] of sim time a service (but the sim) stays SIGSTOPped
PUSH = 0.15  # the operator's push on the left hand, to the left (of r_max: the file source's `r`)
V_DRIVE = 0.05  # [m/s] planar pelvis speed and base command taken as "the base drives"
# [ns] of sim time: the robot's coming to rest is asserted when the service stayed down longer (measured 0.23-0.77 s
# from the fault to the pelvis and arms at rest: the commanded stop, then the body settling on its legs)
REST_NS = 900_000_000
LOSS_MAX = 0.01  # of the messages recorded over a row: the most the recorder may lose over another service's fault
STATE_SLACK_TICKS = 3  # ticks past the newest state this observer has that a controller may have had
SERVICES = ("sim", "vtr", "arm", "base", "ingest", "recorder", "router")
# the arms whose commands must go still when the service goes (the faulted arm itself; both without VTR or operator);
# with the base gone, the arms follow fresh operator input: measured, not asserted (the "arm cmd" column)
HOLDS = {"vtr": ("left", "right"), "ingest": ("left", "right"), "arm": ("left", "right"),
         "base": ("left", "right")}
ROWS: list[str] = []


class Stamped(msgspec.Struct):
    stamp_ns: int
    seq: int


def lease_less_s(z, intervals: int) -> float:
    """[s] the Zenoh lease less `intervals` keep-alive intervals (`z`: the graph's `zenoh` config): a stall under
    the lease less one is one that every link rides through. The sim's SIGSTOP lasts the lease less two (1.6 s)."""
    return z.lease_ms / 1e3 * (1 - intervals / z.keep_alive)


def planar(s: JointState) -> float:
    return math.hypot(s.pelvis_lin_vel[0], s.pelvis_lin_vel[1])


def arm_speed(s: JointState) -> float:
    return max(abs(dq) for n, dq in zip(s.names, s.dq, strict=True) if n.startswith("j_arm"))


@pytest.fixture(scope="module")
def driven(tmp_path_factory):
    d = tmp_path_factory.mktemp("fault_table")
    push = d / "operator.jsonl"
    # the left hand pushed to the left (+y): the base drives sideways at about 0.2 m/s on open floor. Pushed ahead
    # (+x), it met the scene's wall (x = 1.45 m) about 7 s of sim into driving, where the contact cut holds it
    # (rightly): the last rows then saw the base drive only when the pelvis bounced off the wall (after 6.9 s)
    push.write_text(json.dumps({"t": 0.0, "arm": "left", "r": [0.0, PUSH, 0.0], "control_point": "ee"}))
    ov = {"rate_hz": RATE_HZ, "ingest": {"source": "file", "file": str(push), "loop": False},
          "sim": {"duration_s": 3600.0}, "recorder": {"out": str(d / "rec.mcap")},
          "launch": {n: {"restart": "on-failure", "max_restarts": 3} for n in SERVICES}}
    with Graph(ov, enable=("recorder",)) as g:
        g.dir = d
        g.state = g.collect("state/joints", JointState)
        g.base = g.collect("cmd/base", BaseCommand)
        g.arms = {a: g.collect(f"cmd/arm/{a}", ArmCommand) for a in ("left", "right")}
        g.diags = g.collect("diag/*", Diag)  # every service's: the recorder's gaps, what a failed recovery says
        g.broken = ""  # why the graph did not recover, once a row found it so (`moving`)
        g.fault = ""  # the newest row's fault, as printed
        # each controller's first output, from the start: its old process's messages are in it before a fault, so
        # the restarted process's first one shows by its seq (a collector made at the fault could miss the old ones)
        g.outs = {s: g.collect(next(o for n in NODES if n.name == s for o in n.outputs), Stamped)
                  for s in ("vtr", "arm", "base", "ingest")}
        g.ups = []  # (service, the observer's newest sim time) when a service's liveliness token appears
        g.downs = []  # the services whose token went, in order

        def on_alive(smp) -> None:
            if smp.kind == zenoh.SampleKind.PUT and (s := g.state.last()) is not None:
                g.ups.append((service_of_alive(str(smp.key_expr)), s.stamp_ns))
            elif smp.kind == zenoh.SampleKind.DELETE:
                g.downs.append(service_of_alive(str(smp.key_expr)))

        g.alive_sub = g.session.liveliness().declare_subscriber(g.keys.alive_all, on_alive)
        c = g.graph
        # the stop bound from config: the stale-input timeout, the base's braking time from v_max at a_max, and
        # the sim's command expiry (a controller gone silent: the drives stop the base themselves)
        brake = max(v / a for v, a in zip(c.base.v_max[:2], c.base.a_max[:2], strict=True))
        g.bound_s = max(c.base.input_timeout_s, c.sim.cmd_timeout_s) + brake + MARGIN_S
        print(f"\nstop bound: max(input_timeout_s {c.base.input_timeout_s}, cmd_timeout_s {c.sim.cmd_timeout_s}) "
              f"+ v_max/a_max {brake:.3f} + margin {MARGIN_S} = {g.bound_s:.3f} s")
        print("stop: sim time [ms] from the fault to the drives commanded still (cmd/*, or the sim's command expiry), "
              f"and to the robot at rest (state/joints: planar pelvis speed < {V_EPS} m/s, arm |dq| < {QD_EPS} rad/s)")
        print(f"{'fault':<17} {'base cmd':>8} {'arm cmd':>8} {'base rest':>8} {'arm rest':>8} {'recover s':>9} "
              f"{'rec gaps':>8}  what the robot did")
        yield g
        print("\n" + "\n".join(ROWS))


def moving(g, timeout: float = 90.0) -> None:
    """Until the base drives (fresh operator input, the graph whole again), on fresh states."""
    if g.broken:  # (the rows share one graph: the rows after one that did not recover would wait in vain)
        raise AssertionError(f"the graph did not recover in an earlier row: {g.broken}")
    n = len(g.state)
    try:
        wait_for(lambda: len(g.state) > n + 5 and (s := g.state.last()) is not None and planar(s) > V_DRIVE
                 and (b := g.base.last()) is not None and math.hypot(b.v[0], b.v[1]) > V_DRIVE, timeout,
                 lambda: stuck(g, n))
    except AssertionError as e:
        g.broken = str(e).splitlines()[0]
        raise


def stuck(g, n: int) -> str:
    """What the graph was doing when the base did not drive: the newest state and base command seen here, each
    service's newest diag (what it rejected, its last error, the sim's guard), who is alive, the log's tail."""
    s, b = g.state.last(), g.base.last()
    lines = [f"the base to drive: {len(g.state) - n} states since; newest state "
             + (f"t={s.stamp_ns / 1e9:.3f} s planar {planar(s):.3f} m/s" if s else "none")
             + "; newest cmd/base " + (f"t={b.stamp_ns / 1e9:.3f} s v={list(b.v)}" if b else "none")
             + f"; alive at the launcher {sorted(g.launcher.alive)}; after {g.fault}"]
    newest: dict[str, Diag] = {}
    for d in g.diags.snapshot():
        newest[d.service] = d
    for name, d in sorted(newest.items()):
        c = {k: v for k, v in d.counters.items() if v and (k in ("ticks", "sim_time_s", "tipping", "tip_stops",
             "stalls", "missed_ticks", "estop") or any(w in k for w in ("stale", "ahead", "reject", "clock")))}
        ages = {k: round(v) for k, v in d.ages_ms.items() if v >= 0 and not k.startswith(("@", "params", "diag"))}
        lines.append(f"  diag {name} (t_pub {d.t_pub_ns / 1e9:.1f} s): ages_ms {ages} rejected "
                     f"{ {k: v for k, v in d.rejected.items() if v} } counters {c} last_error {d.last_error!r}")
    return "\n".join(lines) + "\n--- log tail ---\n" + g.logs()[-4000:]


def rec_diag(g) -> Diag | None:
    """The recorder's newest diag seen here."""
    return next((d for d in reversed(g.diags.snapshot()) if d.service == RECORDER), None)


def rec_count(g, name: str) -> float:
    """A counter of the recorder's newest diag seen here (0 before its first)."""
    d = rec_diag(g)
    return d.counters.get(name, 0) if d is not None else 0


def first_at_rest(states: list[JointState], t0: int, f) -> int | None:
    """Sim time [ns] from t0 to the first state after t0 at rest by `f` that stays at rest to the end of `states`
    (None: never)."""
    k = None
    for s in states:
        if s.stamp_ns < t0:
            continue
        if f(s):
            k = s.stamp_ns if k is None else k
        else:
            k = None
    return None if k is None else k - t0


def state_seqs(path, last: bool) -> tuple[int, int]:
    """The last (or first) `state/joints` (seq, stamp_ns) in an MCAP file (one still being written: read to its end)."""
    from mcap.reader import NonSeekingReader

    seq = (-1, -1)
    with open(path, "rb") as f:
        try:
            for _, ch, m in NonSeekingReader(f).iter_messages(log_time_order=False):
                if ch.topic.endswith("/state/joints"):
                    j = json.loads(m.data)
                    seq = (j["seq"], j["stamp_ns"])
                    if not last:
                        break
        except Exception:  # noqa: BLE001 - the end of a file still being written
            pass
    return seq


def recorder_loss(d, t_fault: int) -> tuple[int, float, float]:
    """`state/joints` messages in neither the killed recorder's file (recovered) nor its successor's; the sim time
    [s] from the last one recovered to the fault (the chunk lost with the process), and from the fault to the first
    one the restarted recorder wrote (its restart)."""
    from locoman.recorder.recover import recover

    r = recover(d / "rec.mcap", d / "rec.recovered.mcap")
    assert not r.complete_input, "the killed recorder's file had no footer"
    (s0, k0), (s1, k1) = state_seqs(r.path, last=True), state_seqs(d / "rec-1.mcap", last=False)
    return s1 - s0 - 1, (t_fault - k0) / 1e9, (k1 - t_fault) / 1e9


def seq_reset(items: list) -> int:
    """The index of the first item (in arrival order) whose seq went back: a restarted publisher's first one seen
    here (len(items): none)."""
    return next((i for i in range(1, len(items)) if items[i].seq < items[i - 1].seq), len(items))


def new_output(out, n_out: int) -> list | None:
    """A service's output as seen here from its old process's last message (index n_out - 1) on, once it holds the
    restarted process's first (its seq back from the one before); else None."""
    o = out.snapshot()[max(n_out - 1, 0):]
    return o if seq_reset(o) < len(o) else None


def old_clock(items: list) -> list:
    """The items (stamped, in arrival order) up to the first one stamped back from the one before: a restarted
    sim's clock starting over."""
    return items[:next((i for i in range(1, len(items)) if items[i].stamp_ns < items[i - 1].stamp_ns), len(items))]


def drive_stop(cmds: list, t_fault: int, t_back: int, moving_cmd, ttl_ns: int) -> int | None:
    """Sim time [ns] from the fault until the drives are commanded still: the first still command after the last
    moving one, or that one's expiry in the sim (its TTL, cmd_timeout_s), whichever is first; None if a moving
    command was sent in the last TTL before the recovery (still driving)."""
    cmds = sorted((c for c in cmds if c.stamp_ns < t_back), key=lambda c: c.stamp_ns)
    last = max((c.stamp_ns for c in cmds if moving_cmd(c)), default=None)
    if last is None:
        return 0
    still = min((c.stamp_ns for c in cmds if c.stamp_ns > last), default=last + ttl_ns)
    t = min(still, last + ttl_ns)
    return None if t >= t_back else max(t - t_fault, 0)


# (On the per-arm design, SIGKILL and SIGSTOP of arm_left, the pushed arm, were left out: its arm's stop was not
# measured reliably. One arm controller now drives both arms; not rerun since.)
FAULTS = [(n, s) for n in SERVICES for s in ("SIGKILL", "SIGSTOP")]


@pytest.mark.parametrize(("service", "sig"), FAULTS)
def test_fault(driven, service, sig):
    g = driven
    moving(g)
    for c in (g.state, g.base, *g.arms.values()):
        c.clear()
    wait_for(lambda: len(g.state) > 10 and len(g.base) > 10, 30, "fresh states and commands")
    gaps0, recorded0 = rec_count(g, "gaps"), rec_count(g, "recorded")
    old = g.proc(service)
    t_seen = g.state.last().stamp_ns  # (the observer's newest: the fault is at or after it)
    n_ups, n_downs = len(g.ups), len(g.downs)
    out = g.outs.get(service)  # the service's first output
    n_out = len(out) if out is not None else 0
    t_kill = time.monotonic_ns()  # (the clock of t_pub_ns, and so of a command's origin_ns)
    old.send_signal(getattr(signal, sig))
    # the fault in the sim's own time (`sim_time_at`; a stopped sim: the observer's newest). The observer's newest
    # may lag the graph: on a loaded host (three busy loops beside the test) the base's stop after SIGSTOP base read
    # 332 ms from it, against the 300 ms bound
    t_fault = sim_time_at(g.state, t_kill) if service != "sim" else t_seen
    if sig == "SIGKILL":
        wait_for(lambda: g.proc(service) is not old and service in g.launcher.alive, 90,
                 f"the launcher to restart {service}")
        if service != "sim":  # (the launcher may see the new token before this session's liveliness subscriber)
            wait_for(lambda: any(n == service for n, _ in g.ups[n_ups:]), 30, f"{service}'s new token here")
        # the recovery starts when the restarted service's token appears (sim time; the sim's own: its new clock)
        t_back = next(t for n, t in g.ups[n_ups:] if n == service) if service != "sim" else t_fault
        if out is not None:  # or at its first message, if sooner (its token is its last declaration): seq from 0
            o = wait_for(lambda: new_output(out, n_out), 30, f"{service}'s new process's first output here")
            # the new process's first message seen here; its seq 0 was seq periods before it (this observer, at
            # normal priority, may link to the restarted process a few ticks after the controllers, at SCHED_FIFO,
            # do: seen, the base resumed 7 vtr ticks before this saw vtr's seq 7)
            i = seq_reset(o)
            per = g.graph.dt_ns * (g.graph.operator_every if service == "ingest" else 1)
            t_back = min(t_back, o[i].stamp_ns - o[i].seq * per)
    else:  # stopped for STOP_S of sim time, or (the sim stopped: no sim time) until it was silent here long enough
        stop_ns = int(STOP_S * 1e9)
        if service == "sim":
            # held until no state has come here for the longest stall every link is to ride through (the sim silent
            # since its last state in flight; a sim still publishing never ends the wait). (Before the graph's
            # sessions sent 10 keep-alives per lease, Zenoh's 4: this stop, 1.6 s, lost the launcher's link to the
            # restarted sim for good in 3 of 3 runs, and a CI run's observer got nothing of the sim again, the graph
            # going on: a link that carries only keep-alives towards the sim, as the launcher's and this observer's
            # do, last heard one up to an interval, 0.5 s, before the stop. And the stop, then held until a diag
            # said STOP_S had passed, lasted longer on a busy host)
            hold_ns = int(lease_less_s(g.graph.zenoh, 2) * 1e9)
            wait_for(lambda: time.monotonic_ns() - max(g.state.t_last, t_kill) >= hold_ns, hold_ns / 1e9 + 10,
                     f"no state from the sim here for {hold_ns / 1e9:.1f} s", poll=0.005)
        else:
            wait_for(lambda: g.state.last().stamp_ns >= t_fault + stop_ns, STOP_S + 30,
                     f"{STOP_S} s of sim time with {service} stopped")
        t_back = g.state.last().stamp_ns
    # what arrived while the service was down: after a SIGCONT it first sends what it made of the samples it held
    # when it stopped (stamped back then; the sim expires them on arrival: cmd_timeout_s of sim time)
    n_down = (len(g.base), {a: len(c) for a, c in g.arms.items()})
    w_back, n_back = time.monotonic(), len(g.base)
    states_down = [s for s in g.state.snapshot() if t_fault <= s.stamp_ns <= t_back]
    if sig == "SIGSTOP":
        old.send_signal(signal.SIGCONT)
    stopped_s = (time.monotonic_ns() - t_kill) / 1e9
    wall = f", stopped {stopped_s:.2f} s of wall time" if sig == "SIGSTOP" else ""
    g.fault = f"{sig} {service}: {len(states_down)} states in {(t_back - t_fault) / 1e9:.2f} s of sim while down{wall}"
    print("\n" + g.fault)
    moving(g)
    w_recovered = time.monotonic() - w_back
    # a stop under the lease less one keep-alive interval (every row's but on a host so busy that 1.0 s of sim time took
    # longer; the sim's always): the links ride through it (no token went, here or at the launcher)
    if sig == "SIGSTOP" and stopped_s < lease_less_s(g.graph.zenoh, 1):
        went = [n for n in g.downs[n_downs:] if n == service]
        assert not went and service in g.launcher.alive, f"{g.fault}: its token went here ({len(went)} times) " \
            f"or at the launcher ({sorted(g.launcher.alive)})"
    B, A = g.base.snapshot(), {a: c.snapshot() for a, c in g.arms.items()}
    if service != "sim":  # (the restarted sim's new clock: the rest is after the fault by index, not by stamp)
        n_back = next((i for i, b in enumerate(B) if b.stamp_ns > t_back), len(B))
    gaps = rec_count(g, "gaps") - (gaps0 if service != "recorder" else 0)  # (a new recorder counts from 0)
    bound_ns, ttl = int(g.bound_s * 1e9), int(g.graph.sim.cmd_timeout_s * 1e9)
    Bd, Ad = (B[:n_down[0]], {a: A[a][:n] for a, n in n_down[1].items()}) if sig == "SIGSTOP" else (B, A)
    # a killed base's or arm's own commands: the old process's only (by its seq, which the new one starts over), not
    # by time: this observer may see the new one's first commands late
    if sig == "SIGKILL" and service == "base":
        Bd = Bd[:seq_reset(Bd)]
    if sig == "SIGKILL" and service == "arm":
        Ad = {a: c[:seq_reset(c)] for a, c in Ad.items()}
    # a killed ingest's successor's input: the commands that derive from it (by origin_ns, the t_pub_ns of the
    # operator message) are its, on fresh input, whenever this observer saw its first message
    if sig == "SIGKILL" and service == "ingest":
        Bd = [b for b in Bd if b.origin_ns < t_kill]
        Ad = {a: [c for c in x if c.origin_ns < t_kill] for a, x in Ad.items()}
    base_cmd = drive_stop(Bd, t_fault, t_back, lambda b: any(b.v), ttl)
    arm_cmd = [drive_stop(Ad[a], t_fault, t_back, lambda c: any(c.qd_ref), ttl) for a in HOLDS.get(service, ())]
    arm_cmd = None if None in arm_cmd else max(arm_cmd, default=None)
    base_rest = first_at_rest(states_down, t_fault, lambda s: planar(s) < V_EPS)
    arms_rest = first_at_rest(states_down, t_fault, lambda s: arm_speed(s) < QD_EPS)
    if service == "router":
        did = "kept driving (the peers talk directly: the router only introduced them)"
    elif service == "recorder":
        did = "kept driving (the recorder is no part of the loop)"
        if sig == "SIGKILL":
            lost, chunk_s, restart_s = recorder_loss(g.dir, t_fault)
            did += (f"; state/joints in neither the recovered file nor the new one: {lost} ({lost / RATE_HZ:.2f} s: "
                    f"{chunk_s:.2f} s before the kill, {restart_s:.2f} s restarting)")
    elif service == "sim":
        did = "the robot frozen (SIGSTOP) / restarted at rest (SIGKILL); no command on stale state"
    elif base_cmd is None:
        did = "base kept driving"
    elif service == "base" and (arm_cmd is None or arm_cmd > bound_ns):
        did = "base stopped (the sim's command expiry); the arms follow fresh operator input"
    else:
        did = "base stopped, arms held"
    ms = lambda x: f"{x / 1e6:8.0f}" if x is not None else f"{'-':>8}"  # noqa: E731
    ROWS.append(f"{sig + ' ' + service:<17} {ms(base_cmd)} {ms(arm_cmd)} {ms(base_rest)} {ms(arms_rest)} "
                f"{w_recovered:>9.1f} {gaps:>8.0f}  {did}")
    print("\n" + ROWS[-1], f"(fault at sim {t_fault / 1e9:.3f} s, down {(t_back - t_fault) / 1e9:.2f} s of sim)")
    if service == "sim":
        # no new state: the controllers tick on state, so no command is stamped after the last state before the
        # fault. Only the old clock's (a restarted sim's clock starts over, and its stamps pass t_fault in time),
        # and with a few ticks of slack: a killed sim's links close with its last states in flight, so this
        # observer may miss one that reached the controllers
        last_state = max(s.stamp_ns for s in old_clock(g.state.snapshot()) if s.stamp_ns >= t_fault)
        slack = STATE_SLACK_TICKS * g.graph.dt_ns
        stale = [b for b in old_clock(B) if b.stamp_ns > last_state + slack and any(b.v)]
        assert not stale, f"base commands of motion on stale state: {stale[:2]}"
    elif service == "router":
        assert base_cmd is None, f"{sig} router: the base was commanded still ({base_cmd} ns after the fault)"
    elif service != "recorder":
        assert base_cmd is not None and base_cmd <= bound_ns, f"{sig} {service}: base commanded still after " \
            f"{base_cmd} ns (bound {bound_ns})"
        if t_back - t_fault > REST_NS:  # (a service restarted sooner: the pelvis may still be settling)
            assert base_rest is not None, f"{sig} {service}: the base did not come to rest while {service} was down"
        if service != "base":
            assert arm_cmd is not None and arm_cmd <= bound_ns, f"{sig} {service}: arms still after {arm_cmd} ns"
        if service in ("vtr", "ingest") and t_back - t_fault > REST_NS:
            assert arms_rest is not None, f"{sig} {service}: the arms did not come to rest while {service} was down"
    if service != "recorder":  # (the recorder's diag lags: a loss over one fault may show in the next row)
        # 0 on an idle host (every row of the README's table); a host loaded beside the test (three busy loops) made
        # the recorder lose 1 state/scene over SIGKILL ingest once in 4 runs. A fault that cost the recording
        # (the recorder held up by it) loses hundreds: asserted under LOSS_MAX of what it recorded over the row
        n_rec = rec_count(g, "recorded") - recorded0
        assert gaps <= LOSS_MAX * n_rec, f"the recorder lost {gaps:.0f} messages over {sig} {service} (of " \
            f"{n_rec:.0f} recorded): { {k: v for k, v in rec_diag(g).counters.items() if k.startswith('gaps/')} }"
    elif sig == "SIGKILL":
        assert chunk_s <= g.graph.recorder.flush_s + MARGIN_S, f"recover lost {chunk_s:.2f} s before the kill"
    else:
        assert gaps == 0, f"a stopped recorder lost {gaps} messages"
    # recovery: the base ramps in from rest, within a_max per second of sim time
    a_max = np.asarray(g.graph.base.a_max[:2])
    after = B[max(n_back - 1, 0):]  # (the one before: where the ramp stood)
    prev_v, prev_k = np.asarray(after[0].v[:2]), after[0].stamp_ns
    for b in after[1:]:
        dt = (b.stamp_ns - prev_k) * 1e-9
        if dt > ttl / 1e9 or dt <= 0:  # a gap the sim stopped the base in, or a new sim clock: from rest
            prev_v, dt = np.zeros(2), ttl / 1e9
        dv = np.abs(np.asarray(b.v[:2]) - prev_v)
        assert np.all(dv <= a_max * max(dt, 1 / RATE_HZ) * 1.001 + 1e-9), f"base jump {dv} in {dt:.4f} s at {b}"
        prev_v, prev_k = np.asarray(b.v[:2]), b.stamp_ns
