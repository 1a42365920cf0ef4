"""The evaluation's table: per scenario and mode, the success count and, over seeds, the mean with its 95 %
confidence interval (Student's t, n - 1 degrees of freedom: mean ± t sd / sqrt(n), sd with n - 1) of every
number."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

# Student's t, two-sided 95 % (the 0.975 quantile), by degrees of freedom 1..30; above 30 the normal's 1.96
T975 = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145, 2.131,
        2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042)
SCALARS = ("time_s", "switches", "actions", "input_starts", "dead_s", "effort_Ns", "base_path_m", "slip_mm",
           "drops", "w_obj_paper_z", "w_obj_min_z",  # W_obj: the box tasks' (JSON; not printed)
           "tip_stops", "contact_cut_s", "contact_force_peak_n",  # the robot side's guard (runner.guard_counts)
           "arm_lead_s", "tilt_max_deg")  # (JSON; not printed)
VECTORS = ("beta_min", "below_s", "w_swings_10s")


def t975(df: int) -> float:
    return T975[df - 1] if 1 <= df <= len(T975) else 1.96


def mean_ci(xs: list) -> tuple[float, float] | None:
    """(mean, 95 % CI half-width) of the values that are not None; half-width 0 for one value."""
    xs = [float(x) for x in xs if x is not None]
    if not xs:
        return None
    n = len(xs)
    sd = float(np.std(xs, ddof=1)) if n > 1 else 0.0
    return float(np.mean(xs)), (t975(n - 1) * sd / math.sqrt(n) if n > 1 else 0.0)


def label(r: dict) -> str:
    """A row's mode, with its fixed switch time in a sweep."""
    return r["mode"] + (f" s={r['switch_s']:g}" if r.get("switch_s") is not None else "")


def summarise(rows: list[dict]) -> list[dict]:
    """Per scenario and mode: success count, and (mean, 95 % CI half-width) over seeds of every number."""
    out = []
    for key in dict.fromkeys((r["scenario"], label(r)) for r in rows):
        rs = [r for r in rows if (r["scenario"], label(r)) == key]
        s: dict[str, Any] = {"scenario": key[0], "mode": key[1], "n": len(rs),
                             "success": sum(bool(r.get("success")) for r in rs)}
        for k in SCALARS:
            if any(k in r for r in rs):
                s[k] = mean_ci([r.get(k) for r in rs])
        for k in VECTORS:
            if any(k in r for r in rs):
                s[k] = [mean_ci([r[k][i] for r in rs if k in r]) for i in range(3)]
        out.append(s)
    return out


def format_table(summary: list[dict]) -> str:
    def ms(x, f="{:.1f}") -> str:
        return "-" if x is None else (f.format(x[0]) + ("" if x[1] == 0 else "±" + f.format(x[1])))

    def v3(xs, f) -> str:
        return "/".join("-" if x is None else f.format(x[0]) for x in xs) if xs else "-"

    head = (f"{'scenario':<14} {'mode':<16} {'ok':>5} {'time [s]':>11} {'switches':>9} {'actions':>9} "
            f"{'dead [s]':>9} {'effort [Ns]':>11} {'w swings/10s':>14} {'beta_min x/y/z [m/rad]':>23} "
            f"{'below d-Δ x/y/z [s]':>20} {'path [m]':>10} {'slip [mm]':>10} {'drops':>5} {'tip stops':>9} "
            f"{'cut [s]':>9} {'F peak [N]':>10}")
    lines = [head, "-" * len(head)]
    for s in summary:
        lines.append(
            f"{s['scenario']:<14} {s['mode']:<16} {s['success']:>2}/{s['n']:<2} {ms(s.get('time_s')):>11} "
            f"{ms(s.get('switches')):>9} {ms(s.get('actions'), '{:.0f}'):>9} {ms(s.get('dead_s')):>9} "
            f"{ms(s.get('effort_Ns'), '{:.0f}'):>11} {v3(s.get('w_swings_10s'), '{:.1f}'):>14} "
            f"{v3(s.get('beta_min'), '{:.3f}'):>23} {v3(s.get('below_s'), '{:.1f}'):>20} "
            f"{ms(s.get('base_path_m'), '{:.2f}'):>10} {ms(s.get('slip_mm')):>10} {ms(s.get('drops'), '{:.0f}'):>5} "
            f"{ms(s.get('tip_stops')):>9} {ms(s.get('contact_cut_s')):>9} "
            f"{ms(s.get('contact_force_peak_n'), '{:.0f}'):>10}")
    lines.append("(mean±95 % CI half-width over seeds; time over the successful runs)")
    return "\n".join(lines)


def json_default(x):
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"not JSON: {type(x)}")
