"""`locoman bench base`: the cost of the wheels base against the ideal base, in one run (prints, asserts nothing).

1. The same scenario (default scenarios/reaching.toml, shared mode, seed 0) through the evaluation, in lockstep,
   once with sim.base = "ideal" and once with "wheels": wall time per sim second of the whole graph.
2. The sim core alone (locoman.sim.core.SimCore, in this process) at the scenario's rate, both bases, the same
   command sequence (a base twist that changes every tick, arms holding home): CPU time per tick of the
   stepping thread (time.thread_time), and the ratio wheels / ideal.

    locoman bench base [--scenario FILE] [--seconds S] [--rate HZ] [--no-graph]

On a loaded machine the wall times are noise; the CPU per tick is the steadier number.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import msgspec
import numpy as np

BASES = ("ideal", "wheels")


def core_cpu_per_tick(base: str, rate_hz: float, seconds: float) -> float:
    """Mean CPU time [us] of SimCore.step (+ its readout, as the service publishes every tick) per tick."""
    from locoman.schemas.config import SimConfig
    from locoman.sim.core import SimCore

    c = SimCore(msgspec.convert({"base": base}, SimConfig), 1.0 / rate_hz)
    n = round(seconds * rate_hz)
    t0 = time.thread_time_ns()
    for k in range(n):
        s = k / rate_hz
        # a slowly turning, speeding-up and slowing-down twist (away from the wall: sideways and back)
        c.set_base(np.array([0.1 * math.sin(0.5 * s), 0.25 * math.sin(0.8 * s), 0.0]), 0.2 * math.sin(0.3 * s),
                   c.stamp_ns, k)
        c.step()
        c.joint_state()
    return (time.thread_time_ns() - t0) / n / 1e3


def graph_wall_per_sim_s(scenario: Path, base: str) -> tuple[float, float, bool]:
    """(wall seconds per sim second, sim seconds, success) of one lockstep evaluation run."""
    from locoman.eval import runner as evaluation
    from locoman.ingest.scenario import load_scenario

    row = evaluation.run_one(evaluation.RunSpec(scenario, "shared", 0, None, {"sim": {"base": base}}, profiles="fixed"))
    sim_s = row.get("time_s") or load_scenario(scenario).scenario.timeout_s
    return row["timing"]["run_s"] / sim_s, sim_s, bool(row.get("success"))


def run(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="locoman bench base", description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", type=Path, default=Path(__file__).parents[2] / "scenarios" / "reaching.toml")
    ap.add_argument("--seconds", type=float, default=10.0, help="sim seconds of the core measurement")
    ap.add_argument("--rate", type=float, default=None,
                    help="control rate [Hz] of the core measurement (default: the scenario's)")
    ap.add_argument("--no-graph", action="store_true", help="only the in-process core measurement")
    a = ap.parse_args(argv)
    from locoman.ingest.scenario import load_scenario

    rate = a.rate or float(load_scenario(a.scenario).graph.get("rate_hz", 1000.0))
    cpu = {b: core_cpu_per_tick(b, rate, a.seconds) for b in BASES}
    print(f"sim core, {rate:.0f} Hz, {a.seconds:.0f} sim s: CPU per tick  ideal {cpu['ideal']:.0f} us  "
          f"wheels {cpu['wheels']:.0f} us  ratio {cpu['wheels'] / cpu['ideal']:.2f}")
    if not a.no_graph:
        res = {b: graph_wall_per_sim_s(a.scenario, b) for b in BASES}
        for b, (w, s, ok) in res.items():
            print(f"graph, lockstep, {a.scenario.name} shared seed 0, {b:<6}: {w:.2f} wall s per sim s "
                  f"({s:.1f} sim s, success {ok})")
        print(f"ratio wheels / ideal (wall per sim s): {res['wheels'][0] / res['ideal'][0]:.2f}")
    return 0
