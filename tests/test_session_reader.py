"""`locoman.sessions.reader`: a recorded MCAP read back into per-stream lists of msgspec Structs. Pure (no Zenoh): the
files are written here with the mcap Writer directly, in the recording contract's format, and once with the
recorder's own writer."""

from __future__ import annotations

import json
from pathlib import Path

import msgspec
import pytest
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer

from locoman.schemas.config import GraphConfig, to_dict
from locoman.schemas.keys import Keys
from locoman.schemas.messages import (
    ArmCmd,
    ArmCommand,
    ArmsCommand,
    ArmsState,
    ArmState,
    ArmStateView,
    JointState,
    OperatorForce,
    ParamsApplied,
    arm_views,
    encode,
    foxglove_schema,
    message_type,
)
from locoman.sessions.reader import SessionError, read_session

K = Keys()
T0 = 1_700_000_000_000_000_000  # [ns] wall-clock log time of the first message


def write_mcap(path: Path, items, graph: dict | None = None, meta_name: str = "locoman.session",
               meta_key: str = "graph_config", chunk_size: int = 1 << 20, channel_meta: bool = True,
               attachments: dict[str, bytes] | None = None) -> Path:
    """A recording in the contract's format: items are (log_ns, stream, msg or raw bytes); `attachments` (name:
    data) beside graph.json, as the recorder attaches the model files."""
    f = open(path, "wb")  # noqa: SIM115 - closed below
    w = Writer(f, chunk_size=chunk_size, compression=CompressionType.ZSTD)
    w.start(profile="", library="test")
    if graph is not None:
        w.add_metadata(meta_name, {meta_key: json.dumps(graph), "software_version": "0.1.0",
                                   "robot_model_hash": "sha256:test", "robot": graph.get("robot", "centauro")})
        w.add_attachment(create_time=0, log_time=T0, name="graph.json", media_type="application/json",
                         data=json.dumps(graph).encode())
    for name, data in (attachments or {}).items():
        w.add_attachment(create_time=0, log_time=T0, name=name, media_type="application/xml", data=data)
    schemas: dict[str, int] = {}
    chans: dict[str, int] = {}
    for log_ns, stream, msg in items:
        key = f"{K.prefix}/{stream}"
        if key not in chans:
            tp = message_type(stream)
            sid = 0
            if tp is not None and not stream.startswith("@alive"):
                name = "locoman." + tp.__name__
                if name not in schemas:
                    schemas[name] = w.register_schema(name=name, encoding=SchemaEncoding.JSONSchema,
                                                      data=json.dumps(foxglove_schema(tp)).encode())
                sid = schemas[name]
            chans[key] = w.register_channel(topic=key, message_encoding=MessageEncoding.JSON, schema_id=sid,
                                            metadata={"stream": stream} if channel_meta else {})
        data = msg if isinstance(msg, bytes) else (encode(msg) if isinstance(msg, msgspec.Struct)
                                                   else json.dumps(msg).encode())
        stamp = getattr(msg, "stamp_ns", log_ns)
        seq = getattr(msg, "seq", 0)
        w.add_message(channel_id=chans[key], log_time=log_ns, data=data, publish_time=stamp, sequence=seq)
    w.finish()
    f.close()
    return path


def joints(k: int, x: float = 0.0) -> JointState:
    return JointState(stamp_ns=k * 1_000_000, seq=k, names=["torso_yaw", "j_arm1_1"], q=[0.01 * k, -0.02 * k],
                      dq=[0.0, 0.0], pelvis_pos=[x, 0.0, 0.9], pelvis_quat=[1.0, 0.0, 0.0, 0.0],
                      pelvis_lin_vel=[0.0, 0.0, 0.0], pelvis_ang_vel=[0.0, 0.0, 0.0])


def force(k: int, cp: str = "ee") -> OperatorForce:
    return OperatorForce(stamp_ns=k * 1_000_000, seq=k, arm="left", f=[1.0 * k, 0.0, 0.0], control_point=cp)


GRAPH = to_dict(GraphConfig(clock="lockstep", rate_hz=1000.0))


def test_streams_types_order_and_metadata(tmp_path):
    items = []
    for k in range(50):
        items.append((T0 + k * 1000, "state/joints", joints(k)))
        items.append((T0 + k * 1000 + 10, "operator/left/force", force(k)))
    items.append((T0 + 5, "@alive/sim", {"service": "sim", "alive": True}))
    items.append((T0 + 6, "params/vtr", {"normalised": True}))  # a change request: schemaless
    items.append((T0 + 7, "params/vtr/applied", ParamsApplied(service="vtr", stamp_ns=0, seq=0, params={"a": 1})))
    items.sort(key=lambda x: x[0])
    p = write_mcap(tmp_path / "s.mcap", items, GRAPH)
    s = read_session(p)
    assert s.robot == "centauro" and s.prefix == "locoman/centauro"
    assert not s.truncated and s.notes == []
    assert s.graph == msgspec.convert(GRAPH, GraphConfig) and s.graph_dict == GRAPH
    assert s.version == "0.1.0" and s.model_hash == "sha256:test"
    assert json.loads(s.attachments["graph.json"]) == GRAPH
    js = s.msgs("state/joints")
    assert [type(m) for m in js] == [JointState] * 50
    assert [m.stamp_ns for m in js] == [k * 1_000_000 for k in range(50)]
    assert js[7] == joints(7)
    assert s.log_times("state/joints") == [T0 + k * 1000 for k in range(50)]
    assert s.streams["state/joints"].publish_ns == [k * 1_000_000 for k in range(50)]
    assert s.msgs("operator/left/force")[3] == force(3)
    assert s.msgs("@alive/sim") == [{"service": "sim", "alive": True}]
    assert s.msgs("params/vtr") == [{"normalised": True}]
    assert s.msgs("params/vtr/applied")[0].params == {"a": 1}
    assert s.msgs("vtr/left") == [] and s.log_times("vtr/left") == []
    assert set(s.matching("operator/*/force")) == {"operator/left/force"}
    assert set(s.matching("params/*")) == {"params/vtr", "params/vtr/applied"}  # fnmatch: * spans /
    assert s.dt == pytest.approx(1e-3)


def test_stream_filter_decode_errors_and_first_per_stamp(tmp_path):
    bad_vtr = b'{"stamp_ns": 3, "seq": 0, "arm": "left"}'  # a ArmStateView lacking most fields
    items = [(T0 + 1, "vtr/left", bad_vtr), (T0 + 2, "state/joints", joints(0)),
             (T0 + 3, "state/joints", joints(0, x=0.5)),  # the sim re-published tick 0 (lockstep nudge)
             (T0 + 4, "state/joints", b"not json"), (T0 + 5, "operator/left/force", force(0))]
    p = write_mcap(tmp_path / "s.mcap", items, GRAPH)
    s = read_session(p, ["state/*", "vtr/*"])
    assert set(s.streams) == {"state/joints", "vtr/left"}  # the force was not asked for
    assert s.streams["vtr/left"].decode_errors == 1 and s.msgs("vtr/left") == []
    assert s.streams["state/joints"].decode_errors == 1
    assert len(s.msgs("state/joints")) == 2
    assert s.by_stamp("state/joints")[0].pelvis_pos[0] == 0.0  # the first of a stamp


def test_receive_order_is_restored(tmp_path):
    items = [(T0 + 30, "state/joints", joints(3)), (T0 + 10, "state/joints", joints(1)),
             (T0 + 20, "state/joints", joints(2))]
    s = read_session(write_mcap(tmp_path / "s.mcap", items, GRAPH))
    assert [m.stamp_ns for m in s.msgs("state/joints")] == [1_000_000, 2_000_000, 3_000_000]
    assert s.log_times("state/joints") == [T0 + 10, T0 + 20, T0 + 30]


def test_contract_metadata_names_and_topics_without_stream_metadata(tmp_path):
    g = GRAPH | {"robot": "centauro"}
    p = write_mcap(tmp_path / "s.mcap", [(T0, "state/joints", joints(0))], g, meta_name="locoman",
                   meta_key="graph", channel_meta=False)
    s = read_session(p)
    assert s.graph_dict == g and s.msgs("state/joints") == [joints(0)]


def test_missing_or_stale_graph_config_is_a_note(tmp_path):
    s = read_session(write_mcap(tmp_path / "a.mcap", [(T0, "state/joints", joints(0))], None))
    assert s.graph is None and s.graph_dict is None and "no graph config" in s.notes[0]
    assert s.dt == 1e-3
    old = GRAPH | {"removed_field": 1}
    s = read_session(write_mcap(tmp_path / "b.mcap", [(T0, "state/joints", joints(0))], old))
    assert s.graph is None and s.graph_dict == old and "does not decode" in s.notes[0]


def test_truncated_file_reads_up_to_the_last_complete_chunk(tmp_path):
    items = [(T0 + k * 1000, "state/joints", joints(k)) for k in range(400)]
    p = write_mcap(tmp_path / "full.mcap", items, GRAPH, chunk_size=4096)
    data = p.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    s = read_session(cut)
    assert s.truncated and "truncated" in s.notes[-1]
    n = len(s.msgs("state/joints"))
    assert 100 < n < 400
    assert s.msgs("state/joints") == [joints(k) for k in range(n)]  # a prefix, intact
    assert s.graph_dict == GRAPH


def test_split_files_are_read_in_order(tmp_path):
    a = write_mcap(tmp_path / "s.mcap", [(T0 + k, "state/joints", joints(k)) for k in range(5)], GRAPH)
    b = write_mcap(tmp_path / "s_001.mcap", [(T0 + k, "state/joints", joints(k)) for k in range(5, 9)], GRAPH)
    s = read_session([a, b])
    assert [m.stamp_ns // 1_000_000 for m in s.msgs("state/joints")] == list(range(9))
    assert s.paths == [a, b]


def test_no_such_file(tmp_path):
    with pytest.raises(SessionError, match="no such file"):
        read_session(tmp_path / "nope.mcap")


def test_reads_what_the_recorder_writes(tmp_path):
    """Compatibility with the real recorder's writer (locoman.recorder.writer.SessionWriter)."""
    from locoman.recorder.writer import SessionWriter, session_info
    from locoman.schemas.config import load_graph

    g = load_graph(None, {"clock": "lockstep"})
    meta, atts = session_info(g, 0)
    w = SessionWriter(tmp_path / "rec.mcap", prefix=K.prefix, meta=meta, attachments=atts)
    for k in range(20):
        w.write(K.state_joints, encode(joints(k)), T0 + k)
    vtr = ArmStateView(stamp_ns=0, seq=0, arm="left", beta=[0.2, 0.3, 0.4], beta_used=[0.2, 0.3, 0.4], w=[1, 1, 1],
                   w_obj=[1, 1, 1], d=[0.16] * 3, delta=[0.04] * 3, radii=[0.1] * 3,
                   axes=[[1, 0, 0], [0, 1, 0], [0, 0, 1]], p_ee=[0.5, 0.2, 0.1], J=[[0.0] * 6] * 3,
                   joint_names=[f"j_arm1_{i}" for i in range(1, 7)], q=[0.0] * 6)
    w.write(f"{K.prefix}/vtr/left", encode(vtr), T0 + 30)  # a recording made before `vtr` carried both arms
    w.write(K.alive("sim"), b'{"service": "sim", "alive": true}', T0 + 31)
    w.close()
    s = read_session(tmp_path / "rec.mcap")
    assert s.msgs("state/joints") == [joints(k) for k in range(20)]
    assert s.msgs("vtr/left") == [vtr]
    assert s.msgs("@alive/sim") == [{"service": "sim", "alive": True}]
    assert s.graph == g and not s.truncated
    assert s.model_hash.startswith("sha256:")


def test_replay_reads_a_truncated_file_with_the_same_reader(tmp_path):
    """`locoman replay` reads a file without its index (a killed recorder) as the session reader does: one
    sequential pass up to the last complete chunk, the same messages in the same order, and says so."""
    from locoman.sessions.replay import Recording

    items = [(T0 + k * 1000, "state/joints", joints(k)) for k in range(400)]
    p = write_mcap(tmp_path / "full.mcap", items, GRAPH, chunk_size=4096)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(p.read_bytes()[: p.stat().st_size * 2 // 3])
    rec = Recording(cut)
    try:
        assert "no index" in rec.note and "locoman recover" in rec.note
        its = rec.items(["state/joints"], *rec.window(0, None))
        got = [msgspec.json.decode(it.data, type=JointState) for it in its]
        assert got == read_session(cut).msgs("state/joints") and 100 < len(got) < 400
        assert rec.counts == {"state/joints": len(got)} and rec.streams == ["state/joints"]
    finally:
        rec.close()
    full = Recording(p)
    try:
        assert full.note == "" and full.counts == {"state/joints": 400}
    finally:
        full.close()


def test_the_streams_of_both_arms_are_read_per_arm_as_recordings_made_before_hold_them(tmp_path):
    """`vtr` and `cmd/arm` (both arms per message) are read as `vtr/<arm>` and `cmd/arm/<arm>` too, with the same
    log times, so report, eval and resim read a new recording as they read an old one; a glob on the per-arm
    names selects them; the combined streams stay readable as recorded."""
    part = ArmState(beta=[0.2, 0.3, 0.4], beta_used=[0.2, 0.3, 0.4], w=[1, 1, 1], d=[0.16] * 3, delta=[0.04] * 3,
                  radii=[0.1] * 3, axes=[[1, 0, 0], [0, 1, 0], [0, 0, 1]], p_ee=[0.5, 0.2, 0.1],
                  J=[[0.0] * 6] * 3, q=[0.0] * 6)
    items = []
    for k in range(5):
        v = ArmsState(stamp_ns=k * 1_000_000, seq=k, arms={"left": part, "right": part}, w_obj=[1, 1, 1], torso_yaw=0.2)
        c = ArmsCommand(stamp_ns=k * 1_000_000, seq=k, arms={a: ArmCmd(q_ref=[0.1 * k] * 6, qd_ref=[0.0] * 6)
                                                             for a in ("left", "right")})
        items += [(T0 + 10 * k, "vtr", v), (T0 + 10 * k + 1, "cmd/arm", c)]
    p = write_mcap(tmp_path / "both.mcap", items, graph=to_dict(GraphConfig()))
    s = read_session(p, ["vtr/*", "cmd/arm/*"])
    assert set(s.streams) == {"vtr", "cmd/arm", "vtr/left", "vtr/right", "cmd/arm/left", "cmd/arm/right"}
    assert s.msgs("vtr/right") == [arm_views(v)["right"] for _, st, v in items if st == "vtr"]
    assert s.log_times("cmd/arm/left") == [T0 + 10 * k + 1 for k in range(5)]
    assert [m.q_ref[0] for m in s.msgs("cmd/arm/left")] == pytest.approx([0.1 * k for k in range(5)])
    assert s.msgs("vtr/left")[0].torso_yaw == 0.2 and s.by_stamp("vtr/left")[3_000_000].seq == 3
    assert set(read_session(p, ["state/*"]).streams) == set()


def test_a_recording_of_the_per_arm_contract_is_still_read(tmp_path):
    """A recording made before both arms travelled in one message (issue 16): per-arm `vtr/<arm>` and
    `cmd/arm/<arm>` channels whose messages carry their joint names, and a graph config naming the per-arm
    services `arm_left` and `arm_right`. It reads as it did: the per-arm streams decode as the per-arm views
    (`ArmStateView`, `ArmCommand`), the names are kept, and the graph config decodes with the per-arm lockstep
    participants read as their successor `arm`."""
    names = [f"j_arm1_{i}" for i in range(1, 7)]
    items = []
    for k in range(4):
        for a in ("left", "right"):
            items.append((T0 + 10 * k, f"vtr/{a}", {
                "stamp_ns": k * 1_000_000, "seq": k, "arm": a, "beta": [0.2, 0.3, 0.4], "beta_used": [0.2, 0.3, 0.4],
                "w": [1, 1, 1], "w_obj": [1, 1, 1], "d": [0.16] * 3, "delta": [0.04] * 3, "normalised": False,
                "radii": [0.1] * 3, "axes": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "p_ee": [0.5, 0.2, 0.1],
                "J": [[0.0] * 6] * 3, "joint_names": names, "q": [0.01 * k] * 6, "torso_yaw": 0.0,
                "frame": "torso_2", "t_pub_ns": 5}))
            items.append((T0 + 10 * k + 1, f"cmd/arm/{a}", {
                "stamp_ns": k * 1_000_000, "seq": k, "arm": a, "names": names, "q_ref": [0.1 * k] * 6,
                "qd_ref": [0.0] * 6, "input": "force", "estop": False, "t_pub_ns": 6}))
    graph = to_dict(GraphConfig())
    graph["sim"]["lockstep_participants"] = ["arm_left", "arm_right", "base"]
    graph["launch"] = {"arm_left": {"enabled": True}, "arm_right": {"enabled": True}}
    s = read_session(write_mcap(tmp_path / "old.mcap", items, graph=graph))
    assert not any(st.decode_errors for st in s.streams.values()) and not s.notes, s.notes
    assert set(s.streams) == {"vtr/left", "vtr/right", "cmd/arm/left", "cmd/arm/right"}
    v, c = s.msgs("vtr/right"), s.msgs("cmd/arm/left")
    assert [type(x) for x in (v[0], c[0])] == [ArmStateView, ArmCommand]
    assert v[2].arm == "right" and v[2].q == [0.02] * 6 and v[2].joint_names == names
    assert [m.q_ref[0] for m in c] == pytest.approx([0.0, 0.1, 0.2, 0.3]) and c[0].names == names
    assert s.graph is not None and s.graph.sim.lockstep_participants == ["arm", "base"]
