"""The evaluation's table: per scenario and mode, the success count and mean / sd over seeds of every number."""

from __future__ import annotations

from typing import Any

import numpy as np


def _mean_sd(xs: list) -> tuple[float, float] | None:
    xs = [x for x in xs if x is not None]
    if not xs:
        return None
    return float(np.mean(xs)), float(np.std(xs))


def summarise(rows: list[dict]) -> list[dict]:
    """Per scenario and mode: success count, and mean / sd (over seeds) of every number."""
    out = []
    for key in dict.fromkeys((r["scenario"], r["mode"]) for r in rows):
        rs = [r for r in rows if (r["scenario"], r["mode"]) == key]
        s: dict[str, Any] = {"scenario": key[0], "mode": key[1], "n": len(rs),
                             "success": sum(bool(r.get("success")) for r in rs)}
        for k in ("time_s", "switches", "effort_Ns", "base_path_m", "slip_mm", "drops"):
            if any(k in r for r in rs):
                s[k] = _mean_sd([r.get(k) for r in rs])
        for k in ("beta_min", "below_s"):
            if any(k in r for r in rs):
                s[k] = [_mean_sd([r[k][i] for r in rs if k in r]) for i in range(3)]
        out.append(s)
    return out


def format_table(summary: list[dict]) -> str:
    def ms(x, f="{:.1f}") -> str:
        return "-" if x is None else (f.format(x[0]) + ("" if x[1] == 0 else "±" + f.format(x[1])))

    def v3(xs, f) -> str:
        return "/".join("-" if x is None else f.format(x[0]) for x in xs) if xs else "-"

    head = (f"{'scenario':<14} {'mode':<9} {'ok':>5} {'time [s]':>11} {'switches':>9} {'effort [Ns]':>13} "
            f"{'beta_min x/y/z [m/rad]':>23} {'below d-Δ x/y/z [s]':>20} {'path [m]':>10} {'slip [mm]':>10} "
            f"{'drops':>5}")
    lines = [head, "-" * len(head)]
    for s in summary:
        lines.append(
            f"{s['scenario']:<14} {s['mode']:<9} {s['success']:>2}/{s['n']:<2} {ms(s.get('time_s')):>11} "
            f"{ms(s.get('switches')):>9} {ms(s.get('effort_Ns'), '{:.0f}'):>13} "
            f"{v3(s.get('beta_min'), '{:.3f}'):>23} {v3(s.get('below_s'), '{:.1f}'):>20} "
            f"{ms(s.get('base_path_m'), '{:.2f}'):>10} {ms(s.get('slip_mm')):>10} {ms(s.get('drops'), '{:.0f}'):>5}")
    return "\n".join(lines)



def json_default(x):
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"not JSON: {type(x)}")
