"""`locoman report FILE [FILE ...] --out DIR`: figures and a summary of a recorded session.

Writes into DIR (PNG, matplotlib Agg):
- `arm_<arm>.png` for each arm with VTR data, in the layout of the paper's Fig. 7 (force input), Fig. 9
  (velocity input) or Fig. 11 (object input): one column per axis x, y, z of torso_2; rows:
  1. beta (Eq. 4; beta_used when the session normalised it) with dotted lines at d - Delta, d, d + Delta,
  2. the weight w (Eq. 5),
  3. the operator command: the force f_in (Eq. 9) or the desired velocity xd_in (Eq. 12/13), whichever input
     the arm used most,
  4. the scaled command W f (Eq. 10) or W xd* (Eq. 12),
  5. the base velocity nu of that arm (Eq. 11/12), `cmd/base` nu_arm,
  shaded where beta < d + Delta (where the base takes a share of the command), in every row.
- `object.png` when the object input was used: Fig. 11 proper, per axis the arm with the lower VTR at each
  instant, its W_obj, the box velocity, its scaled version and the base velocity nu.
- `timeline.png`: Fig. 6, the operator input |f| per arm over time (and its components), the time with the
  control point on the base shaded, every control-point switch marked.
- `summary.txt` (also printed) and `summary.json`: duration, control-point switches, time below d - Delta per
  axis, minimum beta per axis, base path length (`state/joints` pelvis_pos), hand path length (`state/scene`
  ee_pos, else `vtr/<arm>` p_ee taken into the world with the joint state), buttons pressed, the software
  version and git commit that recorded it (with a note when the commit is not the running code's).

Definitions (the JSON's too): time is sim time (stamp_ns); a stream's messages are taken once per stamp
(the first); a sample of a time-below count lasts until the next sample of its stream (the last one: one
control period); path lengths sum the distances between consecutive samples (`base_path_m` in the floor plane,
`pelvis_path_m` in 3-D); `base_path_m`, `below_s`, `beta_min`, `effort_Ns` are `locoman eval`'s numbers, one
definition each (`locoman.sessions.metrics`); a button press is a rising edge of its `buttons` flag (pressed in
the first sample counts).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from locoman.schemas.keys import ARMS, Stream
from locoman.sessions.metrics import (
    once_per_stamp,
    operator_metrics,
    path_length,
    pelvis,
    time_below,
)
from locoman.sessions.reader import Session, SessionError, read_session
from locoman.version import commit_note

AXES = ("x", "y", "z")
READ = (Stream.STATE_JOINTS, Stream.STATE_SCENE, Stream.FORCES, Stream.VTRS, Stream.CMD_ARMS, Stream.CMD_BASE,
        Stream.MODE)
INPUT_FIG = {"force": "Fig. 7", "velocity": "Fig. 9", "object": "Fig. 11"}
SHADE = "#f5a623"
BASE_CP = "#4a90d9"
THRESHOLD_COLORS = {"d − Δ": "tab:red", "d": "dimgray", "d + Δ": "tab:green"}  # dotted lines


# ---- series --------------------------------------------------------------------------------------------
def _t(msgs: list) -> np.ndarray:
    return np.array([m.stamp_ns for m in msgs], dtype=np.int64)


def _arr(msgs: list, get) -> np.ndarray:
    return np.array([get(m) for m in msgs], dtype=float).reshape(len(msgs), -1)


def dominant_input(cmds: list) -> str:
    """The input an arm used most (ignoring ticks without any input); "none" if it never had one."""
    n: dict[str, int] = {}
    for c in cmds:
        if c.input != "none":
            n[c.input] = n.get(c.input, 0) + 1
    return max(n, key=lambda k: (n[k], k == "force")) if n else "none"


def switches(forces: list) -> list[tuple[int, str, str]]:
    """Control-point switches of one arm's `operator/<arm>/force` (stamp order): (stamp, from, to). The first
    message is compared with "ee", the control point every session starts with (as ingest counts them)."""
    out = []
    cp = "ee"
    for m in forces:
        if m.control_point != cp:
            out.append((m.stamp_ns, cp, m.control_point))
            cp = m.control_point
    return out


# ---- metrics -------------------------------------------------------------------------------------------
@dataclass
class ArmData:
    arm: str
    vtr: list
    cmd: list
    force: list
    input: str


def arm_data(sess: Session) -> dict[str, ArmData]:
    out = {}
    for a in ARMS:
        vtr = once_per_stamp(sess.msgs(Stream.vtr(a)))
        cmd = once_per_stamp(sess.msgs(Stream.cmd_arm(a)))
        force = once_per_stamp(sess.msgs(Stream.force(a)))
        if vtr or cmd or force:
            out[a] = ArmData(a, vtr, cmd, force, dominant_input(cmd))
    return out


def hand_world_from_vtr(sess: Session, vtr: list) -> np.ndarray:
    """p_ee (torso_2) of `vtr/<arm>` into the world with the joint state of the same stamp [m]."""
    from locoman.core import model as rm
    from locoman.core.world import WorldKinematics

    js = {m.stamp_ns: m for m in once_per_stamp(sess.msgs(Stream.STATE_JOINTS))}
    wk = WorldKinematics()
    out = []
    for v in vtr:
        j = js.get(v.stamp_ns)
        if j is None:
            continue
        wk.set_state(j.names, j.q, j.pelvis_pos, j.pelvis_quat)
        p, R = wk.body_pose(rm.REFERENCE_BODY)
        out.append(p + R @ np.asarray(v.p_ee))
    return np.array(out).reshape(-1, 3)


def metrics(sess: Session) -> dict:
    """The summary of a session (see the module doc for the definitions)."""
    dt = sess.dt
    gd = sess.graph_dict or {}
    js = once_per_stamp(sess.msgs(Stream.STATE_JOINTS))
    tj = _t(js)
    arms = arm_data(sess)
    notes = list(sess.notes)
    if (n := commit_note(sess.commit)) is not None:
        notes.append(n)
    s: dict[str, Any] = {
        "files": [str(p) for p in sess.paths],
        "robot": sess.robot,
        "clock": gd.get("clock", ""),
        "rate_hz": 1.0 / dt,
        "mode": "",
        "t_start_s": float(tj[0] / 1e9) if len(tj) else 0.0,
        "t_end_s": float(tj[-1] / 1e9) if len(tj) else 0.0,
        "duration_s": float((tj[-1] - tj[0]) / 1e9) if len(tj) else 0.0,
        "ticks": len(js),
        "software_version": sess.version,
        "software_commit": sess.commit,  # of the code that recorded it ("" unknown); a note when not this code's
    }
    modes = sorted({m.mode for a in arms.values() for m in a.force})
    s["mode"] = "/".join(modes) if modes else (gd.get("ingest", {}) or {}).get("mode", "")
    sw = {a: switches(d.force) for a, d in arms.items() if d.force}
    s["switches"] = sum(len(v) for v in sw.values())
    s["switches_per_arm"] = {a: len(v) for a, v in sw.items()}
    s["switch_times_s"] = {a: [k / 1e9 for k, _, _ in v] for a, v in sw.items()}
    ms = once_per_stamp(sess.msgs(Stream.MODE))
    if ms:  # ingest's own count (since it started), for comparison
        s["mode_switches"] = ms[-1].switches
    pp = pelvis(js)
    driven = [a for a in ((gd.get("ingest", {}) or {}).get("arms") or []) if a in ARMS]
    every = sess.graph.operator_every if sess.graph is not None else 1
    s.update(operator_metrics(sess, driven, dt, dt * every))  # base_path_m, below_s, ...: as locoman eval
    s["pelvis_path_m"] = path_length(pp)
    s["base_displacement_m"] = float(np.linalg.norm(pp[-1] - pp[0])) if len(pp) else 0.0
    scene = once_per_stamp(sess.msgs(Stream.STATE_SCENE))
    per_arm: dict[str, dict] = {}
    for a, d in arms.items():
        r: dict[str, Any] = {"input": d.input, "inputs": {}}
        for c in d.cmd:
            r["inputs"][c.input] = r["inputs"].get(c.input, 0) + 1
        if d.vtr:
            tv = _t(d.vtr)
            used = _arr(d.vtr, lambda m: m.beta_used)
            beta = _arr(d.vtr, lambda m: m.beta)
            r["normalised"] = bool(any(m.normalised for m in d.vtr))
            r["time_below_lower_s"] = time_below(d.vtr, dt)
            r["time_below_upper_s"] = time_below(d.vtr, dt, upper=True)
            i_min = beta.argmin(axis=0)
            r["min_beta"] = [float(beta[i_min[i], i]) for i in range(3)]
            r["min_beta_t_s"] = [float(tv[i_min[i]] / 1e9) for i in range(3)]
            if r["normalised"]:
                r["min_beta_used"] = [float(x) for x in used.min(axis=0)]
            r["d"] = list(d.vtr[-1].d)
            r["delta"] = list(d.vtr[-1].delta)
        ee = [m.ee_pos[a] for m in scene if a in m.ee_pos]
        if len(ee) > 1:
            r["hand_path_m"] = path_length(np.array(ee))
            r["hand_path_source"] = "state/scene ee_pos"
        elif d.vtr and js:
            r["hand_path_m"] = path_length(hand_world_from_vtr(sess, d.vtr))
            r["hand_path_source"] = "vtr p_ee in world"
        else:
            r["hand_path_m"] = 0.0
            r["hand_path_source"] = "none"
        per_arm[a] = r
    s["arms"] = per_arm
    s["buttons"] = buttons(scene)
    if not js:
        notes.append("no state/joints in the file")
    s["notes"] = notes
    return s


def buttons(scene: list) -> dict:
    n = max((len(m.buttons) for m in scene), default=0)
    presses = [0] * n
    first: list[float | None] = [None] * n
    prev = [False] * n
    for m in scene:
        for i, b in enumerate(m.buttons):
            if b and not prev[i]:
                presses[i] += 1
                if first[i] is None:
                    first[i] = m.stamp_ns / 1e9
            prev[i] = b
    return {"count": n, "pressed": [i for i in range(n) if presses[i]], "presses": presses,
            "first_press_s": first, "all_pressed": n > 0 and all(presses)}


def format_summary(s: dict) -> str:
    def v3(x, f="{:8.3f}") -> str:
        return " ".join(f.format(v) for v in x)

    b = s["buttons"]
    lines = [
        f"session      {', '.join(s['files'])}",
        f"graph        robot {s['robot']}, clock {s['clock'] or '?'}, {s['rate_hz']:g} Hz, mode {s['mode'] or '?'}",
        f"recorded by  locoman {s.get('software_version') or '?'}, commit {s.get('software_commit') or '?'}",
        f"duration     {s['duration_s']:.3f} s ({s['ticks']} ticks, t = {s['t_start_s']:.3f} .. {s['t_end_s']:.3f} s)",
        f"switches     {s['switches']} control-point switches"
        + (" (" + ", ".join(f"{a}: {n}" + (" at " + ", ".join(f"{t:.2f}" for t in s["switch_times_s"][a]) + " s"
                                            if n else "") for a, n in s["switches_per_arm"].items()) + ")"
           if s["switches_per_arm"] else ""),
        f"base path    {s['base_path_m']:.4f} m in the floor plane (pelvis 3-D {s['pelvis_path_m']:.4f} m, "
        f"start to end {s['base_displacement_m']:.4f} m)",
        f"operator     effort {s['effort_Ns']:.1f} N s; below d - Delta (driven arms) x/y/z "
        + "/".join(f"{x:.3f}" for x in s["below_s"]) + " s",
        f"actions      {s['input_starts']} input starts (and as many stops), dead time {s['dead_s']:.2f} s, "
        "w swings x/y/z " + "/".join(str(x) for x in s["w_swings"]),
        f"buttons      {len(b['pressed'])} of {b['count']} pressed"
        + (": " + ", ".join(f"#{i} ({b['presses'][i]}x, first at {b['first_press_s'][i]:.2f} s)" for i in b["pressed"])
           if b["pressed"] else ""),
    ]
    for a, r in s["arms"].items():
        lines.append(f"arm {a:<8} input {r['input']}" + (f" ({r['inputs']})" if len(r["inputs"]) > 1 else "")
                     + f"; hand path {r['hand_path_m']:.4f} m ({r['hand_path_source']})")
        if "min_beta" in r:
            lines.append(f"  {'axis':<24} {'x':>8} {'y':>8} {'z':>8}")
            lines.append(f"  {'time below d - Delta [s]':<24} {v3(r['time_below_lower_s'])}")
            lines.append(f"  {'time below d + Delta [s]':<24} {v3(r['time_below_upper_s'])}")
            lines.append(f"  {'min beta [m/rad]':<24} {v3(r['min_beta'], '{:8.4f}')}")
            lines.append(f"  {'  at t [s]':<24} {v3(r['min_beta_t_s'])}")
            if "min_beta_used" in r:
                lines.append(f"  {'min beta normalised':<24} {v3(r['min_beta_used'], '{:8.4f}')}")
            lines.append(f"  {'d, Delta (last)':<24} {v3(r['d'], '{:8.3f}')} | {v3(r['delta'], '{:6.3f}')}")
    lines += [f"note         {n}" for n in s["notes"]]
    return "\n".join(lines)


# ---- figures -------------------------------------------------------------------------------------------
def _figure(rows: int, cols: int, w: float, h: float):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h), layout="constrained")
    axs = fig.subplots(rows, cols, sharex=True, squeeze=False)
    return fig, axs


def _shade(ax, t: np.ndarray, mask: np.ndarray, label: str | None = None) -> None:
    if len(t) and mask.any():
        ax.fill_between(t, 0, 1, where=mask, step="post", transform=ax.get_xaxis_transform(), color=SHADE,
                        alpha=0.25, linewidth=0, label=label)


def _cmd_rows(inp: str) -> tuple[str, str, str, str, str]:
    """(field in, field scaled, label in, label scaled, unit)."""
    if inp in ("velocity", "object"):
        what = "box velocity" if inp == "object" else "desired velocity"
        return "xd_in", "xd_arm", f"{what} ẋ* [m/s]", "scaled W ẋ* [m/s]", "m/s"
    return "f_in", "f_arm", "operator force f [N]", "scaled W f [N]", "N"


def arm_figure(sess: Session, d: ArmData, base: list):
    """The Fig. 7/9/11 layout for one arm: 5 rows x 3 axes. Returns the matplotlib Figure."""
    inp = d.input if d.input != "none" else "force"
    fin, fsc, lin, lsc, _ = _cmd_rows(inp)
    fig, axs = _figure(5, 3, 13, 11)
    tv = _t(d.vtr) / 1e9
    used = _arr(d.vtr, lambda m: m.beta_used) if d.vtr else np.zeros((0, 3))
    dd = _arr(d.vtr, lambda m: m.d) if d.vtr else np.zeros((0, 3))
    dl = _arr(d.vtr, lambda m: m.delta) if d.vtr else np.zeros((0, 3))
    w = _arr(d.vtr, lambda m: m.w) if d.vtr else np.zeros((0, 3))
    wobj = _arr(d.vtr, lambda m: m.w_obj) if d.vtr else np.zeros((0, 3))
    tc = _t(d.cmd) / 1e9
    other = np.array([c.input not in (inp, "none") for c in d.cmd], dtype=bool)
    cin = _arr(d.cmd, lambda m: getattr(m, fin)) if d.cmd else np.zeros((0, 3))
    csc = _arr(d.cmd, lambda m: getattr(m, fsc)) if d.cmd else np.zeros((0, 3))
    cin[other] = np.nan  # ticks driven by another input are not this row's quantity
    csc[other] = np.nan
    tb = _t(base) / 1e9
    nu = _arr(base, lambda m: m.nu_arm.get(d.arm, [0.0, 0.0, 0.0])) if base else np.zeros((0, 3))
    normalised = any(m.normalised for m in d.vtr)
    for i, ax_name in enumerate(AXES):
        col = axs[:, i]
        below = used[:, i] < dd[:, i] + dl[:, i] if len(used) else np.zeros(0, dtype=bool)
        for r, ax in enumerate(col):
            _shade(ax, tv, below, "β < d + Δ" if r == 0 and i == 0 else None)
            ax.grid(True, alpha=0.3)
        ax = col[0]
        ax.plot(tv, used[:, i], color="black", lw=1.2, label="β (normalised)" if normalised else "β")
        for y, lab in ((dd[:, i] - dl[:, i], "d − Δ"), (dd[:, i], "d"), (dd[:, i] + dl[:, i], "d + Δ")):
            ax.plot(tv, y, ":", color=THRESHOLD_COLORS[lab], lw=1.2, label=lab if i == 0 else None)
        ax.set_title(f"{ax_name}̂ axis (torso_2)")
        col[1].plot(tv, w[:, i], color="tab:green", lw=1.2, label="w")
        if inp == "object":
            col[1].plot(tv, wobj[:, i], "--", color="tab:olive", lw=1.0, label="W_obj (worse arm)")
        col[1].set_ylim(-0.05, 1.05)
        col[2].plot(tc, cin[:, i], color="tab:blue", lw=1.2)
        col[3].plot(tc, csc[:, i], color="tab:purple", lw=1.2)
        col[4].plot(tb, nu[:, i], color="tab:red", lw=1.2)
        col[4].set_xlabel("t [s] (sim time)")
    ylab = ["VTR β (normalised)" if normalised else "VTR β [m/rad]", "weight w", lin, lsc, f"base ν_{d.arm} [m/s]"]
    for r, lab in enumerate(ylab):
        axs[r, 0].set_ylabel(lab)
    axs[0, 0].legend(loc="best", fontsize=7)
    if inp == "object":
        axs[1, 0].legend(loc="best", fontsize=7)
    eq = {"force": "Eq. 4, 5, 9, 10, 11", "velocity": "Eq. 4, 5, 12", "object": "Eq. 4, 5, 13, 12"}[inp]
    what = f"{inp} input" if d.input != "none" else "no operator input (zero force)"
    fig.suptitle(f"{d.arm} arm, {what} ({INPUT_FIG[inp]} layout; {eq}); shaded: β < d + Δ")
    return fig


def object_figure(sess: Session, arms: dict[str, ArmData], base: list):
    """Fig. 11 proper: per axis, the data of the arm with the lower VTR at each instant."""
    fig, axs = _figure(5, 3, 13, 11)
    names = [a for a in ARMS if a in arms and arms[a].vtr]
    vtr = {a: {m.stamp_ns: m for m in arms[a].vtr} for a in names}
    cmd = {a: {m.stamp_ns: m for m in arms[a].cmd} for a in names}
    stamps = sorted(set.intersection(*(set(v) for v in vtr.values()))) if names else []
    t = np.array(stamps, dtype=float) / 1e9
    tb = _t(base) / 1e9
    nu = _arr(base, lambda m: m.nu) if base else np.zeros((0, 3))
    for i, ax_name in enumerate(AXES):
        beta, lo, mid, hi, w, xin, xsc, worst = [], [], [], [], [], [], [], []
        for k in stamps:
            a = min(names, key=lambda a: vtr[a][k].beta_used[i])
            v = vtr[a][k]
            c = cmd[a].get(k)
            beta.append(v.beta_used[i])
            lo.append(v.d[i] - v.delta[i])
            mid.append(v.d[i])
            hi.append(v.d[i] + v.delta[i])
            w.append(v.w_obj[i])
            ok = c is not None and c.input == "object"
            xin.append(c.xd_in[i] if ok else np.nan)
            xsc.append(c.xd_arm[i] if ok else np.nan)
            worst.append(names.index(a))
        beta_a, hi_a = np.array(beta), np.array(hi)
        col = axs[:, i]
        for r, ax in enumerate(col):
            _shade(ax, t, beta_a < hi_a if len(t) else np.zeros(0, dtype=bool),
                   "β < d + Δ" if r == 0 and i == 0 else None)
            ax.grid(True, alpha=0.3)
        col[0].plot(t, beta, color="black", lw=1.2, label="β of the worse arm")
        for y, lab in ((lo, "d − Δ"), (mid, "d"), (hi, "d + Δ")):
            col[0].plot(t, y, ":", color=THRESHOLD_COLORS[lab], lw=1.2, label=lab if i == 0 else None)
        col[0].set_title(f"{ax_name}̂ axis (torso_2)")
        col[1].plot(t, w, color="tab:green", lw=1.2)
        col[1].set_ylim(-0.05, 1.05)
        col[2].plot(t, xin, color="tab:blue", lw=1.2)
        col[3].plot(t, xsc, color="tab:purple", lw=1.2)
        col[4].plot(tb, nu[:, i], color="tab:red", lw=1.2)
        col[4].set_xlabel("t [s] (sim time)")
    for r, lab in enumerate(["VTR β [m/rad]", "W_obj", "box velocity ẋ* [m/s]", "scaled W ẋ* [m/s]",
                             "base ν [m/s]"]):
        axs[r, 0].set_ylabel(lab)
    axs[0, 0].legend(loc="best", fontsize=7)
    fig.suptitle("object (box) input, Fig. 11 layout: per axis the arm with the lower VTR at each instant; "
                 "shaded: β < d + Δ")
    return fig


def timeline_figure(sess: Session, arms: dict[str, ArmData], s: dict):
    """Fig. 6: the operator input |f| per arm, the control point (base shaded), the switches marked."""
    names = [a for a, d in arms.items() if d.force]
    fig, axs = _figure(max(1, len(names)), 1, 12, 2.8 * max(1, len(names)) + 0.6)
    for ax, a in zip(axs[:, 0], names, strict=False):
        fm = arms[a].force
        t = _t(fm) / 1e9
        f = _arr(fm, lambda m: m.f)
        ax.plot(t, np.linalg.norm(f, axis=1), color="black", lw=1.5, label="|f|")
        for i, c in enumerate(("tab:red", "tab:green", "tab:blue")):
            ax.plot(t, f[:, i], color=c, lw=0.7, alpha=0.7, label=f"f_{AXES[i]}")
        on_base = np.array([m.control_point == "base" for m in fm], dtype=bool)
        if on_base.any():
            ax.fill_between(t, 0, 1, where=on_base, step="post", transform=ax.get_xaxis_transform(),
                            color=BASE_CP, alpha=0.2, linewidth=0, label="control point: base (locomotion)")
        sw = switches(fm)
        for k, (stamp, _, to) in enumerate(sw):
            ax.axvline(stamp / 1e9, color=BASE_CP if to == "base" else "tab:gray", ls="--", lw=1.0,
                       label="switch" if k == 0 else None)
            ax.annotate(f"→{'base' if to == 'base' else 'ee'}", (stamp / 1e9, 1.0), xycoords=("data", "axes fraction"),
                        xytext=(2, -10), textcoords="offset points", fontsize=8)
        lost = np.array([not m.tracking for m in fm], dtype=bool)
        if lost.any():
            ax.fill_between(t, 0, 1, where=lost, step="post", transform=ax.get_xaxis_transform(),
                            color="lightgray", alpha=0.5, linewidth=0, label="tracking lost")
        mode = "/".join(sorted({m.mode for m in fm}))
        ax.set_title(f"{a} arm: operator input ({mode} mode), {len(sw)} control-point switches")
        ax.set_ylabel("virtual force [N] (torso_2)")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper left", bbox_to_anchor=(1.005, 1.0), fontsize=7)
    axs[-1, 0].set_xlabel("t [s] (sim time)")
    if not names:
        axs[0, 0].text(0.5, 0.5, "no operator/<arm>/force in this session", ha="center", transform=axs[0, 0].transAxes)
    fig.suptitle(f"operator input and control point (Fig. 6 layout); {s['switches']} switches in "
                 f"{s['duration_s']:.2f} s")
    return fig


def write_report(sess: Session, out: str | Path) -> tuple[dict, list[Path]]:
    """Write the figures and the summary into `out`; returns the summary and the files written."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    s = metrics(sess)
    arms = arm_data(sess)
    base = once_per_stamp(sess.msgs(Stream.CMD_BASE))
    files: list[Path] = []

    def save(fig, name: str) -> None:
        p = out / name
        fig.savefig(p, dpi=100)
        files.append(p)

    for a, d in arms.items():
        if d.vtr:
            save(arm_figure(sess, d, base), f"arm_{a}.png")
    # whenever the object input was used at all (a transport session is mostly the autonomous approach)
    if any(c.input == "object" for d in arms.values() for c in d.cmd):
        save(object_figure(sess, arms, base), "object.png")
    save(timeline_figure(sess, arms, s), "timeline.png")
    s["figures"] = [p.name for p in files]
    txt = format_summary(s)
    (out / "summary.txt").write_text(txt + "\n")
    (out / "summary.json").write_text(json.dumps(s, indent=1))
    files += [out / "summary.txt", out / "summary.json"]
    return s, files


def run(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="locoman report", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("files", nargs="+", metavar="FILE", help="a recorded session (several: the files of a split one)")
    ap.add_argument("--out", required=True, metavar="DIR", help="where the figures and the summary go")
    args = ap.parse_args(argv)
    try:
        sess = read_session(args.files, READ)
    except (SessionError, OSError) as e:
        print(f"locoman report: {e}", file=sys.stderr)
        return 2
    if not any(sess.streams.values()):
        print(f"locoman report: {', '.join(args.files)} has none of the streams a report needs", file=sys.stderr)
        return 2
    s, files = write_report(sess, args.out)
    print(format_summary(s))
    print(f"wrote {', '.join(str(p) for p in files)}")
    return 0 if math.isfinite(s["duration_s"]) else 1
