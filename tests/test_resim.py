"""`locoman resim`: a session recorded from a lockstep graph (with params changed while it ran) is re-simulated
in a fresh lockstep graph fed with the recorded operator input: the re-simulation reproduces the recording
(within 1e-6 rad; exactly, here), two re-simulations are identical, and a what-if (--set thresholds) writes
a new MCAP with the new thresholds. Plus the pure parts: params diffs, the feed plan, the comparison."""

from __future__ import annotations

import json
import subprocess
import sys

import msgspec
import pytest
from graphs import Graph, wait_for
from test_session_reader import GRAPH, T0, force, joints, write_mcap

from locoman.schemas.config import CONTROL_RATE_HZ
from locoman.schemas.messages import CartesianVelocity, JointState, OperatorForce, ParamsApplied
from locoman.sessions.compare import compare, format_comparison, max_deviation
from locoman.sessions.reader import read_session
from locoman.sessions.resim import Resim, diff, params_changes, plan, prune, resim_graph, resimulate
from locoman.version import commit_note, software_commit

MS = 1_000_000
RUNNING = {"sim", "vtr", "arm", "base"}
VTR_CHANGE = {"thresholds": {"left": {"d": [0.2, 0.2, 0.2], "delta": [0.05, 0.05, 0.05]}}}
CONTROL = ("state/joints", "state/scene", "vtr/*", "cmd/arm/*", "cmd/base", "operator/*/force", "mode",
           "params/*/applied")


def cli(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "locoman.cli", *args], capture_output=True, text=True,
                          timeout=timeout)


class _Stamp(msgspec.Struct):
    stamp_ns: int


# ---- the pure parts --------------------------------------------------------------------------------------
def test_diff_and_prune():
    old = {"a": 1, "t": {"left": {"d": [1, 2, 3], "delta": [0, 0, 0]}, "right": {"d": [1, 1, 1]}}, "s": "x"}
    new = {"a": 1, "t": {"left": {"d": [1, 2, 4], "delta": [0, 0, 0]}, "right": {"d": [1, 1, 1]}}, "s": "y"}
    assert diff(old, new) == {"t": {"left": {"d": [1, 2, 4]}}, "s": "y"}
    assert diff(new, new) == {}
    ch, dropped = prune(diff(old, new), {"t": {"left": {"d": [9, 9, 9]}}})
    assert ch == {"s": "y"} and dropped == ["t.left.d"]
    ch, dropped = prune({"t": {"left": {"d": [1], "delta": [2]}}}, {"t": {"left": {"d": [9]}}})
    assert ch == {"t": {"left": {"delta": [2]}}} and dropped == ["t.left.d"]
    ch, dropped = prune({"t": {"left": {"d": [1]}}}, {"t": 5})  # a --set of a whole section
    assert ch == {} and dropped == ["t.left.d"]


def _applied(svc, k, seq, params, log):
    return (T0 + log, f"params/{svc}/applied", ParamsApplied(service=svc, stamp_ns=k * MS, seq=seq, params=params))


def test_params_changes_are_diffs_at_their_stamps(tmp_path):
    vtr0 = GRAPH["vtr"]
    vtr1 = json.loads(json.dumps(vtr0))
    vtr1["thresholds"]["left"] = {"d": [0.2] * 3, "delta": [0.05] * 3}
    sim0 = GRAPH["sim"]
    items = [(T0 + k * 1000 + 500, "state/joints", joints(k)) for k in range(10)]
    items += [
        _applied("vtr", 0, 0, vtr0, 0),  # the initial params: no change
        _applied("sim", 0, 0, sim0, 1),
        _applied("sim", 0, 1, sim0 | {"paused": False}, 2),  # the resim's own field: dropped
        _applied("arm_left", 0, 0, GRAPH["arm"] | {"K": 7.0}, 3),  # before the first tick; a recording made
        # when each arm had a service: its change goes to the one arm service
        _applied("vtr", 4, 1, vtr1, 4800),
        _applied("sim", 6, 2, sim0 | {"paused": False, "base_v_max": 0.5}, 6800),
        _applied("ingest", 6, 1, GRAPH["ingest"] | {"k_cam": 100.0}, 6900),  # ingest does not run in a resim
    ]
    items.sort(key=lambda x: x[0])
    s = read_session(write_mcap(tmp_path / "s.mcap", items, GRAPH))
    ch, notes = params_changes(s, {}, RUNNING)
    got = [(c.service, c.stamp_ns // MS, c.params, c.before_start) for c in ch]
    assert got == [("arm", 0, {"K": 7.0}, True),
                   ("vtr", 4, {"thresholds": {"left": {"d": [0.2] * 3, "delta": [0.05] * 3}}}, False),
                   ("sim", 6, {"base_v_max": 0.5}, False)]
    assert notes == ["params/arm_left (recorded) applied to arm, the service that took its place"]
    # a --set of the same field wins: the recorded change of it is dropped (and said)
    ch, notes = params_changes(s, {"vtr": {"thresholds": {"left": {"d": [0.3] * 3}}}}, RUNNING)
    assert [(c.service, c.params) for c in ch if c.service == "vtr"] == [
        ("vtr", {"thresholds": {"left": {"delta": [0.05] * 3}}})]
    assert any("kept the --set value of thresholds.left.d" in n for n in notes)


def test_plan_keeps_the_first_message_per_stamp_and_sends_velocities_before_the_force(tmp_path):
    vel = CartesianVelocity(stamp_ns=1 * MS, seq=0, v=[0.1, 0.0, 0.0])
    f1 = OperatorForce(stamp_ns=1 * MS, seq=1, arm="left", f=[1.0, 0, 0], input="velocity")
    f1_again = OperatorForce(stamp_ns=1 * MS, seq=2, arm="left", f=[9.0, 0, 0], input="velocity")
    items = [(T0, "state/joints", joints(0)), (T0 + 1, "operator/left/force", force(0)),
             (T0 + 10, "state/joints", joints(1)), (T0 + 11, "operator/left/force", f1),
             (T0 + 12, "operator/left/velocity", vel), (T0 + 13, "operator/left/force", f1_again),
             (T0 + 14, "estop", {"engaged": True, "source": "test", "reason": "", "seq": 0, "t_pub_ns": 0})]
    items.insert(2, (T0 + 5, "estop/operator", {"engaged": True, "source": "panel", "reason": "", "seq": 0,
                                                "t_pub_ns": 0}))
    s = read_session(write_mcap(tmp_path / "s.mcap", items, GRAPH))
    p = plan(s)
    assert p.stamps == [0, MS]
    assert [(st, m.seq) for st, m in p.by_stamp[MS]] == [("operator/left/velocity", 0), ("operator/left/force", 1)]
    assert p.required == ("left",)
    # each at the newest tick when it was received, in the order received, to go out on its own key
    assert p.estops_before == [] and [(st, m.source) for st, m in p.estops[0]] == [("estop/operator", "panel")]
    assert [(st, m.source, m.engaged) for st, m in p.estops[MS]] == [("estop", "test", True)]


def test_ticks_without_a_recorded_force_hold_the_previous_one(tmp_path):
    """A session recorded in real time has no force at some ticks: the previous one is sent again (restamped);
    before the first one, a zero force without tracking."""
    items = [(T0 + k, "state/joints", joints(k)) for k in range(6)]
    items += [(T0 + 100 + k, "operator/left/force", force(k)) for k in (2, 3, 5)]
    s = read_session(write_mcap(tmp_path / "s.mcap", items, GRAPH | {"clock": "realtime"}))
    r = Resim(s)
    assert any("recorded with clock = 'realtime'" in n for n in r.notes)
    sent = {k: r._next(k * MS) for k in range(6)}
    first = sent[0][0]
    assert first[0] == "operator/left/force" and first[2] == 0 and not first[1].tracking and first[1].f == [0.0] * 3
    assert [(m.seq, stamp) for _, m, stamp in sent[2]] == [(2, None)]  # recorded: sent as it is
    assert [(m.seq, stamp) for _, m, stamp in sent[4]] == [(3, 4 * MS)]  # held: tick 3's force, stamp 4
    assert [(m.seq, stamp) for _, m, stamp in sent[5]] == [(5, None)]
    assert (r.filled, r.held) == (2, 1)


def test_a_note_when_the_recording_was_made_by_other_code(tmp_path):
    """The recorder writes the git commit of its code (`software_commit`): resim says when it is not the
    running code's, and stays quiet when it is."""
    s = read_session(write_mcap(tmp_path / "s.mcap", [(T0 + k, "state/joints", joints(k)) for k in range(3)], GRAPH))
    s.metadata["locoman.session"]["software_commit"] = software_commit()
    assert s.commit == software_commit()
    assert not any("commit" in n for n in Resim(s).notes)
    other = "0123456789abcdef0123456789abcdef01234567"
    s.metadata["locoman.session"]["software_commit"] = other
    notes = [n for n in Resim(s).notes if "commit" in n]
    assert len(notes) == 1 and f"recorded with commit {other}" in notes[0] and "code has changed" in notes[0]
    del s.metadata["locoman.session"]["software_commit"]  # an older recording: unknown
    assert s.commit == ""
    assert any("does not say which commit" in n for n in Resim(s).notes) == (software_commit() != "")
    assert commit_note("a", "a") is None and commit_note("", "") is None
    assert "not a git checkout" in commit_note("a", "")


def test_a_session_whose_scene_file_is_gone_is_re_simulated_on_the_copy_it_carries(tmp_path):
    """An evaluation's sim runs on a patched scene in a temporary folder, removed after the run; resim rebuilds
    it from the model files the recorder attached (the sim failed to start: "Error opening file")."""
    import mujoco

    from locoman.eval.runner import patched_scene
    from locoman.robot_models import scene_xml

    scene = patched_scene(scene_xml("wheels"), {"impratio": "10"}, tmp_path / "locoman-scene-gone")
    att = {f"robot_models/{p.parent.name}/{p.name}": p.read_bytes()
           for p in (*sorted(scene_xml("wheels").parent.glob("*.xml")), scene)}
    graph = GRAPH | {"sim": {**GRAPH.get("sim", {}), "base": "wheels", "scene": str(scene)}}
    items = [(T0 + k, "state/joints", joints(k)) for k in range(3)]
    s = read_session(write_mcap(tmp_path / "s.mcap", items, graph, attachments=att))
    bare = read_session(write_mcap(tmp_path / "bare.mcap", items, graph))
    (tmp_path / "copy").mkdir()
    cfg, _ = resim_graph(s, {}, None, None, tmp_path / "copy")
    assert cfg["sim"]["scene"] == str(scene), "the recorded scene, while it is there"
    for f in scene.parent.iterdir():
        f.unlink()
    scene.parent.rmdir()
    cfg, _ = resim_graph(s, {}, None, None, tmp_path / "copy")
    got = cfg["sim"]["scene"]
    assert got == str(tmp_path / "copy" / scene.name)
    assert mujoco.MjModel.from_xml_path(got).opt.impratio == 10.0, "the patched scene, with its includes"
    assert resim_graph(s, {"sim": {"scene": "x.xml"}}, None, None, tmp_path / "c2")[0]["sim"]["scene"] == "x.xml"
    with pytest.raises(RuntimeError, match="carries no copy"):
        resim_graph(bare, {}, None, None, tmp_path / "c3")


def test_resim_graph_is_local_lockstep_paused_without_the_operator(tmp_path):
    s = read_session(write_mcap(tmp_path / "s.mcap", [(T0 + k, "state/joints", joints(k)) for k in range(2001)],
                                GRAPH | {"clock": "realtime"}))
    cfg, end = resim_graph(s, {"vtr": {"normalised": True}}, tmp_path / "new.mcap", None)
    assert cfg["clock"] == "lockstep" and cfg["sim"]["paused"] is True and cfg["vtr"]["normalised"] is True
    assert end == pytest.approx(2.0) and 1.999 < cfg["sim"]["duration_s"] < 2.0  # ends at the last stamp
    la = cfg["launch"]
    assert not la["ingest"]["enabled"] and not la["panel"]["enabled"] and la["recorder"]["enabled"]
    assert all(la[n]["enabled"] for n in ("router", "sim", "vtr", "arm", "base"))
    assert all(v["restart"] == "never" for v in la.values())
    assert cfg["recorder"]["out"] == str(tmp_path / "new.mcap")
    assert cfg["zenoh"]["connect"] == cfg["router"]["listen"] != GRAPH["router"]["listen"]
    cfg, end = resim_graph(s, {}, None, 0.5)
    assert not cfg["launch"]["recorder"]["enabled"] and end == pytest.approx(0.5)
    with pytest.raises(RuntimeError, match="lockstep"):
        resim_graph(s, {"clock": "realtime"}, None, None)


def test_compare_finds_the_largest_deviation_per_group():
    names = ["torso_yaw", "j_arm1_1", "j_arm2_3", "hip_pitch_1", "j_wheel_2"]

    def js(k, q, pos=(0.0, 0.0, 0.9), yaw_q=(1.0, 0.0, 0.0, 0.0)):
        return JointState(stamp_ns=k * MS, seq=k, names=names, q=q, dq=[0.0] * 5, pelvis_pos=list(pos),
                          pelvis_quat=list(yaw_q), pelvis_lin_vel=[0.0] * 3, pelvis_ang_vel=[0.0] * 3)

    a = [js(k, [0.0] * 5) for k in range(5)]
    b = [js(0, [0.0] * 5), js(1, [0.0, 1e-7, -3e-7, 0.0, 0.0]), js(2, [2e-8, 0.0, 0.0, 0.0, 5e-4], (0.001, 0, 0.9)),
         js(3, [0.0] * 5, yaw_q=(0.9999995, 0.0, 0.0, 0.001)), js(7, [1.0] * 5)]
    c = compare(a, b)
    g = c["groups"]
    assert (c["compared"], c["only_recorded"], c["only_resimulated"]) == (4, 1, 1)
    assert g["arms"]["max"] == pytest.approx(3e-7) and g["arms"]["joint"] == "j_arm2_3"
    assert g["arms"]["t_s"] == pytest.approx(0.001) and g["arms"]["n"] == 2
    assert g["torso"]["max"] == pytest.approx(2e-8)
    assert g["legs"]["max"] == pytest.approx(5e-4) and g["legs"]["joint"] == "j_wheel_2"
    assert g["base_pos"]["max"] == pytest.approx(1e-3)
    assert g["base_yaw"]["max"] == pytest.approx(0.002, rel=1e-3)
    assert max_deviation(c) == pytest.approx(0.002, rel=1e-3)  # the yaw (rad) is the largest
    assert "j_arm2_3" in format_comparison(c)
    same = compare(a, a)
    assert max_deviation(same) == 0.0 and same["compared"] == 5


def test_cli_refuses_an_existing_output_and_a_file_without_config(tmp_path):
    p = write_mcap(tmp_path / "s.mcap", [(T0, "state/joints", joints(0))], None)
    out = tmp_path / "exists.mcap"
    out.write_bytes(b"x")
    r = cli("resim", str(p), "--out", str(out))
    assert r.returncode == 2 and "exists" in r.stderr and out.read_bytes() == b"x"
    r = cli("resim", str(p))
    assert r.returncode == 2 and "no graph config" in r.stderr


# ---- a recorded session, re-simulated ------------------------------------------------------------------
@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """2 s of a lockstep graph: the hand pushed forward, the control point switched to the base and back,
    and params changed while it ran (vtr thresholds at ~0.5 s; arm, base and sim at ~1 s)."""
    d = tmp_path_factory.mktemp("resim")
    f = d / "operator.jsonl"
    rows = [(0.0, [0.15, 0.0, 0.05], "ee"), (1.2, [0.1, 0.1, 0.0], "base"), (1.6, [0.1, -0.05, 0.0], "ee")]
    f.write_text("\n".join(json.dumps({"t": t, "arm": "left", "r": r, "control_point": cp}) for t, r, cp in rows))
    rec = d / "session.mcap"
    ov = {"clock": "lockstep", "rate_hz": 1000.0, "ingest": {"source": "file", "file": str(f), "loop": False},
          "sim": {"duration_s": 2.0}, "recorder": {"out": str(rec)}}  # (1 kHz: the counts below)
    with Graph(ov, enable=("recorder",), disable=("panel",), paused=True) as g:
        js = g.collect("state/joints", _Stamp)
        g.go()
        wait_for(lambda: js.last() is not None and js.last().stamp_ns >= 500 * MS, 120, "0.5 s of sim time")
        g.params("vtr", VTR_CHANGE)
        wait_for(lambda: js.last().stamp_ns >= 1000 * MS, 120, "1 s of sim time")
        g.params("arm", {"K": 5.0})
        g.params("base", {"K_nu": [0.03, 0.03, 0.01]})
        g.params("sim", {"base_v_max": 0.8})
        wait_for(lambda: g.proc("sim").poll() is not None, 240, "the sim to finish its 2 s")
        assert g.proc("sim").returncode == 0
    assert rec.is_file()
    return rec


def assert_fed(fed: dict, recorded: dict) -> None:
    """The resim fed the recorded operator messages at their stamps and held the newest one on every tick in
    between (the recorded controllers held it too: ingest.rate_hz)."""
    assert recorded and set(recorded) <= set(fed)
    for k, m in fed.items():
        src = recorded[max(x for x in recorded if x <= k)]
        assert {**_strip(m), "stamp_ns": 0} == {**src, "stamp_ns": 0}, k


def _strip(m) -> dict:
    d = msgspec.to_builtins(m)
    for k in ("seq", "t_pub_ns", "origin_ns", "applied_arm_seq", "applied_base_seq"):
        d.pop(k, None)
    for part in d.get("arms", {}).values():  # a message of both arms (`cmd/arm`): each arm's origin
        part.pop("origin_ns", None)
    return d


def _changes(sess) -> list[tuple[str, int]]:
    """(service, stamp) of each params change while the sim ran (not the initial params, not the sim's
    unpausing at 0, which is each run's own)."""
    return sorted((m.service, m.stamp_ns) for ms in sess.matching("params/*/applied").values() for m in ms
                  if m.seq > 0 and m.service in RUNNING and not (m.service == "sim" and m.stamp_ns == 0))


def _streams(path) -> dict[str, dict[int, dict]]:
    s = read_session(path, CONTROL)
    return {n: {k: _strip(m) for k, m in s.by_stamp(n).items()} for n in s.streams if not n.startswith("params")}


def test_resim_reproduces_the_recording_and_two_resims_are_identical(recorded, tmp_path):
    src = read_session(recorded, ("state/joints", "params/*/applied"))
    n_ticks = len(src.by_stamp("state/joints"))
    assert n_ticks == 2001
    # 1: the command line, with a tolerance check and the JSON result
    r1 = cli("resim", str(recorded), "--out", str(tmp_path / "r1.mcap"), "--json", str(tmp_path / "r1.json"),
             "--tol", "1e-6")
    assert r1.returncode == 0, r1.stdout + r1.stderr
    j1 = json.loads((tmp_path / "r1.json").read_text())
    assert (j1["compared"], j1["only_recorded"], j1["only_resimulated"]) == (n_ticks, 0, 0)
    assert all(g["max"] <= 1e-6 for g in j1["groups"].values()), format_comparison(j1)
    # every recorded change was applied, at its stamp
    assert sorted((c["service"], c["stamp_ns"]) for c in j1["changes"]) == _changes(src)
    assert {s for s, _ in _changes(src)} == {"vtr", "arm", "base", "sim"}
    assert "arms" in r1.stdout and "max deviation" in r1.stdout
    # 2: in this process, recorded too
    r2 = resimulate(recorded, out=tmp_path / "r2.mcap")
    assert r2.comparison["compared"] == n_ticks and max_deviation(r2.comparison) <= 1e-6
    # the two re-simulations are identical: every control stream, every tick, exactly
    a, b = _streams(tmp_path / "r1.mcap"), _streams(tmp_path / "r2.mcap")
    assert set(a) == set(b) and {"state/joints", "vtr/left", "cmd/arm/left", "cmd/base"} <= set(a)
    for stream in a:
        assert a[stream] == b[stream], stream
    assert {k: _strip(m) for k, m in ((m.stamp_ns, m) for m in r2.new_joints)} == a["state/joints"]
    # and the params changes landed at the same stamps in both
    for p in ("r1.mcap", "r2.mcap"):
        assert _changes(read_session(tmp_path / p, ("params/*/applied",))) == _changes(src), p
    # the operator input fed is the recorded one
    rec = _streams(recorded)
    assert_fed(read_session(tmp_path / "r1.mcap", ("operator/left/force",)).by_stamp("operator/left/force"),
               rec["operator/left/force"])


def test_what_if_thresholds_write_a_new_session(recorded, tmp_path):
    out = tmp_path / "whatif.mcap"
    r = cli("resim", str(recorded), "--duration", "1.0", "--out", str(out),
            "--set", "vtr.thresholds.left.d=[0.3,0.3,0.3]", "--set", "vtr.thresholds.left.delta=[0.05,0.05,0.05]")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "kept the --set value of thresholds.left.d, thresholds.left.delta" in r.stdout  # the 0.5 s change
    s = read_session(out, ("vtr/left", "state/joints", "operator/left/force"))
    vl = s.by_stamp("vtr/left")
    assert max(vl) == 1000 * MS and len(vl) == 1001
    assert all(m.d == [0.3] * 3 and m.delta == [0.05] * 3 for m in vl.values())
    assert s.graph.vtr.thresholds["left"].d == [0.3] * 3  # the new session says what it ran with
    assert min(m.w[0] for m in vl.values()) < 1.0  # beta_x ~ 0.24 < d + Delta: the base takes a share at once
    # the same operator input, another outcome
    src = read_session(recorded, ("state/joints", "operator/left/force"))
    fa = {k: _strip(m) for k, m in src.by_stamp("operator/left/force").items() if k <= 1000 * MS}
    assert_fed(s.by_stamp("operator/left/force"), fa)
    c = compare([m for m in src.msgs("state/joints") if m.stamp_ns <= 1000 * MS], s.msgs("state/joints"))
    assert c["compared"] == 1001 and c["groups"]["arms"]["max"] > 1e-3 and c["groups"]["base_pos"]["max"] > 1e-3


def test_a_default_graph_session_in_lockstep_is_re_simulated_exactly(tmp_path):
    """The default graph (the scripted operator at its 100 Hz, the recorder on), launched in lockstep as a user
    would (`locoman launch --set clock=lockstep --duration 1`): the operator is there from the first tick (the
    launcher starts the clock only once every service is up), so the re-simulation reproduces every control
    stream at every tick exactly, not merely within a tolerance."""
    rec = tmp_path / "default.mcap"
    with Graph({"clock": "lockstep", "sim": {"duration_s": 1.0}, "recorder": {"out": str(rec)}},
               enable=("recorder", "ingest"), disable=("panel",)) as g:
        wait_for(lambda: g.proc("sim").poll() is not None, 240, "the sim to finish its 1 s")
        assert g.proc("sim").returncode == 0
    src = _streams(rec)
    assert min(src["operator/left/force"]) == 0, "the operator's input from tick 0"
    out = tmp_path / "resim.mcap"
    r = resimulate(rec, out=out)
    assert r.comparison["compared"] == len(src["state/joints"]) == round(CONTROL_RATE_HZ) + 1  # 1 s at the default rate
    assert max_deviation(r.comparison) == 0.0, format_comparison(r.comparison)
    new = _streams(out)
    for stream in ("state/joints", "state/scene", "vtr/left", "vtr/right", "cmd/arm/left", "cmd/arm/right",
                   "cmd/base"):
        assert new[stream] == src[stream], stream
