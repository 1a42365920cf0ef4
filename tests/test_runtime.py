"""The process graph, for real: router, sim, vtr, arms, base and ingest as separate processes over Zenoh
on loopback (free ports, multicast off), the real MuJoCo model. Lockstep where timing matters."""

from __future__ import annotations

import json
import math
import random
import signal
import time

import msgspec
import numpy as np
import pytest
from graphs import Graph, wait_for

from locoman.core.model import ARM_JOINTS
from locoman.graph_client import ParamsError
from locoman.schemas.keys import ARMS, params_from_attachment
from locoman.schemas.messages import (
    ArmCmd,
    ArmCommand,
    ArmsCommand,
    ArmStateView,
    BaseCommand,
    Diag,
    EStop,
    JointState,
    ModeState,
    OperatorForce,
)
from locoman.shell.estop import latched

K_NU = [0.02, 0.02, 0.01]


def displacement_file(tmp_path, rows) -> str:
    """A recorded-operator file: rows of (t [s], arm, r [m], control_point)."""
    p = tmp_path / "operator.jsonl"
    p.write_text("\n".join(json.dumps({"t": t, "arm": a, "r": r, "control_point": cp}) for t, a, r, cp in rows))
    return str(p)


def by_stamp(msgs):
    return {m.stamp_ns: m for m in msgs}


def run_to_end(g: Graph, timeout: float = 240) -> None:
    wait_for(lambda: g.proc("sim").poll() is not None, timeout, "the sim to finish its duration")


# ---- pushing the left hand forward (lockstep) ------------------------------------------------------------
@pytest.fixture(scope="module")
def pushed(tmp_path_factory):
    """Push the left hand forward (r = 0.15 m along world x) for 3 s of sim time, lockstep."""
    f = displacement_file(tmp_path_factory.mktemp("push"), [(0.0, "left", [0.15, 0.0, 0.0], "ee")])
    ov = {"clock": "lockstep", "rate_hz": 1000.0, "ingest": {"source": "file", "file": f, "loop": False},
          "sim": {"duration_s": 3.0}, "base": {"K_nu": K_NU}}  # (1 kHz: the tick counts below)
    with Graph(ov, paused=True) as g:
        c = {s: g.collect(s, tp) for s, tp in [("vtr/left", ArmStateView), ("cmd/base", BaseCommand),
                                                ("cmd/arm/left", ArmCommand), ("operator/left/force", OperatorForce)]}
        g.go()
        run_to_end(g)
        yield g.graph, {s: col.snapshot() for s, col in c.items()}


def test_base_still_while_vtr_high_then_rises_smoothly(pushed):
    graph, d = pushed
    vtr, base = by_stamp(d["vtr/left"]), by_stamp(d["cmd/base"])
    th = graph.vtr.thresholds["left"]
    hi = th.d[0] + th.delta[0]
    stamps = sorted(set(vtr) & set(base))
    assert len(stamps) > 2000
    above = [k for k in stamps if vtr[k].beta[0] >= hi]
    below = [k for k in stamps if vtr[k].beta[0] < hi - 0.005]
    assert above and below, "the push must take beta_x from above d + Delta to below it"
    # while beta_x >= d + Delta, w_x = 1 and the base does not move along x
    assert all(vtr[k].w[0] == 1.0 for k in above)
    assert all(base[k].v[0] == 0.0 for k in above)
    # below it, the base moves forward
    assert max(base[k].v[0] for k in below) > 0.03
    # smoothly: no step larger than the acceleration limit allows, and no sign reversal
    vx = np.array([base[k].v[0] for k in stamps])
    assert np.max(np.abs(np.diff(vx))) <= graph.base.a_max[0] * graph.dt + 1e-12
    assert vx.min() >= 0.0


def test_hand_moves_forward_before_the_base_takes_over(pushed):
    _, d = pushed
    vtr, base = by_stamp(d["vtr/left"]), by_stamp(d["cmd/base"])
    first_base = min(k for k, b in base.items() if b.v[0] > 0)
    early = sorted(k for k in vtr if k < first_base)
    assert vtr[early[-1]].p_ee[0] - vtr[early[0]].p_ee[0] > 0.1, "the hand moves forward [m] before the base"


def test_force_split_is_exact_per_axis(pushed):
    """Eq. 10-11: W f + nu / K_nu = f, per axis, in the published commands."""
    _, d = pushed
    arm, base = by_stamp(d["cmd/arm/left"]), by_stamp(d["cmd/base"])
    n = 0
    for k in sorted(set(arm) & set(base)):
        a, b = arm[k], base[k]
        if a.input != "force":
            continue
        nu = np.asarray(b.nu_arm["left"])
        np.testing.assert_allclose(np.asarray(a.f_arm) + nu / np.asarray(K_NU), a.f_in, rtol=0, atol=1e-9)
        np.testing.assert_allclose(a.f_arm, np.asarray(a.w) * np.asarray(a.f_in), rtol=0, atol=1e-12)
        n += 1
    assert n > 2000


def test_the_operator_runs_at_its_rate_and_the_controllers_hold_its_input(pushed):
    """ingest.rate_hz (100 Hz in the default graph, a tracker's rate): operator messages on every 10th tick
    only; every tick's arm command uses the newest operator tick's force (held in between)."""
    graph, d = pushed
    assert graph.operator_every == round(graph.rate_hz / graph.ingest.rate_hz) > 1
    period = graph.operator_every * graph.dt_ns
    F = d["operator/left/force"]
    stamps = np.array([m.stamp_ns for m in F])
    assert (stamps % period == 0).all() and (np.diff(stamps) == period).all()
    force = by_stamp(F)
    n = 0
    for a in d["cmd/arm/left"]:
        if a.input == "force":
            assert a.f_in == force[graph.operator_tick_ns(a.stamp_ns)].f
            n += 1
    assert n > 2000


def test_every_tick_has_commands_in_lockstep(pushed):
    _, d = pushed
    stamps = sorted(m.stamp_ns for m in d["cmd/arm/left"])
    steps = np.diff(stamps)
    assert (steps == steps[0]).all(), "lockstep: one arm command per tick, none missing"


# ---- lateral threshold zero: the base never moves sideways (Sec. IV-B) -----------------------------------
def test_zero_lateral_threshold_keeps_the_base_from_moving_sideways(tmp_path):
    f = displacement_file(tmp_path, [(0.0, "left", [0.12, 0.15, 0.0], "ee")])
    thr = {"d": [0.16, 0.0, 0.16], "delta": [0.04, 0.0, 0.04]}
    ov = {"clock": "lockstep", "rate_hz": 1000.0, "ingest": {"source": "file", "file": f, "loop": False},
          "sim": {"duration_s": 2.5}, "vtr": {"thresholds": {"left": thr, "right": thr}}}
    with Graph(ov, paused=True) as g:
        base, vtr = g.collect("cmd/base", BaseCommand), g.collect("vtr/left", ArmStateView)
        state = g.collect("state/joints", JointState)
        g.go()
        run_to_end(g)
        B, V, S = base.snapshot(), vtr.snapshot(), state.snapshot()
    assert len(B) > 1500
    assert all(b.nu[1] == 0.0 for b in B), "no lateral base velocity (torso_2 y) with d_y = Delta_y = 0"
    # in the pelvis frame only the torso's servo error in yaw (a few mrad under the arm's reaction) mixes x into y
    assert max(abs(b.v[1]) for b in B) < 0.01 * max(abs(b.v[0]) for b in B)
    assert max(abs(s.pelvis_pos[1]) for s in S) < 1e-3, "the pelvis did not move sideways [m]"
    assert all(v.w[1] == 1.0 for v in V)
    assert V[-1].p_ee[1] - V[0].p_ee[1] > 0.05, "the hand itself moved sideways [m]"
    assert max(b.v[0] for b in B) > 0.0, "x still hands over to the base"


# ---- the operator source dies: the base stops ----------------------------------------------------------
def test_killed_operator_stops_the_base_within_150ms(tmp_path):
    f = displacement_file(tmp_path, [(0.0, "left", [0.15, 0.0, 0.0], "ee")])
    ov = {"clock": "lockstep", "ingest": {"source": "file", "file": f, "loop": False},
          "sim": {"duration_s": 6.0}, "launch": {"ingest": {"restart": "never"}}}
    with Graph(ov) as g:
        base, force = g.collect("cmd/base", BaseCommand), g.collect("operator/left/force", OperatorForce)
        wait_for(lambda: (b := base.last()) is not None and b.v[0] > 0.03, 200, "the base to move forward")
        g.proc("ingest").send_signal(signal.SIGKILL)
        last_force = max(m.stamp_ns for m in force.snapshot())
        wait_for(lambda: any(b.stamp_ns > last_force and b.v == [0.0, 0.0, 0.0] for b in base.snapshot()), 60,
                 "the base to stop")
        stop = min(b.stamp_ns for b in base.snapshot() if b.stamp_ns > last_force and b.v == [0.0, 0.0, 0.0])
        after = [b for b in base.snapshot() if b.stamp_ns >= stop]
    assert (stop - last_force) / 1e6 <= 150.0, f"stopped {(stop - last_force) / 1e6:.0f} ms of sim time after"
    assert all(b.v == [0.0, 0.0, 0.0] for b in after), "and stays stopped"


# ---- e-stop ----------------------------------------------------------------------------------------------
def test_estop_zeroes_every_command_until_cleared(tmp_path):
    f = displacement_file(tmp_path, [(0.0, "left", [0.15, 0.0, 0.0], "ee")])
    ov = {"clock": "lockstep", "ingest": {"source": "file", "file": f, "loop": False}, "sim": {"duration_s": 8.0}}
    with Graph(ov) as g:
        base, arm = g.collect("cmd/base", BaseCommand), g.collect("cmd/arm/left", ArmCommand)
        state = g.collect("state/joints", JointState)
        wait_for(lambda: (b := base.last()) is not None and b.v[0] > 0.02, 200, "the base to move")
        k_engage = state.last().stamp_ns
        g.put("estop", EStop(engaged=True, source="test", reason="test"))
        # Each controller answers `estop` queries with its latch (shell/estop.py): once both say engaged, every
        # command that reaches this session after their answer was made after the latch (one link per controller,
        # its commands at a higher priority than the reply, so none made before it comes after it)
        wait_for(lambda: {"base", "arm"} <= latched(g.session, g.keys), 60, "base and arm answering the e-stop engaged")
        n_b, n_a = len(base), len(arm)
        wait_for(lambda: (b := base.last()) is not None and b.estop and b.stamp_ns > k_engage + 50_000_000, 60,
                 "50 ms of e-stopped commands")
        k_clear = state.last().stamp_ns
        m_b, m_a = len(base), len(arm)  # (what came before the clear was sent)
        g.put("estop", EStop(engaged=False, source="test"))
        wait_for(lambda: (a := arm.last()) is not None and not a.estop and a.stamp_ns > k_clear + 200_000_000, 60,
                 "commands after clearing")
        B, A = base.snapshot(), arm.snapshot()
    # each controller gets the e-stop on its own link, so each stream has its own first e-stopped tick; how many
    # ticks after the put depends on how fast lockstep runs against the put's delivery (printed, not asserted)
    assert B[n_b:m_b] and all(b.estop for b in B[n_b:m_b]), "a base command after the base said latched"
    assert A[n_a:m_a] and all(a.estop for a in A[n_a:m_a]), "an arm command after the arm said latched"
    first_b = min(b.stamp_ns for b in B if b.estop)
    first_a = min(a.stamp_ns for a in A if a.estop)
    print(f"\ne-stop put at tick {k_engage / 1e6:.0f} ms: first e-stopped cmd/base {(first_b - k_engage) / 1e6:.0f} ms "
          f"later, cmd/arm {(first_a - k_engage) / 1e6:.0f} ms (lockstep: sim time)")
    cleared_b = min(b.stamp_ns for b in B if b.stamp_ns > first_b and not b.estop)
    cleared = min(a.stamp_ns for a in A if a.stamp_ns > first_a and not a.estop)
    for b in B:
        if first_b <= b.stamp_ns < cleared_b:
            assert b.estop and b.v == [0.0, 0.0, 0.0], "base command zero while e-stopped"
    for a in A:
        if first_a <= a.stamp_ns < cleared:
            assert a.estop and a.qd_ref == [0.0] * len(a.qd_ref), "arm holds (zero velocity) while e-stopped"
    held = [a.q_ref for a in A if first_a <= a.stamp_ns < cleared]
    assert all(q == held[0] for q in held), "the arm reference does not move while e-stopped"
    assert any(np.abs(a.qd_ref).max() > 0 for a in A if a.stamp_ns > cleared), "motion resumes after clearing"


# ---- malformed input everywhere --------------------------------------------------------------------------
INPUT_KEYS = ["operator/left/force", "operator/right/force", "operator/left/velocity", "operator/object/velocity",
              "operator/left/raw", "vtr", "cmd/arm", "cmd/base",
              "state/joints", "state/scene", "estop"]


def bad_payloads(rng: random.Random) -> list[bytes]:
    force = {"stamp_ns": 1, "seq": 0, "arm": "left", "f": [1.0, 2.0, 3.0]}
    return [
        bytes(rng.getrandbits(8) for _ in range(64)),  # random bytes
        b"{}",  # wrong schema: nothing
        b"[1, 2, 3]",
        json.dumps({**force, "f": [1.0, 2.0]}).encode(),  # wrong length
        json.dumps({**force, "f": [1e9, 0.0, 0.0]}).encode(),  # huge
        json.dumps(force).replace("1.0", "NaN").encode(),  # NaN (not JSON)
        json.dumps(force).replace("1.0", "1e999").encode(),  # inf
        json.dumps({**force, "extra": 1}).encode(),  # unknown field
        json.dumps({"stamp_ns": 1, "seq": 0, "arm": "left", "names": ["j_arm1_1"] * 6, "q_ref": [50.0] * 6,
                    "qd_ref": [0.0] * 6}).encode(),  # a command of the per-arm contract before (unknown fields)
        json.dumps({"stamp_ns": 1, "seq": 0, "arms": {a: {"q_ref": [50.0] * 6, "qd_ref": [0.0] * 6}
                                                      for a in ("left", "right")}}).encode(),  # outside the limits
        json.dumps({"stamp_ns": 1, "seq": 0, "arms": {"left": {"q_ref": [0.0] * 3, "qd_ref": [0.0] * 3}}}).encode(),
        # ^ one arm only, with the wrong number of joints
        json.dumps({"engaged": "yes"}).encode(),
    ]


def test_malformed_input_is_rejected_counted_and_moves_nothing():
    ov = {"ingest": {"source": "none"}}
    with Graph(ov) as g:
        state, diag = g.collect("state/joints", JointState), g.collect("diag/*", Diag)
        wait_for(lambda: state.last() is not None and state.last().stamp_ns > 1_000_000_000, 60, "1 s of sim")
        before = state.last()
        rng = random.Random(1)
        for _ in range(3):
            for key in INPUT_KEYS:
                for p in bad_payloads(rng):
                    g.put(key, p)
        names = ["sim", "vtr", "arm", "base", "ingest"]

        def rejected():
            last = {}
            for d in diag.snapshot():
                last[d.service] = d
            return all(n in last and sum(last[n].rejected.values()) >= 10 for n in names) and last

        last = wait_for(rejected, 30, "every service to count rejects")
        t_after = state.last().stamp_ns
        wait_for(lambda: state.last().stamp_ns > t_after + 500_000_000, 30, "0.5 s more of sim")
        after = state.last()
        for n in names:
            assert g.proc(n).poll() is None, f"{n} must survive malformed input"
            assert last[n].counters.get("handler_errors", 0) == 0
    assert np.linalg.norm(np.subtract(after.pelvis_pos, before.pelvis_pos)) < 1e-3, "the base did not move"
    q0, q1 = dict(zip(before.names, before.q, strict=True)), dict(zip(after.names, after.q, strict=True))
    arm = [n for n in q0 if n.startswith("j_arm")]
    assert max(abs(q1[n] - q0[n]) for n in arm) < 2e-3, "the arms did not move"
    assert not after.applied_base_seq < -1


def test_commands_stamped_ahead_of_the_sim_clock_are_rejected_and_move_nothing():
    """A command is computed from a state the sim published, so a stamp ahead of the sim clock (a recording
    replayed onto the live graph) is rejected and counted: applied, it would never expire (TTL counts from
    the stamp) and drive the base until the next command. The same command stamped now moves the base."""
    no_controllers = {n: {"enabled": False} for n in ("arm", "base", "vtr")}
    with Graph({"ingest": {"source": "none"}, "launch": no_controllers}) as g:
        state, diag = g.collect("state/joints", JointState), g.collect("diag/sim", Diag)
        wait_for(lambda: state.last() is not None and state.last().stamp_ns > 500_000_000, 60, "0.5 s of sim")
        before = state.last()
        ahead = before.stamp_ns + 3600 * 10**9
        g.put("cmd/base", BaseCommand(stamp_ns=ahead, seq=1, v=[0.3, 0.0, 0.0]))
        q = dict(zip(before.names, before.q, strict=True))
        # a valid command but for its stamp: the arms' posture, moving
        arms = {a: ArmCmd(q_ref=[q[n] for n in ARM_JOINTS[a]], qd_ref=[0.5] * len(ARM_JOINTS[a])) for a in ARMS}
        g.put("cmd/arm", ArmsCommand(stamp_ns=ahead, seq=1, arms=arms))
        last = wait_for(lambda: (d := diag.last()) is not None and d.rejected.get("cmd/base", 0) >= 1
                        and d.rejected.get("cmd/arm", 0) >= 1 and d, 30, "the sim to count both")
        assert "ahead of the sim clock" in last.last_error
        # stale: stamped 0.3 s back (beyond the 0.1 s TTL), an arm command to another posture
        stale = state.last().stamp_ns - 300_000_000
        names = ARM_JOINTS["left"]
        moved = dict(arms, left=ArmCmd(q_ref=[q[n] + 0.3 * (n == names[0]) for n in names], qd_ref=[0.0] * 6))
        g.put("cmd/arm", ArmsCommand(stamp_ns=stale, seq=2, arms=moved))
        last = wait_for(lambda: (d := diag.last()) is not None and d.rejected.get("cmd/arm", 0) >= 2 and d,
                        30, "the sim to count the stale command")
        assert "older than the command TTL" in last.last_error
        t_after = state.last().stamp_ns
        wait_for(lambda: state.last().stamp_ns > t_after + 500_000_000, 30, "0.5 s more of sim")
        moved = np.linalg.norm(np.subtract(state.last().pelvis_pos, before.pelvis_pos))
        assert moved < 1e-3, f"the base moved {moved:.4f} m on a command stamped ahead"
        q1 = dict(zip(state.last().names, state.last().q, strict=True))
        assert abs(q1[names[0]] - q[names[0]]) < 2e-3, "the arm did not take the stale command"
        # the control: the same twist stamped with the sim's clock drives the base (for the TTL, 0.1 s, ramping in
        # within the drives' acceleration limit: sent again, stamped with the newest state, until it has moved)
        now = state.last()

        def drive() -> bool:
            g.put("cmd/base", BaseCommand(stamp_ns=state.last().stamp_ns, seq=2, v=[0.3, 0.0, 0.0]))
            return np.linalg.norm(np.subtract(state.last().pelvis_pos, now.pelvis_pos)) > 5e-3

        wait_for(drive, 30, "the base to move on a command stamped now", poll=0.02)


# ---- params -----------------------------------------------------------------------------------------------
def test_params_change_of_thresholds_takes_effect_and_is_echoed():
    with Graph({"ingest": {"source": "none"}}) as g:
        vtr = g.collect("vtr/left", ArmStateView)
        wait_for(vtr.last, 30, "vtr messages")
        cur = g.params("vtr")
        assert cur["thresholds"]["left"]["d"] == [0.16, 0.16, 0.16]
        new = {"thresholds": {"left": {"d": [0.3, 0.2, 0.1], "delta": [0.1, 0.05, 0.0]}}}
        applied = g.params("vtr", new)
        assert applied["thresholds"]["left"]["d"] == [0.3, 0.2, 0.1]
        assert applied["thresholds"]["right"]["d"] == [0.16, 0.16, 0.16], "a partial change keeps the rest"
        t0 = time.monotonic()
        wait_for(lambda: vtr.last().d == [0.3, 0.2, 0.1] and vtr.last().delta == [0.1, 0.05, 0.0], 1.0,
                 "the new thresholds in vtr/left")
        assert time.monotonic() - t0 < 1.0
        # beta_x ~0.24 at home < d_x + delta_x = 0.4: the weight follows the new thresholds
        assert vtr.last().w[0] < 1.0
        with pytest.raises(ParamsError, match="delta"):
            g.params("vtr", {"thresholds": {"left": {"d": [0.1, 0.1, 0.1], "delta": [0.2, 0.0, 0.0]}}})
        with pytest.raises(ParamsError, match="unknown field"):
            g.params("vtr", {"bogus": 1})
        assert g.params("vtr")["thresholds"]["left"]["d"] == [0.3, 0.2, 0.1], "a rejected change changes nothing"


def test_a_params_change_from_a_tick_takes_effect_exactly_on_that_tick_in_lockstep():
    """A change put with `params_from_attachment(T)` (a scenario phase's vtr params, sent by ingest at tick T - dt):
    every vtr message before tick T has the old thresholds, every one from T the new ones. (Taken at once, a
    phase's change landed on vtr's tick k or k + 1 by the machine's timing, and a lockstep run of box transport
    did not repeat itself.)"""
    with Graph({"clock": "lockstep", "ingest": {"source": "none"}}) as g:
        vtr = g.collect("vtr/left", ArmStateView)
        wait_for(lambda: len(vtr) > 10, 30, "vtr messages")
        old_d = vtr.last().d
        t_from = vtr.last().stamp_ns + 300_000_000  # 0.3 s of sim time on
        new = {"thresholds": {"left": {"d": [0.3, 0.2, 0.1], "delta": [0.1, 0.05, 0.0]}}}
        g.session.put(g.keys.params("vtr"), msgspec.json.encode(new), attachment=params_from_attachment(t_from))
        wait_for(lambda: vtr.last().stamp_ns > t_from + 100_000_000, 60, "vtr beyond the tick of the change")
        ms = vtr.snapshot()
    before = [m for m in ms if m.stamp_ns < t_from]
    after = [m for m in ms if m.stamp_ns >= t_from]
    assert before and after and after[0].stamp_ns == t_from
    assert all(m.d == old_d for m in before), "not before its tick"
    assert all(m.d == [0.3, 0.2, 0.1] for m in after), "from its tick on"


# ---- baseline mode -----------------------------------------------------------------------------------------
def test_baseline_mode_counts_switches_and_routes_the_command(tmp_path):
    rows = [(0.0, "left", [0.1, 0.0, 0.0], "ee"), (0.6, "left", [0.1, 0.0, 0.0], "base"),
            (1.2, "left", [0.1, 0.0, 0.0], "ee")]
    f = displacement_file(tmp_path, rows)
    ov = {"clock": "lockstep", "ingest": {"source": "file", "file": f, "loop": False, "mode": "baseline"},
          "sim": {"duration_s": 1.8}}
    with Graph(ov, paused=True) as g:
        mode, base = g.collect("mode", ModeState), g.collect("cmd/base", BaseCommand)
        arm = g.collect("cmd/arm/left", ArmCommand)
        g.go()
        run_to_end(g)
        M, B, A = mode.snapshot(), by_stamp(base.snapshot()), by_stamp(arm.snapshot())
        K_cart = g.graph.base.K_cart
    assert M[-1].mode == "baseline" and M[-1].switches == 2
    for k, a in A.items():
        t = k / 1e9
        if 0.7 < t < 1.15:  # control point on the base: the arm gets nothing, the base K_cart f (Eq. 13)
            assert a.f_arm == [0.0, 0.0, 0.0]
            np.testing.assert_allclose(B[k].nu_arm["left"], np.asarray(K_cart) * np.asarray(a.f_in), atol=1e-12)
        if 0.1 < t < 0.55 or t > 1.3:  # on the hand: the arm gets all of f, the base nothing
            assert a.f_arm == a.f_in
            assert B[k].nu == [0.0, 0.0, 0.0]


def test_launcher_names_a_service_that_never_comes_up():
    g = Graph({"alive_timeout_s": 20.0, "sim": {"scene": "/nonexistent/scene.xml"}})
    with pytest.raises(AssertionError, match="sim"):
        g.__enter__()
    assert "sim" in g.logs()


# ---- view mirrors ------------------------------------------------------------------------------------------
def test_the_fast_streams_have_view_mirrors_at_the_view_rate():
    """Realtime at 1 kHz: @view/state/joints, @view/vtr and @view/cmd/base carry copies of their streams'
    messages (byte for byte, same seq) at most view_rate_hz; a stream without a mirror (cmd/arm) has none."""
    with Graph({"view_rate_hz": 40.0}) as g:
        streams = ("state/joints", "vtr", "cmd/base")
        full = {s: g.collect(s, None) for s in streams}
        view = {s: g.collect(f"@view/{s}", None) for s in streams}
        other = g.collect("@view/cmd/arm/**", None)
        arm = g.collect("cmd/arm", None)
        wait_for(lambda: all(len(v) >= 80 for v in view.values()), 60,
                 lambda: "80 messages on each view mirror, have " + ", ".join(
                     f"{s}: {len(view[s])} mirrored of {len(full[s])}" for s in streams))
    assert len(arm) > 0 and len(other) == 0
    for s in streams:
        v, f = view[s].snapshot(), set(full[s].snapshot())
        by_seq = {msgspec.json.decode(b)["seq"]: b for b in f}
        first = min(by_seq)  # the subscriptions may have matched apart
        mirrored = [(msgspec.json.decode(b)["seq"], b) for b in v]
        mirrored = [(q, b) for q, b in mirrored if q >= first]
        # (a copy whose message this test's subscriber lost, on a loaded host's DROP link, cannot be compared)
        seen = [(q, b) for q, b in mirrored if q in by_seq]
        assert all(by_seq[q] == b for q, b in seen), f"@view/{s}: copies of {s} messages, byte for byte, same seq"
        assert len(seen) >= 0.9 * len(mirrored), f"@view/{s}: {len(seen)} of {len(mirrored)} copies comparable"
        t = [msgspec.json.decode(b)["t_pub_ns"] for b in v]
        span = (t[-1] - t[0]) / 1e9
        rate = (len(t) - 1) / span
        assert rate <= 40.0 * 1.02 + 1.0 / span, f"@view/{s} at {rate:.1f} Hz, above view_rate_hz = 40"
        assert len(f) > 5 * len(v), f"{s} is the fast stream ({len(f)} messages beside {len(v)})"


def test_in_real_time_the_reduced_rate_inputs_get_only_their_copies():
    """Real time, ingest at 100 Hz of a 500 Hz graph: the sim publishes each operator tick's `state/joints` again
    on `@op/state/joints` (byte for byte, the ticks k with k % operator_every == 0, and only those), and ingest
    subscribes to that copy alone, so the other states never reach its process: a Zenoh message costs its
    receiver about the same CPU whether a downsampling rule then drops it or not. Likewise the arm controller puts
    its newest `cmd/arm` at most WATCH_HZ (50 Hz) on `@watch/cmd/arm`, the base's watch of it. Each diag counts
    what its service took as the stream's."""
    with Graph({"rate_hz": 500.0, "ingest": {"rate_hz": 100.0}}) as g:
        every, dt_ns = g.graph.operator_every, g.graph.dt_ns
        assert every == 5
        full, copy = g.collect("state/joints", None), g.collect("@op/state/joints", None)
        cmds, watch = g.collect("cmd/arm", None), g.collect("@watch/cmd/arm", None)
        diags = {s: g.collect(f"diag/{s}", Diag) for s in ("ingest", "base", "sim", "arm")}
        wait_for(lambda: len(copy) >= 200 and len(watch) >= 100, 60,
                 lambda: f"200 copies and 100 watch copies, have {len(copy)} and {len(watch)}")
        n0 = {s: len(d) for s, d in diags.items()}
        wait_for(lambda: all(len(d) >= n0[s] + 2 for s, d in diags.items()), 10, "two diags of each")
        last2 = {s: d.snapshot()[-2:] for s, d in diags.items()}
    f = {msgspec.json.decode(b)["stamp_ns"]: b for b in full.snapshot()}
    c = [msgspec.json.decode(b) for b in copy.snapshot()]
    stamps = [m["stamp_ns"] for m in c]
    assert all(k % (every * dt_ns) == 0 for k in stamps), "only operator ticks"
    ticks = np.diff(stamps) // (every * dt_ns)  # operator ticks from one copy received to the next
    assert np.all(ticks >= 1), "in order"
    # every operator tick: by the sim's own count (below); here, what the real-time graph's DROP links lose on a
    # loaded host aside (a CI run lost one copy of 200)
    assert (ticks - 1).sum() <= 0.02 * len(stamps), f"{(ticks - 1).sum()} of {len(stamps)} copies not received"
    both = [b for b, m in zip(copy.snapshot(), c, strict=True) if m["stamp_ns"] in f]
    assert len(both) > 150 and all(b == f[msgspec.json.decode(b)["stamp_ns"]] for b in both), "byte for byte"
    w = watch.snapshot()
    # (the first and last few aside: the two collectors' subscriptions begin and end apart)
    assert set(w[5:-5]) <= set(cmds.snapshot()), "the watch copies are cmd/arm messages, byte for byte"
    t = [msgspec.json.decode(b)["t_pub_ns"] for b in w]
    rate = (len(t) - 1) / ((t[-1] - t[0]) / 1e9)
    # (the bounds below: at most the copy's rate; at least half of it, a loaded machine's stalls aside)
    assert 25.0 <= rate <= 50.0 * 1.02 + 1.0, f"@watch/cmd/arm at {rate:.1f} Hz"

    def took(svc: str, stream: str) -> float:
        d0, d1 = last2[svc]
        return (d1.received[stream] - d0.received[stream]) / ((d1.t_pub_ns - d0.t_pub_ns) / 1e9)

    assert 50 <= took("ingest", "state/joints") <= 120, took("ingest", "state/joints")
    assert 25 <= took("base", "cmd/arm") <= 52, took("base", "cmd/arm")
    pub = {s: last2[s][1].published for s in ("sim", "arm")}
    # a copy of every operator tick's state, the sim's ticks counted from 0 (a diag may read the two counts between
    # a state's copy and its count)
    assert 0 <= pub["sim"]["@op/state/joints"] - math.ceil(pub["sim"]["state/joints"] / every) <= 1, pub["sim"]
    assert 0 < pub["arm"].get("@watch/cmd/arm", 0) * 5 < pub["arm"]["cmd/arm"], pub["arm"]


# ---- the blocked-arm option (vtr.blocked_arm, issue 15) -------------------------------------------------------
@pytest.mark.parametrize("mode", ["limits", "reach", "stall"])
def test_the_blocked_arm_option_runs_in_lockstep_and_lowers_beta_where_the_push_holds_the_arm(tmp_path, mode):
    """With vtr.blocked_arm on, vtr reads the operator's input and, in lockstep, answers a tick only once that
    operator tick's input is in: the run goes through every tick (no deadlock: the sim waits on the controllers,
    which wait on vtr). The left hand pushed forward and to the right (r = (0.15, -0.15, 0) m, the held-out reaching
    variant's push: j_arm1_2 is driven to its lower limit and the arm settles against its springs): along the
    commanded axes beta_used falls below Eq. 4's beta, which `vtr` still carries as it was ("stall": on every axis,
    once the hand has stalled under a push past the operator's hardest, here 42 N)."""
    f = displacement_file(tmp_path, [(0.0, "left", [0.15, -0.15, 0.0], "ee")])
    ov = {"clock": "lockstep", "rate_hz": 250.0, "ingest": {"source": "file", "file": f, "loop": False},
          "sim": {"duration_s": 3.0}, "vtr": {"blocked_arm": mode}}
    with Graph(ov, paused=True) as g:
        vtr = g.collect("vtr/left", ArmStateView)
        g.go()
        run_to_end(g)
        V = vtr.snapshot()
    stamps = [v.stamp_ns for v in V]
    assert stamps == [k * g.graph.dt_ns for k in range(len(V))] and len(V) > 0.99 * 3.0 * 250, "every tick answered"
    assert all(u <= b + 1e-12 for v in V for u, b in zip(v.beta_used, v.beta, strict=True))  # never above Eq. 4
    drop = max(b - u for v in V for u, b in zip(v.beta_used[:2], v.beta[:2], strict=True))  # x and y: pushed
    assert drop > (0.01 if mode == "limits" else 0.1), drop
    assert ("'stall' is experimental" in g.logs()) == (mode == "stall"), "vtr warns of 'stall'"
    if mode == "stall":
        assert V[-1].beta_used == [0.0, 0.0, 0.0] and V[0].beta_used == V[0].beta, "latched once stalled"
    else:
        assert all(v.beta_used[2] == v.beta[2] for v in V), "z is not commanded: Eq. 4's beta"


def _proc_state(pid: int) -> str:
    """A process's state letter in /proc (R, S, T: stopped, ...)."""
    with open(f"/proc/{pid}/stat") as f:
        return f.read().rsplit(")", 1)[1].split()[0]


def test_after_the_sim_is_stopped_for_a_moment_it_resumes_its_cadence_without_a_burst_to_catch_up():
    """The real-time sim SIGSTOPped for STALL_S (as the machine stalls: a VM held, a debugger): it does not run
    the ticks it missed back to back (they came 0.2-0.3 ms apart at 500 Hz, faster than the controllers can
    answer), it starts its schedule over. Its diag counts the stall and the ticks it left out."""
    stall_s = 0.06
    with Graph(disable=("recorder", "panel", "vtr", "arm", "base", "ingest")) as g:
        dt = g.graph.dt
        states, diags = g.collect("state/joints", JointState), g.collect("diag/sim", Diag)
        wait_for(lambda: len(states) >= 200, 30.0, "200 states")
        sim = g.proc("sim")
        sim.send_signal(signal.SIGSTOP)
        wait_for(lambda: _proc_state(sim.pid) == "T", 5.0, "the sim stopped")
        t_stop = time.monotonic()
        n_stop = len(states)
        # held stopped for stall_s: no state may come meanwhile (a stopped sim sends none)
        wait_for(lambda: time.monotonic() - t_stop >= stall_s or len(states) > n_stop + 1, 5.0, "the stall's length")
        sim.send_signal(signal.SIGCONT)
        n0 = len(states)
        wait_for(lambda: len(states) >= n0 + 300, 30.0, "300 states after the stall")
        n1 = len(diags)
        wait_for(lambda: len(diags) >= n1 + 2, 10.0, "two diags after the stall")
        st = states.snapshot()
        gaps = np.diff([m.t_pub_ns for m in st]) / 1e9  # the sim's own clock between its states
        k = int(np.argmax(gaps))
        assert gaps[k] > 0.8 * stall_s, f"no stall seen: the largest gap {gaps[k] * 1e3:.1f} ms"
        after = gaps[k + 1:k + 1 + 100]
        # catching up would put the ticks the stall left out (0.8 * stall_s / dt of them at least) into the 100
        # periods after it: 100 states in fewer periods. A state late on a loaded host and the next on time are a
        # short gap too, but the schedule's span stays (a state is never early), so the span is what is counted
        extra = 100 - float(np.sum(after)) / dt  # states beyond the schedule's 100 periods
        assert extra <= 5, (f"the 100 states after the stall came in {np.sum(after) * 1e3:.1f} ms, {extra:.1f} "
                            f"periods fewer than 100 (catching up): {np.round(after[:40] * 1e3, 2)} ms")
        burst = int(np.sum(after < 0.5 * dt))  # (printed: jitter, not a burst, when the span holds)
        c = diags.last().counters
        assert c["stalls"] >= 1 and c["stall_max_ms"] >= 0.8e3 * stall_s, c
        assert c["missed_ticks"] >= 0.8 * stall_s / dt and c["late_ticks"] >= 1, c  # left out: counted
        print(f"\nsim stopped {stall_s * 1e3:.0f} ms: gap {gaps[k] * 1e3:.1f} ms, then 100 states in "
              f"{np.sum(after) * 1e3:.1f} ms ({burst} under half a period apart); stalls {c['stalls']:.0f}, "
              f"ticks left out {c['missed_ticks']:.0f}")
