"""`locoman export --foxglove`: a recording written here from the real MuJoCo sim core (SimCore, wheels base,
stepped in-process with a moving arm and a driven base), exported, then read back with the mcap reader and
decoded with the official Foxglove protobuf schemas (`foxglove-schemas-protobuf`, independent of the SDK
that wrote them). Checks: every added message decodes with the schema its channel names and has no field
that schema lacks; the transforms form one tree rooted at `world`; the link poses composed down that tree
equal the sim's own MuJoCo body poses at the same tick to 1e-9; the overlays are the panel's; the original
channels, metadata and attachments are copied unchanged."""

from __future__ import annotations

import shutil
import subprocess
import sys

import msgspec
import mujoco
import numpy as np
import pytest
from google.protobuf.unknown_fields import UnknownFieldSet
from mcap.reader import make_reader
from test_report import _vtr
from test_session_reader import T0, write_mcap

from locoman.core.frames import quat_to_rotation
from locoman.foxglove_view.entities import GEOMETRY, OVERLAYS, PRESSED_RGBA, TRANSFORMS, WORLD
from locoman.foxglove_view.render import official_class
from locoman.panel import overlays as ov
from locoman.schemas.config import GraphConfig, PanelConfig, SimConfig, to_dict
from locoman.schemas.messages import BaseCommand, JointState, OperatorForce, SceneState
from locoman.sessions.reader import read_session
from locoman.sim.core import SimCore

DT = 0.002  # [s] 500 Hz
N = 150  # ticks: 0.3 s
MS = 1_000_000
ADDED = (TRANSFORMS, GEOMETRY, OVERLAYS)



def _no_unknown(msg) -> None:
    """No field anywhere in `msg` that its schema does not define."""
    assert len(UnknownFieldSet(msg)) == 0, type(msg).__name__
    for fd, v in msg.ListFields():
        if fd.message_type is None:
            continue
        for sub in (v if fd.is_repeated else [v]):
            _no_unknown(sub)


@pytest.fixture(scope="module")
def rec(tmp_path_factory):
    """A session from the sim core: (recording path, {stamp: (xpos, xquat) of every body}, graph, model)."""
    d = tmp_path_factory.mktemp("fox")
    graph = GraphConfig(rate_hz=1 / DT)
    core = SimCore(SimConfig(), DT)
    arm0 = core.arm["left"].q_ref.copy()
    items, truth = [], {}
    for k in range(N):
        s = core.stamp_ns
        log = T0 + k * 997_000  # wall receive times, not the sim's
        q = arm0 + np.array([0.4, -0.3, 0.2, 0.5, 0.3, -0.4]) * np.sin(np.pi * k / N)
        core.set_arm("left", q, np.zeros(6), s, k)
        core.set_base(np.array([0.3, 0.1, 0.0]), 0.4, s, k)
        js = core.joint_state()
        mujoco.mj_kinematics(core.m, core.d)
        truth[s] = (core.d.xpos.copy(), core.d.xquat.copy())
        items.append((log, "state/joints", JointState(stamp_ns=s, seq=k, **js)))
        if k % 5 == 0:
            sc = core.scene_state()
            sc["buttons"] = [k >= N // 2, False, False]  # a press half-way (the sim's would need the hand there)
            items.append((log + 1, "state/scene", SceneState(stamp_ns=s, seq=k // 5, **sc)))
        beta = [0.3 - 0.001 * k, 0.2, 0.1]
        items.append((log + 2, "vtr/left", _vtr("left", k, beta, [0.16, 0.16, 0.16], [0.04] * 3, [1.0, 0.9, 0.0])))
        items.append((log + 3, "operator/left/force", OperatorForce(stamp_ns=s, seq=k, arm="left",
                                                                    f=[20.0, -10.0, 5.0])))
        items.append((log + 4, "cmd/base", BaseCommand(stamp_ns=s, seq=k, v=[0.3, 0.1, 0.0], wz=0.4)))
        core.step()
    path = write_mcap(d / "session.mcap", items, to_dict(graph))
    return path, truth, graph, core.m


@pytest.fixture(scope="module")
def exported(rec, tmp_path_factory):
    out = tmp_path_factory.mktemp("foxout") / "fox.mcap"
    r = subprocess.run([sys.executable, "-m", "locoman.cli", "export", str(rec[0]), "--foxglove", str(out),
                        "--rate", "50"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert f"wrote {out}" in r.stdout
    return out


def _read(path):
    """{topic: [(log_time, publish_time, sequence, data)]}, {topic: (encoding, schema name, schema encoding,
    schema data, channel metadata)}, metadata, attachments."""
    msgs, chans = {}, {}
    with open(path, "rb") as f:
        rd = make_reader(f)
        for sch, ch, m in rd.iter_messages(log_time_order=False):
            chans[ch.topic] = (ch.message_encoding, sch.name if sch else "", sch.encoding if sch else "",
                               bytes(sch.data) if sch else b"", dict(ch.metadata))
            msgs.setdefault(ch.topic, []).append((m.log_time, m.publish_time, m.sequence, bytes(m.data)))
        meta = [(r.name, dict(r.metadata)) for r in rd.iter_metadata()]
        att = [(a.name, a.media_type, a.log_time, bytes(a.data)) for a in rd.iter_attachments()]
    return msgs, chans, meta, att


def _decoded(path):
    """{topic: [(log_time, decoded protobuf)]} of the added topics, each decoded with its channel's schema."""
    out = {}
    msgs, chans, _, _ = _read(path)
    for topic in ADDED:
        enc, name, senc, _, _ = chans[topic]
        assert (enc, senc) == ("protobuf", "protobuf")
        tp = official_class(name)
        out[topic] = []
        for log, _, _, data in msgs[topic]:
            m = tp()
            m.ParseFromString(data)
            _no_unknown(m)
            out[topic].append((log, m))
    return out


def test_original_channels_metadata_and_attachments_are_copied_unchanged(rec, exported):
    a, ca, ma, aa = _read(rec[0])
    b, cb, mb, ab = _read(exported)
    assert set(cb) == set(ca) | set(ADDED)
    for topic in ca:
        assert cb[topic] == ca[topic]
        assert b[topic] == a[topic]  # every message: log time, publish time, sequence and bytes
    assert mb == ma and ab == aa
    from locoman.sessions.reader import read_session
    before, after = read_session(rec[0]), read_session(exported)  # the session reader skips the added topics
    assert {n: len(st.msgs) for n, st in after.streams.items()} == {n: len(st.msgs) for n, st in before.streams.items()}
    assert not any(st.decode_errors for st in after.streams.values())


def test_every_added_message_decodes_with_the_official_schema_its_channel_names(exported):
    msgs, chans, _, _ = _read(exported)
    assert {t: chans[t][1] for t in ADDED} == {TRANSFORMS: "foxglove.FrameTransforms",
                                              GEOMETRY: "foxglove.SceneUpdate", OVERLAYS: "foxglove.SceneUpdate"}
    dec = _decoded(exported)
    n = len(dec[TRANSFORMS])
    assert n == len(dec[OVERLAYS]) == 15  # 0.3 s at 50 Hz (every 10th of the 500 Hz ticks)
    assert 1 <= len(dec[GEOMETRY]) < n
    for _, m in dec[TRANSFORMS]:
        assert len(m.transforms) > 40


def _tree(m) -> dict[str, tuple[str, np.ndarray, np.ndarray]]:
    return {t.child_frame_id: (t.parent_frame_id, np.array([t.translation.x, t.translation.y, t.translation.z]),
                               np.array([t.rotation.w, t.rotation.x, t.rotation.y, t.rotation.z]))
            for t in m.transforms}


def _world(tree, frame, memo):
    """(position, rotation matrix) of `frame` in world, composed down the tree."""
    if frame == WORLD:
        return np.zeros(3), np.eye(3)
    if frame not in memo:
        parent, p, q = tree[frame]
        pp, Rp = _world(tree, parent, memo)
        memo[frame] = (pp + Rp @ p, Rp @ quat_to_rotation(q))
    return memo[frame]


def test_transforms_form_one_tree_rooted_at_world(exported):
    for _, m in _decoded(exported)[TRANSFORMS]:
        children = [t.child_frame_id for t in m.transforms]
        assert len(children) == len(set(children))  # one parent per frame
        assert WORLD not in children
        tree = _tree(m)
        for f in tree:  # every frame reaches world without a cycle
            seen, x = set(), f
            while x != WORLD:
                assert x not in seen and x in tree, f"{f}: no path to {WORLD}"
                seen.add(x)
                x = tree[x][0]


def test_link_poses_match_the_sims_mujoco_at_the_same_tick(rec, exported):
    _, truth, graph, m = rec
    stamps = sorted(truth)
    log_of = {T0 + k * 997_000: s for k, s in enumerate(stamps)}
    robot = [b for b in range(1, m.nbody) if m.body_rootid[b] == m.body("pelvis").id]
    dec = _decoded(exported)[TRANSFORMS]
    moved = 0.0
    for log, msg in dec:
        xpos, xquat = truth[log_of[log]]
        tree, memo = _tree(msg), {}
        names = [m.body(b).name for b in robot if m.body(b).name in tree]
        assert len(names) >= 40 and "pelvis" in names and "ball1" in names
        for n in names:
            b = m.body(n).id
            p, R = _world(tree, n, memo)
            np.testing.assert_allclose(p, xpos[b], rtol=0, atol=1e-9, err_msg=n)
            np.testing.assert_allclose(R, quat_to_rotation(xquat[b]), rtol=0, atol=1e-9, err_msg=n)
        moved = max(moved, float(np.linalg.norm(xpos[m.body("pelvis").id][:2] - truth[stamps[0]][0][
            m.body("pelvis").id][:2])))
    assert moved > 0.003  # the base drove (from rest, within its acceleration limit): poses that change


def _entities(msg) -> dict:
    return {e.id: e for e in msg.entities}


def test_geometry_holds_the_mjcf_geoms_and_presses_turn_a_button_green(rec, exported):
    from locoman.panel.scene import geom_prims
    m = rec[3]
    prims, _ = geom_prims(m)
    geo = _decoded(exported)[GEOMETRY]
    first = _entities(geo[0][1])
    kinds = [p.kind for p in prims]
    assert sum(len(e.cylinders) for e in first.values()) == kinds.count("capsule") + kinds.count("cylinder")
    assert sum(len(e.spheres) for e in first.values()) == (2 * kinds.count("capsule") + kinds.count("sphere")
                                                           + kinds.count("ellipsoid"))
    assert sum(len(e.cubes) for e in first.values()) == kinds.count("box") + kinds.count("plane")
    for e in first.values():
        assert e.frame_locked and e.id == f"body/{e.frame_id}"
    caps = [p for p in prims if p.kind == "capsule"]
    c = caps[0]
    cyl = first[f"body/{c.body}"].cylinders[0]
    assert (cyl.size.x, cyl.size.z) == pytest.approx((2 * c.size[0], 2 * c.size[1]))

    def button_rgba(msg):
        e = _entities(msg)["body/button_1"]
        prim = (e.cubes or e.cylinders or e.spheres)[0]
        return (prim.color.r, prim.color.g, prim.color.b, prim.color.a)

    assert button_rgba(geo[0][1]) != pytest.approx(PRESSED_RGBA)
    assert button_rgba(geo[-1][1]) == pytest.approx(PRESSED_RGBA)  # re-sent when it was pressed


def test_overlays_are_the_panels(rec, exported):
    cfg = PanelConfig()
    for _, msg in _decoded(exported)[OVERLAYS]:
        e = _entities(msg)
        arrows = e["left/vtr"].arrows
        assert len(arrows) == 3
        lengths = [a.shaft_length + a.head_length for a in arrows]
        cols = [(round(a.color.r * 255), round(a.color.g * 255), round(a.color.b * 255)) for a in arrows]
        assert cols == [tuple(int(c) for c in row) for row in ov.AXIS_RGB]
        beta = np.array(lengths) / cfg.vtr_scale
        assert beta[1] == pytest.approx(0.2) and beta[2] == pytest.approx(0.1)
        assert len(e["left/thresholds"].spheres) == 9
        # z: beta = 0.1 is below d - Delta = 0.12: the base's region of Eq. 5
        z_col = e["left/thresholds"].spheres[6].color
        assert (z_col.r, z_col.g, z_col.b) == pytest.approx(tuple(c / 255 for c in ov.STATE_RGB["base"]))
        ell = e["left/ellipsoid"].spheres[0]
        assert (ell.size.x, ell.size.y, ell.size.z) == pytest.approx((2 * 0.1 * cfg.vtr_scale,) * 3)
        f = e["left/operator"].arrows[0]
        assert f.shaft_length + f.head_length == pytest.approx(min(cfg.force_scale * np.linalg.norm([20, -10, 5]),
                                                                   cfg.arrow_max_m))
        assert not e["right/vtr"].arrows and not e["right/operator"].arrows  # nothing recorded for the right arm
        b = e["base/velocity"].arrows[0]
        # (the pelvis pitches a little on its wheels: v projected on the floor is a bit shorter)
        assert b.shaft_length + b.head_length == pytest.approx(cfg.base_vel_scale * np.hypot(0.3, 0.1), rel=1e-3)
        assert b.pose.position.z == pytest.approx(0.02)


def test_export_of_a_file_without_joint_states_says_so(tmp_path):
    p = write_mcap(tmp_path / "empty.mcap", [(T0, "cmd/base", BaseCommand(stamp_ns=0, seq=0, v=[0.0] * 3))],
                   to_dict(GraphConfig()))
    r = subprocess.run([sys.executable, "-m", "locoman.cli", "export", str(p), "--foxglove", str(tmp_path / "o.mcap")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "no state/joints messages" in r.stderr



def test_a_session_whose_scene_file_is_gone_exports_from_the_model_files_it_carries(rec, tmp_path):
    """An evaluation runs its sim on a patched scene in a temporary folder, removed after the run; the recorder
    attached that scene and the robot's files. The export rebuilds the scene from them (it said "does not load
    here" and stopped), and says so when a session carries no copy."""
    from locoman.eval.runner import patched_scene
    from locoman.recorder.writer import model_files
    from locoman.robot_models import scene_xml

    scene = patched_scene(scene_xml(rec[2].sim.base), {"impratio": "10"}, tmp_path / "locoman-scene-gone")
    graph = msgspec.structs.replace(rec[2], sim=msgspec.structs.replace(rec[2].sim, scene=str(scene)))
    files = model_files(graph)
    att = {f"robot_models/{p.parent.name}/{p.name}": p.read_bytes() for p in files}
    assert f"robot_models/locoman-scene-gone/{scene.name}" in att
    items = [(T0 + k, "state/joints", m) for k, m in enumerate(read_session(rec[0]).msgs("state/joints")[:5])]
    with_copy = write_mcap(tmp_path / "with.mcap", items, to_dict(graph), attachments=att)
    without = write_mcap(tmp_path / "without.mcap", items, to_dict(graph))
    shutil.rmtree(scene.parent)
    out = tmp_path / "o.mcap"
    r = subprocess.run([sys.executable, "-m", "locoman.cli", "export", str(with_copy), "--foxglove", str(out)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "foxglove/transforms" in r.stdout and out.is_file()
    r = subprocess.run([sys.executable, "-m", "locoman.cli", "export", str(without), "--foxglove", str(out)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "does not carry a copy" in r.stderr, r.stderr


def test_render_draws_every_exported_shape_of_a_frame(exported, tmp_path):
    from locoman.foxglove_view.render import FLOOR_M, primitives, read_topics, render, world_poses
    png = tmp_path / "frame.png"
    t = render(exported, png, at_s=0.05)
    assert png.stat().st_size > 20_000 and t == pytest.approx(0.05, abs=0.02)  # frames ~10 ms of log time apart
    topics = read_topics(exported)
    log, tf = topics[TRANSFORMS][-1]
    geo = [m for t_, m in topics[GEOMETRY] if t_ <= log][-1]
    ovl = [m for t_, m in topics[OVERLAYS] if t_ == log][0]
    meshes, arrows, n = primitives(geo, ovl, world_poses(tf))
    shapes = sum(len(e.cubes) + len(e.spheres) + len(e.cylinders) for u in (geo, ovl) for e in u.entities)
    floors = sum(1 for e in geo.entities for c in e.cubes if max(c.size.x, c.size.y) > FLOOR_M)
    assert len(meshes) == shapes - floors and floors == 1
    assert len(arrows) == sum(len(e.arrows) for e in ovl.entities) == 3 + 1 + 1  # left VTR, operator, base
    assert n == len(geo.entities) + len(ovl.entities)  # every entity's frame is in the tree
