"""`locoman bench math`: time Jacobian + VTR + W per arm against a straightforward numpy version.

For each arm, draws ``--n`` joint vectors uniformly within the arm's joint limits and times, call by call
with ``time.perf_counter_ns`` (garbage collector paused, the two variants interleaved on the same
configurations):

* ``locoman``: ``ArmKinematics.jacobian`` (pinocchio, torso_2 frame) + ``vtr_axes`` (Eq. 4, cofactor closed
  form with SVD fallback) + ``weights`` (Eq. 5, smoothstep), both writing into preallocated arrays;
* ``numpy``: the same Jacobian + ``np.diag(np.linalg.inv(J @ J.T)) ** -0.5`` + ``np.where``-based weights;

and also the VTR + W part alone. Prints median and p99 in microseconds and the numpy / locoman ratio,
plus a check that both variants agree. The 1 kHz budget for Jacobian + VTR + W is 25 us median per arm.
"""

from __future__ import annotations

import argparse
import gc
import time

import numpy as np

from locoman.core import vtr as vtr_mod
from locoman.core.model import ARMS, ArmKinematics
from locoman.core.vtr import vtr_axes
from locoman.core.weights import VtrThresholds, weights

BUDGET_US = 25.0  # [us] median per arm for Jacobian + VTR + W


def _naive_vtr_w(J: np.ndarray, lo: np.ndarray, hi: np.ndarray, width: np.ndarray) -> tuple:
    """The straightforward version: explicit inverse, then np.where weights (Eq. 4-5)."""
    beta = np.diag(np.linalg.inv(J @ J.T)) ** -0.5
    t = np.clip((beta - lo) / width, 0.0, 1.0)
    w = np.where(beta >= hi, 1.0, np.where(beta <= lo, 0.0, t * t * (3.0 - 2.0 * t)))
    return beta, w


def _stats(ns: np.ndarray) -> tuple[float, float]:
    return float(np.median(ns)) / 1e3, float(np.percentile(ns, 99)) / 1e3


def bench_arm(arm: str, n: int, seed: int, th: VtrThresholds) -> dict[str, np.ndarray]:
    """Per-call times [ns] of the four timed variants for one arm, and the agreement check."""
    kin = ArmKinematics(arm)
    rng = np.random.default_rng(seed)
    qs = rng.uniform(kin.lower, kin.upper, size=(n, kin.lower.shape[0]))  # (n, N) [rad]
    lo, hi = np.asarray(th.lo), np.asarray(th.hi)
    width = np.where(th.width > 0, th.width, 1.0)
    beta, w = np.empty(3), np.empty(3)
    t_ours, t_naive = np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64)
    t_ours_math, t_naive_math = np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64)
    betas_ours, betas_naive = np.empty((n, 3)), np.empty((n, 3))
    jac, now = kin.jacobian, time.perf_counter_ns
    for q in qs[:200]:  # warm-up (caches, branch predictors, lazy imports)
        _, J = jac(q)
        vtr_axes(J, beta), weights(beta, th, w), _naive_vtr_w(J, lo, hi, width)
    gc_was_enabled = gc.isenabled()
    gc.disable()
    try:
        with np.errstate(all="ignore"):  # the naive version may divide by zero near a singularity
            for i, q in enumerate(qs):
                t0 = now()
                _, J = jac(q)
                vtr_axes(J, beta)
                weights(beta, th, w)
                t1 = now()
                _, J = jac(q)
                b_naive, _ = _naive_vtr_w(J, lo, hi, width)
                t2 = now()
                vtr_axes(J, beta)
                weights(beta, th, w)
                t3 = now()
                _naive_vtr_w(J, lo, hi, width)
                t4 = now()
                t_ours[i], t_naive[i], t_ours_math[i], t_naive_math[i] = t1 - t0, t2 - t1, t3 - t2, t4 - t3
                betas_ours[i], betas_naive[i] = beta, b_naive
    finally:
        if gc_was_enabled:
            gc.enable()
    fallback = 0
    for q in qs:  # how often vtr_axes took the SVD fallback (its own criterion, outside the timed loop)
        _, J = jac(q)
        (a00, a01, a02), (_, a11, a12), (_, _, a22) = J.dot(J.T).tolist()
        det = a00 * (a11 * a22 - a12 * a12) + a01 * (a02 * a12 - a01 * a22) + a02 * (a01 * a12 - a02 * a11)
        tr3 = (a00 + a11 + a22) ** 3
        fallback += not det >= vtr_mod.FAST_DET_RTOL * tr3
    ok = np.isfinite(betas_naive).all(axis=1)
    rel = np.abs(betas_ours[ok] - betas_naive[ok]) / np.maximum(np.abs(betas_naive[ok]), 1e-300)
    return {
        "ours": t_ours,
        "naive": t_naive,
        "ours_math": t_ours_math,
        "naive_math": t_naive_math,
        "max_rel_diff": float(rel.max()) if rel.size else 0.0,
        "fallback": fallback,
        "beta_range": (betas_ours.min(axis=0), betas_ours.max(axis=0)),
    }


def run(argv: list[str]) -> int:
    """Entry point of `locoman bench math [--n N] [--seed S] [--arm left|right ...]`; returns 0 if the
    median Jacobian + VTR + W of every arm is within the 25 us budget, 1 otherwise."""
    ap = argparse.ArgumentParser(prog="locoman bench math", description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=20_000, help="random configurations per arm (default 20000)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the configurations (default 0)")
    ap.add_argument("--arm", choices=ARMS, action="append", help="arm(s) to time (default: both)")
    args = ap.parse_args(argv)
    if args.n < 1:
        ap.error("--n must be >= 1")
    th = VtrThresholds(d=[0.15, 0.15, 0.15], delta=[0.05, 0.05, 0.05])  # [m/rad]
    print(f"Jacobian (torso_2) + VTR (Eq. 4) + W (Eq. 5), {args.n} random configurations per arm within the")
    print("joint limits, per-call perf_counter_ns, gc paused; times in microseconds.")
    header = f"{'arm':<6} {'variant':<30} {'median':>8} {'p99':>8}"
    status = 0
    for arm in args.arm or ARMS:
        r = bench_arm(arm, args.n, args.seed, th)
        print()
        print(header)
        rows = [
            ("locoman  Jacobian+VTR+W", r["ours"]),
            ("numpy    Jacobian+VTR+W", r["naive"]),
            ("locoman  VTR+W only", r["ours_math"]),
            ("numpy    VTR+W only", r["naive_math"]),
        ]
        stats = {name: _stats(ns) for name, ns in rows}
        for name, (med, p99) in stats.items():
            print(f"{arm:<6} {name:<30} {med:8.2f} {p99:8.2f}")
        full, math_only = stats["numpy    Jacobian+VTR+W"], stats["numpy    VTR+W only"]
        ours_full, ours_math = stats["locoman  Jacobian+VTR+W"], stats["locoman  VTR+W only"]
        print(
            f"{arm:<6} ratio numpy/locoman: Jacobian+VTR+W {full[0] / ours_full[0]:.2f}x median, "
            f"{full[1] / ours_full[1]:.2f}x p99; VTR+W {math_only[0] / ours_math[0]:.2f}x median"
        )
        lo_b, hi_b = r["beta_range"]
        print(
            f"{arm:<6} SVD fallback on {r['fallback']}/{args.n} configurations; max relative beta difference "
            f"vs numpy {r['max_rel_diff']:.1e}; beta range x {lo_b[0]:.3f}..{hi_b[0]:.3f}, "
            f"y {lo_b[1]:.3f}..{hi_b[1]:.3f}, z {lo_b[2]:.3f}..{hi_b[2]:.3f} m/rad"
        )
        verdict = "within" if ours_full[0] <= BUDGET_US else "OVER"
        print(f"{arm:<6} median {ours_full[0]:.2f} us: {verdict} the {BUDGET_US:.0f} us budget")
        status |= ours_full[0] > BUDGET_US
    return int(status)


if __name__ == "__main__":
    import sys

    raise SystemExit(run(sys.argv[1:]))
