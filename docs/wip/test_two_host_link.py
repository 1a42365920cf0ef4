"""The link between the two hosts cut and made lossy (issue 12), on a two-host graph of its own: the two
halves in network namespaces joined by a veth pair, as in test_two_host.py (whose fixtures and helpers these
tests use). A graph of their own, because the forged-puts test of test_two_host.py leaves the robot side not
driven by the operator's next push (found when the safety fixes were merged; see the README's fault table and
the closing note of that stop): these tests measure the link, not that."""

from __future__ import annotations

import time

import numpy as np
from graphs import wait_for
from test_two_host import (  # noqa: F401  (two_host, robot_streams: the fixtures, collected from here too)
    AT_REST,
    MOVING,
    _planar,
    _profile,
    _stop_after,
    _stop_bound,
    _wait_moving,
    robot_streams,
    two_host,
)

from locoman.base.core import command_dt


def test_link_cut_stops_the_robot_and_motion_resumes_only_on_fresh_input_ramping_from_rest(two_host, robot_streams):  # noqa: F811
    """`ip link set <veth> down` between the hosts while the operator's push drives the base: the robot side
    (its sim state and cmd/base) comes to rest within the bound its safety parameters give (in sim time: the
    robot's clock), cmd/base stays zero while the link is down, and when the link comes back (within the routers'
    lease: the same TCP link resumes) moves again only on operator input stamped after the cut, with cmd/base
    ramping from rest at most a_max dt per command.

    Not asserted, printed: how fast the pelvis moves after it first came to rest. It rocks back (0.07-0.18
    m/s measured on a loaded machine, where the sim also expires commands that arrive late and applies the
    next one at once: issue 12's defect 9); bound it here once the sim limits its own acceleration."""
    t, g = two_host, two_host.robot.graph
    state, cmd, force = robot_streams.state, robot_streams.cmd, robot_streams.force
    _wait_moving(state, cmd)
    bound = _stop_bound(g)
    cut_s = 1.0  # < the routers' lease (zenoh.lease_ms, 2 s): the link resumes rather than reopens
    t.link.down()
    t_cut = time.monotonic()
    try:
        stop = _stop_after(state, cmd, t_cut, cut_s)
    finally:
        t.link.up()
    t_up = time.monotonic()
    assert stop["state"] is not None and stop["cmd"] is not None, (
        f"the robot side was not at rest {cut_s} s after the cut: {_profile(state, cmd, t_cut)}")
    (ts, ms), (tc, mc) = stop["state"], stop["cmd"]
    sim_s = (max(ms.stamp_ns, mc.stamp_ns) - stop["stamp0"]) / 1e9
    print(f"\nlink cut: robot side at rest {1e3 * sim_s:.0f} ms of sim time after the cut (state "
          f"{1e3 * (ts - t_cut):.0f} ms, cmd/base zero {1e3 * (tc - t_cut):.0f} ms of wall time); bound "
          f"{1e3 * bound:.0f} ms; pelvis rebound after it up to {stop['rebound']:.3f} m/s")
    assert sim_s <= bound, f"the robot side came to rest {1e3 * sim_s:.0f} ms after the cut (bound {1e3 * bound:.0f})"
    _wait_moving(state, cmd, 30.0)
    after = cmd.since(tc)  # from the stop on
    first = next(i for i, (a, m) in enumerate(after) if a >= t_up and _planar(m.v) > 0.0)
    print(f"link up: moving again {1e3 * (after[first][0] - t_up):.0f} ms after `ip link set up`, "
          f"{first} zero cmd/base since the stop")
    _resumes_on_fresh_input_from_rest(g, after[first - 1:], force.since(t_up), stop["stamp0"])


def _resumes_on_fresh_input_from_rest(g, cmds: list, forces: list, stamp_fault: int) -> None:
    """The first nonzero cmd/base (cmds[1], after the zero one cmds[0]) derives from an operator force stamped
    after the fault (+ the input timeout, so nothing from before it), and cmd/base ramps from zero."""
    sent = {m.t_pub_ns: m for _, m in forces}
    c0 = cmds[1][1]
    f0 = sent.get(c0.origin_ns)
    assert f0 is not None, "the first command after the fault derives from no operator force received after it"
    assert f0.stamp_ns > stamp_fault + int(g.base.input_timeout_s * 1e9), (
        f"the base moved again on operator input stamped {f0.stamp_ns / 1e9:.3f} s, from before the fault "
        f"({stamp_fault / 1e9:.3f} s)")
    assert _planar(cmds[0][1].v) == 0.0
    _ramps(g, [m for _, m in cmds[:200]])


def _ramps(g, cmds: list) -> None:
    """cmd/base changes by at most a_max times the sim time each command stands for (base.core.command_dt)."""
    prev_v, prev_k = np.asarray(cmds[0].v), cmds[0].stamp_ns
    a_max = np.asarray(g.base.a_max)
    for m in cmds[1:]:
        lim = a_max * command_dt(m.stamp_ns, prev_k, g.dt, g.sim.cmd_timeout_s) * (1 + 1e-9)
        step = np.abs(np.asarray(m.v) - prev_v)
        assert (step <= lim).all(), f"cmd/base stepped {step} m/s at {m.stamp_ns / 1e9:.3f} s (limit {lim})"
        prev_v, prev_k = np.asarray(m.v), m.stamp_ns


def test_a_lossy_link_never_moves_the_robot_on_stale_input_and_it_stops_in_time(two_host, robot_streams):  # noqa: F811
    """30 % of the packets each way dropped (independently; see tests/netns.py) for a few seconds while the
    operator's push drives the base. Every cmd/base built on operator input is built on fresh input (within
    base.input_timeout_s of its tick); every one built on none only slows down, and reaches zero within the
    stop bound of the last fresh input's stamp unless fresh input comes back first; cmd/base ramps within a_max
    throughout; after the loss ends, the base drives again."""
    t, g = two_host, two_host.robot.graph
    state, cmd, force = robot_streams.state, robot_streams.cmd, robot_streams.force
    _wait_moving(state, cmd)
    loss_s, bound, timeout_ns = 3.0, _stop_bound(g), int(g.base.input_timeout_s * 1e9)
    t.link.loss(30)
    t0 = time.monotonic()
    try:
        wait_for(lambda: time.monotonic() > t0 + loss_s, loss_s + 1, "the end of the loss", poll=0.05)
    finally:
        t.link.clear_loss()
    t1 = time.monotonic()
    _wait_moving(state, cmd, 30.0)
    cmds = [m for _, m in cmd.since(t0) if m.stamp_ns <= state.since(t1)[0][1].stamp_ns]
    sent = {m.t_pub_ns: m for _, m in force.since(t0 - 1.0)}
    n_forces = len([1 for a, _ in force.since(t0) if a < t1])
    stale_runs, stops, last_fresh, prev = 0, [], None, None
    for m in cmds:
        if m.origin_ns:
            f = sent.get(m.origin_ns)
            assert f is not None, f"cmd/base at {m.stamp_ns / 1e9:.3f} s derives from a force not seen here"
            assert abs(m.stamp_ns - f.stamp_ns) <= timeout_ns, (
                f"cmd/base at {m.stamp_ns / 1e9:.3f} s built on operator input stamped {f.stamp_ns / 1e9:.3f} s")
            last_fresh = f.stamp_ns
        elif prev is not None:
            if prev.origin_ns:
                stale_runs += 1
            assert _planar(m.v) <= _planar(prev.v) + 1e-9, (
                f"cmd/base sped up to {m.v} at {m.stamp_ns / 1e9:.3f} s without fresh operator input")
            if _planar(m.v) == 0.0 and _planar(prev.v) > 0.0 and last_fresh is not None:
                stops.append((m.stamp_ns - last_fresh) / 1e9)
            elif _planar(m.v) > 0.0 and last_fresh is not None:
                assert (m.stamp_ns - last_fresh) / 1e9 <= bound, (
                    f"cmd/base still {m.v} at {m.stamp_ns / 1e9:.3f} s, {m.stamp_ns / 1e9 - last_fresh / 1e9:.3f} s "
                    f"after the last fresh operator input (bound {bound:.3f} s)")
        prev = m
    _ramps(g, cmds)
    moving = sum(1 for m in cmds if _planar(m.v) > 0.0)
    print(f"\n30 % loss for {loss_s:.0f} s: {n_forces} operator forces reached the robot side "
          f"({n_forces / (t1 - t0):.0f}/s), {len(cmds)} cmd/base, moving in {100 * moving / max(len(cmds), 1):.0f} %, "
          f"{stale_runs} stretches without fresh input, {len(stops)} stops, at "
          f"{', '.join(f'{1e3 * x:.0f}' for x in stops)} ms of sim time after the last fresh input (bound "
          f"{1e3 * bound:.0f} ms)")
