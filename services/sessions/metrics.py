"""What a recorded session measured: one definition per number, used by `locoman report` (summary.json) and
`locoman eval` (its table), so both print the same number for the same recording. Pure: no Zenoh.

Definitions (time is sim time, stamp_ns; each stream's messages are taken once per stamp, the first):
- `base_path_m`: the pelvis path in the floor plane (x, y) [m]. The base drives on the floor; the pelvis's
  height moves with the legs (squat, settling), which is not base travel. (`locoman report` counted it in 3-D
  before, `locoman eval` in the floor plane; the floor plane won. The 3-D path is `pelvis_path_m`.)
- time below a threshold: the time with `beta_used` (the VTR the weights are computed from, Eq. 4-5: beta, or
  beta normalised when vtr.normalised) below d - Delta (`time_below_lower_s`, per arm; `below_s` for any of the
  driven arms) or d + Delta (`time_below_upper_s`) per axis [s]; each sample holds until the next sample of its
  stream, the last one for one control period. (`locoman eval` counted raw `beta` samples times dt before; it
  gives the same number on a lockstep recording that is not normalised, and on a real-time one, whose VTR
  skips ticks, only the durations count the time.)
- `beta_min`: the minimum raw beta (Eq. 4) per axis over the driven arms.
- `effort_Ns`: the integral of |f| dt of the operator's virtual force (Eq. 9) while a person drives (force or
  object input, the object's force counted once); each operator message holds for one operator period.
- `input_starts`: how often the person starts pushing: |f| of a person-driven input rises to F_ON [N] from
  below F_OFF (hysteresis, so noise is not an action); each start is followed by a stop, so the operator's
  actions are `switches + 2 input_starts` (`operator_actions`, with `switches` the control-point switches).
- `dead_s`: dead time, the time a person is at the task (a tracking force or object input) while no driven
  hand moves faster than V_STILL [m/s] in the world (`state/scene` ee_pos; the base's motion included):
  switching pauses, stalls, an arm held at a limit. Each scene sample holds until the next.
- `w_obj_paper`, `w_obj_min` (two arms holding one object): W_obj as the paper defines it (Sec. III), the W of
  the arm with the lower VTR (its smallest beta over the axes), and the per-axis minimum of both arms' w that
  `vtr/<arm>` publishes as w_obj (equal when the thresholds are equal and one arm is worse on every axis).
- `w_swings`: per axis, the full swings of the weight w (Eq. 5) of any driven arm: moves of w by at least
  SWING_W between turning points (a hysteresis count, so a slow fall and rise is 2, chatter is many), and
  `w_swings_10s` the most of them in any 10 s window.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from locoman.schemas.keys import Stream


def once_per_stamp(msgs: list) -> list:
    """The first message of each stamp, in stamp order."""
    seen: dict[int, Any] = {}
    for m in msgs:
        seen.setdefault(m.stamp_ns, m)
    return [seen[k] for k in sorted(seen)]


def upto(msgs: list, t_end_ns: float = math.inf) -> list:
    """once_per_stamp, up to the stamp t_end_ns (included)."""
    return [m for m in once_per_stamp(msgs) if m.stamp_ns <= t_end_ns]


def sample_durations(t_ns: np.ndarray, dt_s: float) -> np.ndarray:
    """How long each sample holds [s]: until the next one; the last one for one control period."""
    if len(t_ns) == 0:
        return np.zeros(0)
    d = np.diff(t_ns).astype(float) / 1e9
    return np.append(d, dt_s)


def path_length(p: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else 0.0


def pelvis(js: list) -> np.ndarray:
    """(n, 3) pelvis positions [m] of joint states."""
    return np.array([m.pelvis_pos for m in js], dtype=float).reshape(-1, 3)


def base_path_m(js: list) -> float:
    """The base's path: the pelvis path in the floor plane [m] (module doc)."""
    return path_length(pelvis(js)[:, :2])


def _below(vtr: list, dt: float, sign: float) -> tuple[np.ndarray, np.ndarray]:
    """(stamps, (n, 3) beta_used < d + sign Delta) of one arm's VTR samples."""
    t = np.array([m.stamp_ns for m in vtr], dtype=np.int64)
    used = np.array([m.beta_used for m in vtr], dtype=float).reshape(-1, 3)
    lim = np.array([np.add(m.d, sign * np.asarray(m.delta)) for m in vtr], dtype=float).reshape(-1, 3)
    return t, used < lim


def time_below(vtr: list, dt: float, upper: bool = False) -> list[float]:
    """Per axis, the time [s] with beta_used below d - Delta (upper: d + Delta) of one arm (module doc)."""
    t, below = _below(vtr, dt, 1.0 if upper else -1.0)
    dur = sample_durations(t, dt)
    return [float(dur[below[:, i]].sum()) for i in range(3)]


def time_below_any(vtrs: list[list], dt: float) -> list[float]:
    """Per axis, the time [s] with beta_used below d - Delta on any of the arms (the union of their samples,
    each holding until the next sample of any of them)."""
    at: dict[int, np.ndarray] = {}
    for v in vtrs:
        t, below = _below(v, dt, -1.0)
        for k, b in zip(t.tolist(), below, strict=True):
            at[k] = at.get(k, np.zeros(3, bool)) | b
    ks = sorted(at)
    dur = sample_durations(np.array(ks, dtype=np.int64), dt)
    below = np.array([at[k] for k in ks], dtype=bool).reshape(-1, 3)
    return [float(dur[below[:, i]].sum()) for i in range(3)]


def beta_min(vtrs: list[list]) -> list[float | None]:
    """Per axis, the minimum raw beta over the arms' samples (None: no sample)."""
    b = np.full(3, np.inf)
    for v in vtrs:
        if v:
            b = np.minimum(b, np.array([m.beta for m in v], dtype=float).reshape(-1, 3).min(axis=0))
    return [float(x) if math.isfinite(x) else None for x in b]


def effort_Ns(forces: dict[str, list], arms: list[str], dt_op: float) -> float:
    """The operator's effort [N s] (module doc); `forces`: arm -> its operator/<arm>/force messages."""
    eff = 0.0
    for i, a in enumerate(arms):
        for m in forces.get(a, []):
            if m.tracking and (m.input == "force" or (m.input == "object" and i == 0)):
                eff += math.sqrt(m.f[0] ** 2 + m.f[1] ** 2 + m.f[2] ** 2) * dt_op
    return eff


F_ON, F_OFF = 2.0, 1.0  # [N] a person's push starts above F_ON, stops below F_OFF
V_STILL = 0.01  # [m/s] a hand slower than this is not moving
SWING_W = 0.3  # [-] a swing of w: a move of at least this between turning points (a third of its range)


def _person(m, first: bool) -> bool:
    return m.tracking and (m.input == "force" or (m.input == "object" and first))


def input_starts(forces: dict[str, list], arms: list[str]) -> int:
    """How often a person starts pushing, over the driven arms (module doc)."""
    n = 0
    for i, a in enumerate(arms):
        on = False
        for m in forces.get(a, []):
            f = math.sqrt(m.f[0] ** 2 + m.f[1] ** 2 + m.f[2] ** 2) if _person(m, i == 0) else 0.0
            if not on and f >= F_ON:
                on, n = True, n + 1
            elif on and f < F_OFF:
                on = False
    return n


def engaged_intervals(forces: dict[str, list], arms: list[str], dt_op: float) -> list[tuple[int, int]]:
    """[start, end) stamps [ns] in which a person gives a tracking force or object input on a driven arm."""
    iv = []
    for i, a in enumerate(arms):
        for m in forces.get(a, []):
            if _person(m, i == 0):
                iv.append((m.stamp_ns, m.stamp_ns + int(round(dt_op * 1e9))))
    return iv


def dead_s(scene: list, forces: dict[str, list], arms: list[str], dt: float, dt_op: float) -> float:
    """Dead time [s] (module doc): engaged while no driven hand moves faster than V_STILL."""
    if len(scene) < 2:
        return 0.0
    t = np.array([m.stamp_ns for m in scene], dtype=np.int64)
    dur = sample_durations(t, dt)
    moving = np.zeros(len(scene), dtype=bool)
    for a in arms:
        p = np.array([m.ee_pos.get(a, [np.nan] * 3) for m in scene], dtype=float)
        v = np.linalg.norm(np.diff(p, axis=0), axis=1) / np.maximum(np.diff(t) / 1e9, 1e-12)
        moving[1:] |= np.nan_to_num(v) > V_STILL
    eng = np.zeros(len(scene), dtype=bool)
    for k0, k1 in engaged_intervals(forces, arms, dt_op):
        eng[np.searchsorted(t, k0):np.searchsorted(t, k1)] = True
    return float(dur[eng & ~moving].sum())


def swing_at(x: np.ndarray, amp: float = SWING_W) -> list[int]:
    """The sample indices at which the signal x has moved by amp since its last turning point (a hysteresis
    count: each index is one swing)."""
    at, lo, hi, d = [], float("inf"), float("-inf"), 0
    for k, v in enumerate(np.asarray(x, dtype=float).tolist()):
        lo, hi = min(lo, v), max(hi, v)
        if d >= 0 and v <= hi - amp:  # a fall of amp from the high
            at.append(k)
            d, lo = -1, v
        elif d <= 0 and v >= lo + amp:
            at.append(k)
            d, hi = 1, v
    return at


def swings(x: np.ndarray, amp: float = SWING_W) -> int:
    """Moves of the signal x by at least amp between turning points (a hysteresis count)."""
    return len(swing_at(x, amp))


def w_swings(vtrs: list[list], amp: float = SWING_W, window_s: float | None = None) -> list[int]:
    """Per axis, the most swings of w (Eq. 5) of any of the arms (module doc); with window_s [s], the most in any
    window of that length."""
    out = [0, 0, 0]
    for v in vtrs:
        w = np.array([m.w for m in v], dtype=float).reshape(-1, 3)
        t = np.array([m.stamp_ns for m in v], dtype=np.int64) if window_s is not None else None
        for i in range(3):
            at = swing_at(w[:, i], amp)
            if window_s is None:
                n = len(at)
            else:
                ts = t[at]
                n = max((int(np.searchsorted(ts, x + window_s * 1e9, side="left")) - j for j, x in enumerate(ts)),
                        default=0)
            out[i] = max(out[i], n)
    return out


def common_stamps(vtrs: dict[str, list], stamps: set[int] | None = None) -> list[int]:
    """The stamps both arms' VTR samples have (and in `stamps`, if given), in order: the rows of `w_obj`."""
    a, b = ({m.stamp_ns for m in v} for v in vtrs.values())
    return sorted(k for k in a & b if stamps is None or k in stamps)


def w_obj(vtrs: dict[str, list], stamps: set[int] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) W_obj per common stamp of the two arms' VTR samples (`common_stamps`): the paper's (the w of the arm
    whose smallest beta is lower) and the per-axis minimum (module doc)."""
    a, b = (({m.stamp_ns: m for m in v}) for v in vtrs.values())
    ks = common_stamps(vtrs, stamps)
    paper = [(a[k].w if min(a[k].beta) <= min(b[k].beta) else b[k].w) for k in ks]
    mins = [np.minimum(a[k].w, b[k].w) for k in ks]
    return np.array(paper, dtype=float).reshape(-1, 3), np.array(mins, dtype=float).reshape(-1, 3)


def operator_metrics(sess, arms: list[str], dt: float, dt_op: float, t_end_ns: float = math.inf) -> dict:
    """The numbers `locoman eval` tabulates and `locoman report` prints, of the driven `arms`, up to t_end_ns:
    effort_Ns, input_starts, dead_s, w_swings(_10s), beta_min, below_s, base_path_m, sim_s. `sess`:
    anything with `msgs(stream)`."""
    vtrs = [upto(sess.msgs(Stream.vtr(a)), t_end_ns) for a in arms]
    vtrs = [v for v in vtrs if v]
    js = upto(sess.msgs(Stream.STATE_JOINTS), t_end_ns)
    forces = {a: upto(sess.msgs(Stream.force(a)), t_end_ns) for a in arms}
    scene = upto(sess.msgs(Stream.STATE_SCENE), t_end_ns)
    sim_s = js[-1].stamp_ns / 1e9 if js else 0.0
    return {"effort_Ns": effort_Ns(forces, arms, dt_op),
            "input_starts": input_starts(forces, arms),
            "dead_s": dead_s(scene, forces, arms, dt, dt_op),
            "w_swings": w_swings(vtrs),
            "w_swings_10s": w_swings(vtrs, window_s=10.0),
            "beta_min": beta_min(vtrs),
            "below_s": time_below_any(vtrs, dt) if vtrs else [0.0, 0.0, 0.0],
            "base_path_m": base_path_m(js),
            "sim_s": sim_s}
