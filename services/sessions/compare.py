"""The comparison of a re-simulation with its recording (`locoman resim`): the largest deviation per joint group
(arms, torso, legs with wheels), of the base position [m] and of the base yaw [rad], over the ticks both have
(matched by stamp). Pure: no Zenoh."""

from __future__ import annotations

import math
from dataclasses import dataclass

from locoman.core.frames import quat_yaw
from locoman.schemas.messages import JointState

GROUPS = ("arms", "torso", "legs", "other")


def joint_groups() -> dict[str, str]:
    from locoman.core import model as rm

    g = dict.fromkeys(rm.ARM_JOINTS["left"] + rm.ARM_JOINTS["right"], "arms")
    g |= dict.fromkeys(rm.TORSO_JOINTS, "torso")
    g |= dict.fromkeys(rm.LEG_JOINTS + rm.WHEEL_JOINTS, "legs")
    return g


@dataclass
class Deviation:
    max: float = 0.0  # [rad] or [m]
    joint: str = ""
    t_s: float = float("nan")  # sim time of the largest deviation [s]
    n: int = 0  # joints (or coordinates) in the group


def _worse(d: Deviation, v: float, where: str, t: float) -> None:
    if v > d.max or not d.joint:  # the first sample names where, even if every deviation is 0
        d.max, d.joint, d.t_s = v, where, t


def compare(recorded: list[JointState], new: list[JointState], groups: dict[str, str] | None = None) -> dict:
    """Largest deviation per joint group over the stamps both have (the first message of each stamp)."""
    groups = groups if groups is not None else joint_groups()
    a: dict[int, JointState] = {}
    for m in recorded:
        a.setdefault(m.stamp_ns, m)
    b: dict[int, JointState] = {}
    for m in new:
        b.setdefault(m.stamp_ns, m)
    common = sorted(set(a) & set(b))
    dev = {g: Deviation() for g in GROUPS} | {"base_pos": Deviation(n=3), "base_yaw": Deviation(n=1)}
    for g in GROUPS:
        dev[g].n = sum(1 for j in (recorded[0].names if recorded else []) if groups.get(j, "other") == g)
    idx_cache: dict[tuple, list[tuple[int, int, str, str]]] = {}
    for k in common:
        x, y = a[k], b[k]
        key = (tuple(x.names), tuple(y.names))
        pairs = idx_cache.get(key)
        if pairs is None:
            pos = {n: i for i, n in enumerate(y.names)}
            pairs = idx_cache[key] = [(i, pos[n], n, groups.get(n, "other")) for i, n in enumerate(x.names)
                                      if n in pos]
        t = k / 1e9
        for i, j, n, g in pairs:
            _worse(dev[g], abs(x.q[i] - y.q[j]), n, t)
        _worse(dev["base_pos"], math.dist(x.pelvis_pos, y.pelvis_pos), "pelvis_pos", t)
        _worse(dev["base_yaw"], abs(math.remainder(quat_yaw(x.pelvis_quat) - quat_yaw(y.pelvis_quat), 2 * math.pi)),
               "pelvis_yaw", t)
    return {"compared": len(common), "recorded": len(a), "resimulated": len(b),
            "only_recorded": len(set(a) - set(b)), "only_resimulated": len(set(b) - set(a)),
            "groups": {g: vars(d) for g, d in dev.items() if d.n > 0 or g.startswith("base")}}


def format_comparison(c: dict) -> str:
    unit = {"base_pos": "m", "base_yaw": "rad"}
    label = {"arms": "arms", "torso": "torso", "legs": "legs (+wheels)", "other": "other", "base_pos": "base position",
             "base_yaw": "base yaw"}
    lines = [f"ticks compared by stamp: {c['compared']} (recorded {c['recorded']}, re-simulated {c['resimulated']}; "
             f"only recorded {c['only_recorded']}, only re-simulated {c['only_resimulated']})",
             f"{'group':<16} {'n':>3} {'max deviation':>16}  {'where':<14} {'t [s]':>8}"]
    for g, d in c["groups"].items():
        t = "-" if d["joint"] == "" else f"{d['t_s']:.3f}"
        lines.append(f"{label.get(g, g):<16} {d['n']:>3} {d['max']:>12.3e} {unit.get(g, 'rad'):<3}  "
                     f"{d['joint'] or '-':<14} {t:>8}")
    return "\n".join(lines)


def max_deviation(c: dict) -> float:
    return max((d["max"] for d in c["groups"].values()), default=0.0)


