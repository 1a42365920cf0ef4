"""`locoman report`: the summary's metrics equal values computed here, independently, from the raw messages
(a synthetic session written with the mcap Writer, and a real session recorded from a lockstep graph); the
figures have the paper's layout (Fig. 7/9/11: 5 rows x 3 axes; Fig. 6: the operator input with the
control-point switches)."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest
from graphs import Graph, wait_for
from mcap.reader import make_reader
from test_session_reader import T0, write_mcap

from locoman.schemas.config import GraphConfig, to_dict
from locoman.schemas.messages import (
    ArmCommand,
    ArmStateView,
    BaseCommand,
    JointState,
    ModeState,
    OperatorForce,
    SceneState,
)
from locoman.sessions.reader import read_session
from locoman.sessions.report import (
    arm_data,
    arm_figure,
    format_summary,
    metrics,
    object_figure,
    once_per_stamp,
    timeline_figure,
    write_report,
)
from locoman.version import software_commit

DT = 0.01  # [s] the synthetic session runs at 100 Hz
N = 301  # ticks: t = 0 .. 3 s
MS = 1_000_000
GRAPH = to_dict(GraphConfig(clock="lockstep", rate_hz=100.0))
JOINTS6 = [f"j_arm1_{i}" for i in range(1, 7)]


def _vtr(arm, k, beta, d, delta, w, w_obj=None, p_ee=(0.5, 0.2, 0.1)):
    return ArmStateView(stamp_ns=k * 10 * MS, seq=k, arm=arm, beta=list(beta), beta_used=list(beta), w=list(w),
                    w_obj=list(w_obj if w_obj is not None else w), d=list(d), delta=list(delta), radii=[0.1] * 3,
                    axes=[[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]], p_ee=list(p_ee), J=[[0.0] * 6] * 3,
                    joint_names=JOINTS6, q=[0.0] * 6)


def _weight(beta, d, delta):
    return [min(1.0, max(0.0, (b - (dd - dl)) / (2 * dl))) if dl > 0 else 1.0
            for b, dd, dl in zip(beta, d, delta, strict=True)]


def synthetic(inp: str = "force"):
    """(items for write_mcap, the raw per-tick values the messages were made from)."""
    items = []
    raw = {"t": [], "pelvis": [], "beta": [], "lo": [], "hi": [], "f": [], "cp": [], "ee": [], "buttons": [],
           "beta_r": []}
    for k in range(N):
        t = k * DT
        s = k * 10 * MS
        log = T0 + k * 1000
        px = 0.2 * t if t <= 1.5 else 0.3 - 0.2 * (t - 1.5)
        pelvis = [px, 0.05 * math.sin(t), 0.9]
        items.append((log, "state/joints", JointState(
            stamp_ns=s, seq=k, names=["torso_yaw"], q=[0.0], dq=[0.0], pelvis_pos=pelvis,
            pelvis_quat=[1.0, 0.0, 0.0, 0.0], pelvis_lin_vel=[0.0] * 3, pelvis_ang_vel=[0.0] * 3)))
        bx = 0.3 - 0.2 * t / 1.5 if t <= 1.5 else 0.1 + 0.2 * (t - 1.5) / 1.5
        beta = [bx, 0.27, 0.38 - 0.1 * t]
        d = [0.16, 0.16, 0.16] if t < 2.0 else [0.2, 0.16, 0.3]  # a params change at 2 s
        delta = [0.04, 0.04, 0.04]
        w = _weight(beta, d, delta)
        beta_r = [0.25 + 0.05 * math.cos(3 * t), 0.2 - 0.02 * t, 0.35]
        w_r = _weight(beta_r, [0.16] * 3, delta)
        w_obj = [min(a, b) for a, b in zip(w, w_r, strict=True)]
        items.append((log + 1, "vtr/left", _vtr("left", k, beta, d, delta, w, w_obj)))
        items.append((log + 2, "vtr/right", _vtr("right", k, beta_r, [0.16] * 3, delta, w_r, w_obj)))
        cp = "base" if (1.0 <= t < 1.5 or 2.0 <= t < 2.5) else "ee"
        f = [20 * math.sin(t), 10.0, -5.0 * t]
        items.append((log + 3, "operator/left/force", OperatorForce(stamp_ns=s, seq=k, arm="left", f=f,
                                                                    control_point=cp, input=inp)))
        if k == 50:  # the sim re-published a tick and the operator answered again: the first one counts
            items.append((log + 4, "operator/left/force", OperatorForce(stamp_ns=s, seq=k + 1000, arm="left",
                                                                        f=f, control_point="base")))
        xd = [0.1 * math.sin(t), 0.05, 0.0]
        scaled_f = [wi * fi for wi, fi in zip(w, f, strict=True)]
        wl = w_obj if inp == "object" else w
        items.append((log + 5, "cmd/arm/left", ArmCommand(
            stamp_ns=s, seq=k, arm="left", names=JOINTS6, q_ref=[0.0] * 6, qd_ref=[0.0] * 6, f_in=f,
            f_arm=scaled_f, xd_in=xd if inp != "force" else [0.0] * 3,
            xd_arm=[a * b for a, b in zip(wl, xd, strict=True)] if inp != "force" else [0.0] * 3, w=wl, input=inp)))
        items.append((log + 6, "cmd/arm/right", ArmCommand(
            stamp_ns=s, seq=k, arm="right", names=JOINTS6, q_ref=[0.0] * 6, qd_ref=[0.0] * 6,
            xd_in=xd if inp == "object" else [0.0] * 3,
            xd_arm=[a * b for a, b in zip(w_obj, xd, strict=True)] if inp == "object" else [0.0] * 3,
            input="object" if inp == "object" else "none")))
        nu_l = [0.02 * (1 - wi) * fi for wi, fi in zip(w, f, strict=True)]
        items.append((log + 7, "cmd/base", BaseCommand(stamp_ns=s, seq=k, v=nu_l, nu=nu_l,
                                                       nu_arm={"left": nu_l, "right": [0.0] * 3})))
        if k % 2 == 0:
            b = [False, 1.0 <= t < 1.2 or 2.0 <= t < 2.1, t < 0.1]
            ee = [0.5 + 0.1 * math.cos(t), 0.2 + 0.1 * math.sin(t), 1.0]
            items.append((log + 8, "state/scene", SceneState(
                stamp_ns=s, seq=k // 2, box_pos=[2.0, 0, 0.5], box_quat=[1.0, 0, 0, 0], buttons=b,
                button_force=[5.0 if x else 0.0 for x in b], ee_pos={"left": ee, "right": [0.5, -0.2, 1.0]})))
            raw["ee"].append(ee)
            raw["buttons"].append((t, b))
        if k % 10 == 0:
            items.append((log + 9, "mode", ModeState(stamp_ns=s, seq=k // 10, mode="shared",
                                                     control_point={"left": cp, "right": "ee"}, switches=0)))
        raw["t"].append(t)
        raw["pelvis"].append(pelvis)
        raw["beta"].append(beta)
        raw["beta_r"].append(beta_r)
        raw["lo"].append([a - b for a, b in zip(d, delta, strict=True)])
        raw["hi"].append([a + b for a, b in zip(d, delta, strict=True)])
        raw["f"].append(f)
        raw["cp"].append(cp)
    return items, raw


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    d = tmp_path_factory.mktemp("synth")
    items, raw = synthetic()
    return write_mcap(d / "s.mcap", items, GRAPH), raw


def _path(points) -> float:
    return sum(math.dist(a, b) for a, b in zip(points, points[1:], strict=False))


def test_metrics_equal_values_computed_from_the_raw_messages(synth, tmp_path):
    p, raw = synth
    out = tmp_path / "rep"
    r = subprocess.run([sys.executable, "-m", "locoman.cli", "report", str(p), "--out", str(out)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    s = json.loads((out / "summary.json").read_text())
    assert (out / "summary.txt").read_text().strip() in r.stdout  # the same table on stdout
    assert s["duration_s"] == pytest.approx(3.0) and s["ticks"] == N
    assert s["clock"] == "lockstep" and s["mode"] == "shared"
    # switches: each change of the control point (from "ee"); the duplicate of tick 50 does not count
    cps = ["ee"] + raw["cp"]
    sw_t = [raw["t"][i] for i in range(N) if cps[i + 1] != cps[i]]
    assert s["switches"] == len(sw_t) == 4
    assert s["switch_times_s"]["left"] == pytest.approx(sw_t)
    assert s["switch_times_s"]["left"] == pytest.approx([1.0, 1.5, 2.0, 2.5])
    # time below d - Delta / d + Delta per axis: each sample holds for one period here (uniform ticks)
    la = s["arms"]["left"]
    beta, lo, hi = np.array(raw["beta"]), np.array(raw["lo"]), np.array(raw["hi"])
    for i in range(3):
        assert la["time_below_lower_s"][i] == pytest.approx(DT * sum(beta[k, i] < lo[k, i] for k in range(N)))
        assert la["time_below_upper_s"][i] == pytest.approx(DT * sum(beta[k, i] < hi[k, i] for k in range(N)))
        assert la["min_beta"][i] == min(b[i] for b in raw["beta"])
    assert la["time_below_lower_s"][0] == pytest.approx(0.3) and la["time_below_lower_s"][1] == 0.0  # not vacuous
    assert la["time_below_lower_s"][2] > 0  # from 2 s on, the raised d_z
    assert la["min_beta_t_s"][0] == pytest.approx(1.5)
    assert s["arms"]["right"]["min_beta"] == [min(b[i] for b in raw["beta_r"]) for i in range(3)]
    assert la["input"] == "force" and s["arms"]["right"]["input"] == "none"
    # path lengths
    assert s["base_path_m"] == pytest.approx(_path([q[:2] for q in raw["pelvis"]]), rel=1e-12)  # floor plane
    assert s["pelvis_path_m"] == pytest.approx(_path(raw["pelvis"]), rel=1e-12)
    assert s["base_path_m"] == pytest.approx(0.6, abs=0.01)  # 0.3 m out and back, a little y wiggle
    assert la["hand_path_m"] == pytest.approx(_path(raw["ee"]), rel=1e-12)
    assert la["hand_path_source"] == "state/scene ee_pos"
    assert s["arms"]["right"]["hand_path_m"] == 0.0
    # buttons: rising edges (pressed in the first sample counts)
    b = s["buttons"]
    assert b["count"] == 3 and b["pressed"] == [1, 2] and b["presses"] == [0, 2, 1] and not b["all_pressed"]
    assert b["first_press_s"][1] == pytest.approx(1.0) and b["first_press_s"][2] == 0.0
    assert sorted(s["figures"]) == ["arm_left.png", "arm_right.png", "timeline.png"]
    for name in s["figures"]:
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "time below d - Delta [s]" in r.stdout and "4 control-point switches" in r.stdout


def test_commit_in_the_summary_and_a_note_when_it_is_not_the_running_codes(synth):
    p, _ = synth
    s = read_session(p)
    s.metadata["locoman.session"]["software_commit"] = software_commit()
    m = metrics(s)
    assert m["software_commit"] == software_commit() and not any("commit" in n for n in m["notes"])
    s.metadata["locoman.session"]["software_commit"] = "f" * 40 + "-dirty"
    m = metrics(s)
    assert m["software_commit"] == "f" * 40 + "-dirty"
    notes = [n for n in m["notes"] if "commit" in n]
    assert len(notes) == 1 and notes[0].startswith(f"recorded with commit {'f' * 40}-dirty")
    txt = format_summary(m | {"figures": []})
    assert f"commit {'f' * 40}-dirty" in txt and "note         recorded with commit" in txt


def test_arm_figure_has_the_fig7_layout(synth):
    p, raw = synth
    sess = read_session(p)
    arms = arm_data(sess)
    base = once_per_stamp(sess.msgs("cmd/base"))
    fig = arm_figure(sess, arms["left"], base)
    axs = np.array(fig.axes).reshape(5, 3)
    assert "Fig. 7" in fig._suptitle.get_text()
    t = np.array(raw["t"])
    for i in range(3):
        top = axs[0, i]
        lines = top.get_lines()
        assert len(lines) == 4  # beta and the three dotted thresholds
        np.testing.assert_allclose(lines[0].get_xdata(), t)
        np.testing.assert_allclose(lines[0].get_ydata(), np.array(raw["beta"])[:, i])
        assert [ln.get_linestyle() for ln in lines[1:]] == [":"] * 3
        lo, hi = np.array(raw["lo"])[:, i], np.array(raw["hi"])[:, i]
        np.testing.assert_allclose(lines[1].get_ydata(), lo)
        np.testing.assert_allclose(lines[2].get_ydata(), (lo + hi) / 2)
        np.testing.assert_allclose(lines[3].get_ydata(), hi)
        shaded = any(np.array(raw["beta"])[:, i] < hi)
        for r in range(5):  # the shading (beta < d + Delta) is in every row of that column
            assert bool(axs[r, i].collections) == shaded
        # rows 3-5: operator force, W f, nu of this arm
        np.testing.assert_allclose(axs[2, i].get_lines()[0].get_ydata(), np.array(raw["f"])[:, i])
        w = np.array([m.w[i] for m in once_per_stamp(sess.msgs("vtr/left"))])
        np.testing.assert_allclose(axs[1, i].get_lines()[0].get_ydata(), w)
        np.testing.assert_allclose(axs[3, i].get_lines()[0].get_ydata(), w * np.array(raw["f"])[:, i])
        np.testing.assert_allclose(axs[4, i].get_lines()[0].get_ydata(),
                                   0.02 * (1 - w) * np.array(raw["f"])[:, i])
    assert not any(axs[0, 1].collections)  # beta_y = 0.27 stays above d + Delta = 0.2


def test_timeline_marks_every_switch_and_the_base_control_point(synth):
    p, raw = synth
    sess = read_session(p)
    arms = arm_data(sess)
    fig = timeline_figure(sess, arms, metrics(sess))
    (ax,) = fig.axes
    lines = ax.get_lines()
    np.testing.assert_allclose(lines[0].get_ydata(), np.linalg.norm(np.array(raw["f"]), axis=1))  # |f|
    vlines = [ln for ln in lines if len(ln.get_xdata()) == 2 and ln.get_xdata()[0] == ln.get_xdata()[1]]
    assert sorted(ln.get_xdata()[0] for ln in vlines) == pytest.approx([1.0, 1.5, 2.0, 2.5])
    assert len(ax.collections) == 1  # the time with the control point on the base


@pytest.mark.parametrize("inp, fig_no", [("velocity", "Fig. 9"), ("object", "Fig. 11")])
def test_velocity_and_object_inputs(tmp_path, inp, fig_no):
    items, raw = synthetic(inp)
    p = write_mcap(tmp_path / "s.mcap", items, GRAPH)
    sess = read_session(p)
    s, files = write_report(sess, tmp_path / "rep")
    assert s["arms"]["left"]["input"] == inp
    arms = arm_data(sess)
    fig = arm_figure(sess, arms["left"], once_per_stamp(sess.msgs("cmd/base")))
    assert fig_no in fig._suptitle.get_text()
    axs = np.array(fig.axes).reshape(5, 3)
    xd = np.array([[0.1 * math.sin(t), 0.05, 0.0] for t in raw["t"]])
    np.testing.assert_allclose(axs[2, 0].get_lines()[0].get_ydata(), xd[:, 0])  # the velocity, not the force
    assert "ẋ*" in axs[2, 0].get_ylabel()
    if inp == "object":
        assert "object.png" in s["figures"] and s["arms"]["right"]["input"] == "object"
        ofig = object_figure(sess, arms, once_per_stamp(sess.msgs("cmd/base")))
        oaxs = np.array(ofig.axes).reshape(5, 3)
        worse = np.minimum(np.array(raw["beta"]), np.array(raw["beta_r"]))  # per axis, at each instant
        for i in range(3):
            np.testing.assert_allclose(oaxs[0, i].get_lines()[0].get_ydata(), worse[:, i])
        assert (tmp_path / "rep" / "object.png").is_file()
    else:
        assert "object.png" not in s["figures"]


def test_hand_path_from_vtr_when_the_scene_has_no_ee_pos(tmp_path):
    """p_ee (torso_2) taken into the world with the joint state: at home with a fixed pelvis, the world
    path equals the torso_2 path (torso_2 does not move)."""
    from locoman.core import model as rm

    home = rm.home_q()
    names = list(home)
    items = []
    pts = []
    for k in range(20):
        s = k * 10 * MS
        items.append((T0 + k * 10, "state/joints", JointState(
            stamp_ns=s, seq=k, names=names, q=[home[n] for n in names], dq=[0.0] * len(names),
            pelvis_pos=[0.0, 0.0, rm.home_pelvis_height()], pelvis_quat=[1.0, 0.0, 0.0, 0.0],
            pelvis_lin_vel=[0.0] * 3, pelvis_ang_vel=[0.0] * 3)))
        p = [0.5 + 0.01 * k, 0.2, 0.1 + 0.005 * k]
        pts.append(p)
        items.append((T0 + k * 10 + 1, "vtr/left", _vtr("left", k, [0.3] * 3, [0.16] * 3, [0.04] * 3, [1.0] * 3,
                                                          p_ee=p)))
    s = metrics(read_session(write_mcap(tmp_path / "s.mcap", items, GRAPH)))
    assert s["arms"]["left"]["hand_path_source"] == "vtr p_ee in world"
    assert s["arms"]["left"]["hand_path_m"] == pytest.approx(_path(pts), rel=1e-9)


# ---- a real session --------------------------------------------------------------------------------------
def _raw(path):
    """Every message of the file as (stream, JSON object), read without locoman."""
    out: dict[str, list] = {}
    with open(path, "rb") as f:
        for _, ch, m in make_reader(f).iter_messages(log_time_order=True):
            stream = ch.topic.split("/", 2)[2]
            out.setdefault(stream, []).append(json.loads(m.data))
    return out


def _first_per_stamp(objs):
    seen = {}
    for o in objs:
        seen.setdefault(o["stamp_ns"], o)
    return [seen[k] for k in sorted(seen)]


def test_report_of_a_recorded_session(tmp_path):
    f = tmp_path / "operator.jsonl"
    rows = [(0.0, [0.15, 0.0, 0.05], "ee"), (0.8, [0.1, 0.1, 0.0], "base"), (1.2, [0.12, -0.05, 0.0], "ee")]
    f.write_text("\n".join(json.dumps({"t": t, "arm": "left", "r": r, "control_point": cp}) for t, r, cp in rows))
    rec = tmp_path / "session.mcap"
    ov = {"clock": "lockstep", "rate_hz": 1000.0, "ingest": {"source": "file", "file": str(f), "loop": False},
          "sim": {"duration_s": 1.5}, "recorder": {"out": str(rec)},  # (1 kHz: the counts below)
          # high x thresholds, so the base takes part within the short push
          "vtr": {"thresholds": {"left": {"d": [0.24, 0.16, 0.16], "delta": [0.02, 0.04, 0.04]}}}}
    with Graph(ov, enable=("recorder",), disable=("panel",), paused=True) as g:
        g.go()
        wait_for(lambda: g.proc("sim").poll() is not None, 240, "the sim to finish its 1.5 s")
    assert rec.is_file()
    out = tmp_path / "rep"
    r = subprocess.run([sys.executable, "-m", "locoman.cli", "report", str(rec), "--out", str(out)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    s = json.loads((out / "summary.json").read_text())
    raw = _raw(rec)
    js = _first_per_stamp(raw["state/joints"])
    assert s["ticks"] == len(js) == 1501
    assert s["duration_s"] == pytest.approx((js[-1]["stamp_ns"] - js[0]["stamp_ns"]) / 1e9) == pytest.approx(1.5)
    assert s["base_path_m"] == pytest.approx(_path([m["pelvis_pos"][:2] for m in js]), rel=1e-9)  # floor plane
    assert s["pelvis_path_m"] == pytest.approx(_path([m["pelvis_pos"] for m in js]), rel=1e-9)
    assert s["base_path_m"] > 0.01  # the base took part
    fo = _first_per_stamp(raw["operator/left/force"])
    cps = ["ee"] + [m["control_point"] for m in fo]
    assert s["switches"] == sum(a != b for a, b in zip(cps, cps[1:], strict=False)) == 2
    # `vtr` carries both arms: the left arm's part of each, read without locoman
    vl = [{"stamp_ns": m["stamp_ns"], **m["arms"]["left"]} for m in _first_per_stamp(raw["vtr"])]
    dt = 1e-3
    for i in range(3):
        beta = [m["beta_used"][i] for m in vl]
        lo = [m["d"][i] - m["delta"][i] for m in vl]
        hi = [m["d"][i] + m["delta"][i] for m in vl]
        durs = [(b["stamp_ns"] - a["stamp_ns"]) / 1e9 for a, b in zip(vl, vl[1:], strict=False)] + [dt]
        assert s["arms"]["left"]["time_below_lower_s"][i] == pytest.approx(
            sum(d for d, b, x in zip(durs, beta, lo, strict=False) if b < x), abs=1e-9)
        assert s["arms"]["left"]["time_below_upper_s"][i] == pytest.approx(
            sum(d for d, b, x in zip(durs, beta, hi, strict=False) if b < x), abs=1e-9)
        assert s["arms"]["left"]["min_beta"][i] == min(m["beta"][i] for m in vl)
    assert s["arms"]["left"]["time_below_upper_s"][0] > 0.5
    sc = _first_per_stamp(raw["state/scene"])
    assert s["arms"]["left"]["hand_path_m"] == pytest.approx(_path([m["ee_pos"]["left"] for m in sc]), rel=1e-9)
    assert s["arms"]["left"]["hand_path_m"] > 0.05
    presses = []
    for i in range(len(sc[0]["buttons"])):
        seq = [m["buttons"][i] for m in sc]
        presses.append(sum(1 for a, b in zip([False, *seq], seq, strict=False) if b and not a))
    assert s["buttons"]["presses"] == presses
    assert s["arms"]["left"]["input"] == "force"
    assert s["software_commit"] == software_commit()  # recorded by this checkout's code: no commit note
    assert not any("commit" in n for n in s["notes"])
    assert {"arm_left.png", "arm_right.png", "timeline.png"} <= set(s["figures"])
    for name in s["figures"]:
        assert (out / name).stat().st_size > 20_000


def test_report_and_eval_count_the_same_numbers_for_the_same_recording(synth, tmp_path):
    """One definition per number (locoman.sessions.metrics): the report's summary and the evaluation's row of one
    recording (its judge undecided: the whole session) agree on the base path, the effort, the minimum VTR and
    the time below d - Delta, and the two printed tables show them."""
    from locoman.eval.judges import Judge
    from locoman.eval.runner import metrics as eval_metrics
    from locoman.eval.table import format_table, summarise
    from locoman.sessions.report import format_summary
    from locoman.sessions.report import metrics as report_metrics

    p, raw = synth
    sess = read_session(p)
    rep = report_metrics(sess)
    row = eval_metrics(sess, None, sess.graph, Judge())
    for k in ("base_path_m", "effort_Ns", "beta_min", "below_s", "input_starts", "dead_s", "w_swings"):
        assert rep[k] == row[k], k
    assert row["below_s"] == rep["arms"]["left"]["time_below_lower_s"]  # one driven arm: its own time below
    assert row["below_s"][0] == pytest.approx(0.3)  # not vacuous
    assert row["base_path_m"] == pytest.approx(0.6, abs=0.01)
    table = format_table(summarise([{"scenario": "s", "mode": "shared", "seed": 0, **row}]))
    summary = format_summary(rep)
    assert f"{row['base_path_m']:.2f}" in table and f"{rep['base_path_m']:.4f} m in the floor plane" in summary
    below = "/".join(f"{x:.1f}" for x in row["below_s"])
    assert below in table and "/".join(f"{x:.3f}" for x in rep["below_s"]) in summary
