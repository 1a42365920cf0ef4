"""The 30 % loss test of the two-host graph (issue 12), kept out of tests/ (see docs/wip/README.md): on the module's
graph of tests/test_two_host.py, whose fixtures and helpers it uses. Run from the repository root with
`PYTHONPATH=tests .venv/bin/python -m pytest -q -s docs/wip/test_two_host_loss.py`."""

from __future__ import annotations

import time

from graphs import wait_for
from test_two_host import (  # noqa: F401  (two_host, robot_streams: the fixtures, collected from here too)
    _planar,
    _ramps,
    _stop_bound,
    _wait_moving,
    robot_streams,
    two_host,
)


def test_a_lossy_link_never_moves_the_robot_on_stale_input_and_it_stops_in_time(two_host, robot_streams):  # noqa: F811
    """30 % of the packets each way dropped (independently; see tests/netns.py) for a few seconds while the
    operator's push drives the base. Every cmd/base built on operator input is built on fresh input (within
    base.input_timeout_s of its tick); every one built on none only slows down, and reaches zero within the
    stop bound of the last fresh input's stamp unless fresh input comes back first; cmd/base ramps within a_max
    throughout; after the loss ends, the base drives again."""
    t, g = two_host, two_host.robot.graph
    state, cmd, force = robot_streams.state, robot_streams.cmd, robot_streams.force
    _wait_moving(robot_streams)
    loss_s, bound, timeout_ns = 3.0, _stop_bound(g), int(g.base.input_timeout_s * 1e9)
    t.link.loss(30)
    t0 = time.monotonic()
    try:
        wait_for(lambda: time.monotonic() > t0 + loss_s, loss_s + 1, "the end of the loss", poll=0.05)
    finally:
        t.link.clear_loss()
    t1 = time.monotonic()
    _wait_moving(robot_streams, 30.0)
    cmds = [m for _, m in cmd.since(t0) if m.stamp_ns <= state.since(t1)[0][1].stamp_ns]
    sent = {m.t_pub_ns: m for _, m in force.since(t0 - 1.0)}
    n_forces = len([1 for a, _ in force.since(t0) if a < t1])
    stale_runs, stops, last_fresh, prev = 0, [], None, None
    for m in cmds:
        if m.origin_ns:
            f = sent.get(m.origin_ns)
            assert f is not None, (
                f"cmd/base at {m.stamp_ns / 1e9:.3f} s derives from a force (t_pub_ns {m.origin_ns}) not seen here "
                f"({len(sent)} seen, t_pub_ns {min(sent, default=0)}..{max(sent, default=0)}; misrouted to this "
                f"observer: force {force.misrouted}, cmd {cmd.misrouted}, state {state.misrouted})")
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
