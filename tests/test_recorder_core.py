"""The recorder's MCAP core without Zenoh: schemas per type, schemaless channels, raw bytes kept, seq gap
counting, flush/split, metadata and attachments, recovery of a truncated file."""

from __future__ import annotations

import json
import shutil
import subprocess
import time
from pathlib import Path

import jsonschema
import msgspec
import pytest
from mcap.reader import NonSeekingReader, make_reader

import locoman
from locoman.recorder.recover import recover
from locoman.recorder.writer import (
    META_RECORDING,
    META_SESSION,
    SCHEMA_PREFIX,
    ChannelStats,
    SessionWriter,
    free_path,
    read_recording_meta,
    session_info,
    split_path,
)
from locoman.schemas.config import load_graph
from locoman.schemas.messages import ArmStateView, Diag, EStop, OperatorForce, encode
from locoman.sessions.replay import select_streams
from locoman.version import PACKAGE_DIR, git_commit, software_commit

PREFIX = "locoman/centauro"
T0 = 1_700_000_000_000_000_000  # [ns] a wall-epoch log time
MS = 1_000_000


def force(seq: int, arm: str = "left") -> bytes:
    return encode(OperatorForce(stamp_ns=seq * MS, seq=seq, arm=arm, f=[1.0, 0.0, -2.0], t_pub_ns=5))


def vtr(seq: int) -> bytes:
    z3 = [0.0, 0.0, 0.0]
    return encode(ArmStateView(stamp_ns=seq * MS, seq=seq, arm="left", beta=z3, beta_used=z3, w=[1.0] * 3,
                           w_obj=[1.0] * 3, d=z3, delta=z3, radii=z3, axes=[z3, z3, z3], p_ee=z3,
                           J=[[0.0] * 7] * 3, joint_names=[f"j{i}" for i in range(7)], q=[0.0] * 7))


def writer(path: Path, **kw) -> SessionWriter:
    g = load_graph()
    meta, atts = session_info(g, 123)
    return SessionWriter(path, prefix=PREFIX, meta=meta, attachments=atts, **kw)


def read(path: Path):
    with open(path, "rb") as f:
        r = make_reader(f)
        s = r.get_summary()
        msgs = [(sc, ch, m) for sc, ch, m in r.iter_messages(log_time_order=True)]
        meta = read_recording_meta(r)
        atts = {a.name: a for a in r.iter_attachments()}
    return s, msgs, meta, atts


def test_seq_gaps_resets_and_repeats():
    st = ChannelStats("x")
    for s in (0, 1, 2, 5, 6, 9):  # 3, 4, 7, 8 lost
        st.on_seq(s)
    assert (st.gaps, st.gap_events, st.first_seq, st.last_seq) == (4, 2, 0, 9)
    for s in (0, 1, 2):  # the publisher restarted: not a gap
        st.on_seq(s)
    st.on_seq(2)
    assert (st.gaps, st.resets, st.repeats) == (4, 1, 1)
    late = ChannelStats("y")  # recording started while the publisher ran: no gap either
    for s in (100, 101):
        late.on_seq(s)
    assert (late.gaps, late.first_seq) == (0, 100)


def test_schemas_channels_raw_bytes_and_metadata(tmp_path):
    p = tmp_path / "s.mcap"
    w = writer(p)
    sent: dict[str, list[bytes]] = {}

    def put(stream: str, data: bytes, t: int) -> None:
        sent.setdefault(stream, []).append(data)
        w.write(f"{PREFIX}/{stream}", data, T0 + t)

    for i in range(50):
        put("operator/left/force", force(i), i * MS)
        put("operator/right/force", force(i, "right"), i * MS + 1)
        if i % 10 == 0:
            put("vtr/left", vtr(i // 10), i * MS + 2)
    put("params/vtr", b'{"normalised": true}', 60 * MS)  # a change request: no registered type
    put("vtr/left", b'{"stamp_ns": 1, "seq": 5, "arm": "left"}', 61 * MS)  # invalid ArmStateView, still recorded
    put("vtr/left", b"\x00not json", 62 * MS)
    put("estop", encode(EStop(engaged=True, source="t")), 63 * MS)
    put("diag/sim", encode(Diag(service="sim", t_pub_ns=1, seq=0, uptime_s=1.0, rates_hz={}, ages_ms={},
                                received={}, rejected={}, published={"state/joints": 3}, latency={})), 64 * MS)
    stats = w.close()
    assert w.messages == 110 and w.decode_errors == 2
    by = {s.stream: s for s in stats.values()}
    assert by["vtr/left"].decode_errors == 2 and by["vtr/left"].gaps == 0  # seq 5 after 0..4: in order
    assert by["operator/left/force"].messages == 50

    s, msgs, meta, atts = read(p)
    assert s.statistics.message_count == 110
    topics = {c.topic: c for c in s.channels.values()}
    assert set(topics) == {f"{PREFIX}/{k}" for k in sent}
    # one schema per type (both force channels share OperatorForce), JSON Schema with a top-level object
    names = sorted(sc.name for sc in s.schemas.values())
    assert names == ["locoman.ArmStateView", "locoman.Diag", "locoman.EStop", "locoman.OperatorForce"]
    assert topics[f"{PREFIX}/operator/left/force"].schema_id == topics[f"{PREFIX}/operator/right/force"].schema_id
    assert topics[f"{PREFIX}/params/vtr"].schema_id == 0  # schemaless JSON
    for sc in s.schemas.values():
        assert sc.encoding == "jsonschema"
        js = json.loads(sc.data)
        assert js["type"] == "object"
        jsonschema.Draft202012Validator.check_schema(js)
    assert all(c.message_encoding == "json" for c in s.channels.values())
    got: dict[str, list[bytes]] = {}
    for _, ch, m in msgs:
        got.setdefault(ch.metadata["stream"], []).append(m.data)
    assert got == sent  # byte for byte, the malformed ones included
    f0 = next(m for _, ch, m in msgs if ch.metadata["stream"] == "operator/left/force" and m.sequence == 7)
    assert (f0.publish_time, f0.log_time) == (7 * MS, T0 + 7 * MS)  # publish time = stamp_ns (sim time)
    e = next(m for _, ch, m in msgs if ch.metadata["stream"] == "estop")
    assert e.publish_time == e.log_time  # no stamp: the log time
    # self-contained: session metadata, model files and the graph as attachments
    assert meta.session["software_version"] == locoman.__version__
    assert meta.session["software_commit"] == checkout_commit()  # git HEAD of this checkout (+ "-dirty")
    assert meta.session["robot_model_hash"].startswith("sha256:")
    assert json.loads(meta.session["graph_config"])["robot"] == "centauro"
    assert "graph.json" in atts and "robot_models/centauro/centauro.xml" in atts
    from locoman.robot_models import CENTAURO_XML
    assert atts["robot_models/centauro/centauro.xml"].data == CENTAURO_XML.read_bytes()
    assert meta.recording["complete"] == "true"
    assert meta.messages["vtr/left"] == 7 and meta.gaps["operator/left/force"] == 0
    assert json.loads(meta.recording["decode_errors"])["vtr/left"] == 2


def test_gaps_are_written_into_the_file(tmp_path):
    p = tmp_path / "g.mcap"
    w = writer(p)
    for i in (0, 1, 2, 10, 11):
        w.write(f"{PREFIX}/operator/left/force", force(i), T0 + i * MS)
    w.close()
    assert w.gaps == 7
    meta = read(p)[2]
    assert meta.gaps == {"operator/left/force": 7}
    assert meta.recording["total_gaps"] == "7"


def test_exclude_globs(tmp_path):
    p = tmp_path / "x.mcap"
    w = writer(p, exclude=["diag/*", "operator/right/*"])
    w.write(f"{PREFIX}/operator/left/force", force(0), T0)
    w.write(f"{PREFIX}/operator/right/force", force(0, "right"), T0 + 1)
    w.write(f"{PREFIX}/diag/sim", b"{}", T0 + 2)
    w.close()
    assert w.messages == 1 and w.excluded == 2
    assert [ch.metadata["stream"] for _, ch, _ in read(p)[1]] == ["operator/left/force"]


def test_flush_makes_messages_survive_a_crash(tmp_path):
    """Everything written before the last flush is in complete chunks: a stream reader gets it back from a
    file with no footer (the state a SIGKILL leaves)."""
    p = tmp_path / "c.mcap"
    w = writer(p, flush_s=0.1)
    for i in range(1000):  # 1 s of log time at 1 kHz: flushed every 100 messages
        w.write(f"{PREFIX}/operator/left/force", force(i), T0 + i * MS)
    w._f.flush()  # what the OS has when the process dies now (no finish, the open chunk is lost)
    crashed = tmp_path / "crashed.mcap"
    crashed.write_bytes(p.read_bytes())
    n = 0
    with open(crashed, "rb") as f, pytest.raises(Exception):  # noqa: B017 - EndOfFile or a record error
        for _ in NonSeekingReader(f).iter_messages(log_time_order=False):
            n += 1
    assert n >= 900  # all but the chunk in progress (< 0.1 s of messages)
    r = recover(crashed, tmp_path / "rec.mcap")
    assert r.messages == n and not r.complete_input
    s, msgs, meta, atts = read(tmp_path / "rec.mcap")  # indexed: the seeking reader opens it
    assert s.statistics.message_count == n
    assert [m.sequence for _, _, m in msgs] == list(range(n))
    assert meta.recording["recovered"] == "true" and meta.gaps == {"operator/left/force": 0}
    assert meta.session["software_version"] == locoman.__version__ and "graph.json" in atts
    w.close()


def test_split_by_size_and_duration(tmp_path):
    p = tmp_path / "big.mcap"
    w = writer(p, flush_s=0.05, split_mb=0.05)
    for i in range(3000):
        w.write(f"{PREFIX}/vtr/left", vtr(i), T0 + i * MS)
    stats = w.close()
    assert len(w.paths) >= 2 and w.paths[1] == split_path(p, 1) == tmp_path / "big_001.mcap"
    total, seqs = 0, []
    for q in w.paths:
        s, msgs, meta, atts = read(q)
        assert "graph.json" in atts and meta.session  # every file is self-contained
        assert {sc.name for sc in s.schemas.values()} == {"locoman.ArmStateView"}
        total += s.statistics.message_count
        seqs += [m.sequence for _, _, m in msgs]
        assert meta.messages["vtr/left"] == s.statistics.message_count  # per-file counts
    assert total == 3000 and seqs == list(range(3000))
    assert stats[f"{PREFIX}/vtr/left"].gaps == 0

    q = tmp_path / "dur.mcap"
    w = writer(q, split_s=0.25)
    for i in range(1000):
        w.write(f"{PREFIX}/operator/left/force", force(i), T0 + i * MS)
    w.close()
    assert len(w.paths) == 4  # 1 s of log time in 0.25 s files
    counts = [read(x)[0].statistics.message_count for x in w.paths]
    assert sum(counts) == 1000 and all(240 <= c <= 260 for c in counts)


def test_free_path_never_overwrites(tmp_path):
    p = tmp_path / "a.mcap"
    assert free_path(p) == p
    p.write_bytes(b"x")
    assert free_path(p) == tmp_path / "a-1.mcap"


def git(*args: str, cwd: Path) -> str:
    return subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@t", "-c", "commit.gpgsign=false", *args],
                          cwd=cwd, capture_output=True, text=True, check=True, timeout=30).stdout.strip()


def checkout_commit() -> str:
    """What the recorder should write, computed here with plain git ("" when the tests do not run from a
    git checkout of the package)."""
    try:
        git("ls-files", "--error-unmatch", "__init__.py", cwd=PACKAGE_DIR)
    except (subprocess.CalledProcessError, OSError):
        return ""
    head = git("rev-parse", "HEAD", cwd=PACKAGE_DIR)
    dirty = git("status", "--porcelain", "--untracked-files=no", cwd=PACKAGE_DIR)
    return head + ("-dirty" if dirty else "")


def test_software_commit_is_this_checkouts_head():
    c = software_commit()
    assert c == checkout_commit()
    # the tests run in a git checkout (CI clones the repository), so the commit is never empty here
    assert shutil.which("git") and (PACKAGE_DIR.parent / ".git").exists()
    assert c.removesuffix("-dirty") == git("rev-parse", "HEAD", cwd=PACKAGE_DIR) and len(c) >= 40
    assert software_commit() is c  # computed once


def test_git_commit_of_a_checkout_dirty_and_not_a_checkout(tmp_path):
    pkg = tmp_path / "repo" / "pkg"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("x = 1\n")
    repo = pkg.parent
    git("init", "-q", cwd=repo)
    assert git_commit(pkg) == ""  # no commit yet
    git("add", "pkg/__init__.py", cwd=repo)
    git("commit", "-qm", "one", cwd=repo)
    head = git("rev-parse", "HEAD", cwd=repo)
    assert git_commit(pkg) == head
    (pkg / "new.py").write_text("")  # untracked: not dirty
    assert git_commit(pkg) == head
    (pkg / "__init__.py").write_text("x = 2\n")  # a tracked file changed
    assert git_commit(pkg) == head + "-dirty"
    other = repo / "other"  # inside the repository, but the package is not tracked there (a wheel in a venv)
    other.mkdir()
    (other / "__init__.py").write_text("")
    assert git_commit(other) == ""
    lone = tmp_path / "lone"  # not a checkout at all
    lone.mkdir()
    (lone / "__init__.py").write_text("")
    assert git_commit(lone) == ""


def test_git_commit_never_hangs_or_fails(tmp_path, monkeypatch):
    bin_ = tmp_path / "bin"
    bin_.mkdir()
    (bin_ / "git").write_text("#!/bin/sh\nexec sleep 30\n")  # a git that never answers
    (bin_ / "git").chmod(0o755)
    monkeypatch.setenv("PATH", str(bin_))
    monkeypatch.setattr("locoman.version.GIT_TIMEOUT_S", 0.3)
    t = time.monotonic()
    assert git_commit(PACKAGE_DIR) == ""
    assert time.monotonic() - t < 5
    monkeypatch.setenv("PATH", str(tmp_path / "nothing"))  # no git at all
    assert git_commit(PACKAGE_DIR) == ""


def test_session_metadata_redacts_password():
    g = msgspec.convert({"zenoh": {"user": "u", "password": "secret"}}, type(load_graph()))
    meta, atts = session_info(g, 0)
    assert "secret" not in meta["graph_config"]
    assert all(b"secret" not in a.data for a in atts)
    assert META_SESSION != META_RECORDING


def test_replay_stream_selection():
    streams = ["state/joints", "operator/left/force", "operator/left/raw", "cmd/arm/left", "diag/sim",
               "params/vtr/applied", "params/vtr", "@alive/sim", "mode"]
    assert select_streams(streams) == sorted(["state/joints", "operator/left/force", "operator/left/raw",
                                              "cmd/arm/left", "params/vtr", "mode"])
    assert select_streams(streams, include=["operator/*"]) == ["operator/left/force", "operator/left/raw"]
    assert select_streams(streams, exclude=["cmd/**", "state/*"]) == sorted(
        ["operator/left/force", "operator/left/raw", "params/vtr", "mode"])
    assert select_streams(streams, include=["diag/*", "@alive/*"]) == ["diag/sim"]  # explicit; never liveliness


def test_lean_writer_matches_the_mcap_writer(tmp_path):
    """`McapWriter` (the recorder's hot path) writes what `mcap.writer.Writer` writes: same messages,
    schemas, channels, metadata, attachments and statistics, readable with CRC checks, seeking and not."""
    from mcap.writer import CompressionType, Writer

    from locoman.recorder.mcap_out import McapWriter

    def fill(w) -> None:
        w.start(profile="", library="t")
        sid = w.register_schema("locoman.OperatorForce", "jsonschema", b'{"type": "object"}')
        cids = [w.register_channel(f"{PREFIX}/operator/{a}/force", "json", sid, {"stream": a}) for a in ("l", "r")]
        free = w.register_channel(f"{PREFIX}/params/vtr", "json", 0, {})
        w.add_metadata("m", {"a": "1"})
        w.add_attachment(create_time=1, log_time=2, name="x.xml", media_type="application/xml", data=b"<x/>")
        for i in range(5000):
            w.add_message(cids[i % 2], T0 + i * 10_000, force(i), i * MS, i)
            if i % 1700 == 0:
                w.add_message(free, T0 + i * 10_000 + 1, b"{}", 0, 0)
                w.flush()
        w.finish()

    a, b = tmp_path / "mcap.mcap", tmp_path / "lean.mcap"
    with open(a, "wb") as f:
        fill(Writer(f, chunk_size=64 * 1024, compression=CompressionType.ZSTD))
    with open(b, "wb") as f:
        fill(McapWriter(f, chunk_size=64 * 1024))

    def content(p: Path):
        with open(p, "rb") as f:
            r = make_reader(f, validate_crcs=True)
            s = r.get_summary()
            msgs = [(ch.topic, m.log_time, m.publish_time, m.sequence, m.data)
                    for _, ch, m in r.iter_messages(log_time_order=True)]
            rev = [m.log_time for _, _, m in r.iter_messages(log_time_order=True, reverse=True,
                                                              starting_at=T0 + 10_000_000)]
            meta = [(m.name, m.metadata) for m in r.iter_metadata()]
            att = [(x.name, x.data) for x in r.iter_attachments()]
            st = s.statistics
            counts = {s.channels[c].topic: n for c, n in st.channel_message_counts.items()}
        with open(p, "rb") as f:
            streamed = sum(1 for _ in NonSeekingReader(f, validate_crcs=True).iter_messages(log_time_order=False))
        return (msgs, rev, meta, att, counts, st.message_count, st.message_start_time, st.message_end_time,
                sorted((c.topic, c.metadata.get("stream")) for c in s.channels.values()),
                sorted((x.name, x.data) for x in s.schemas.values()), streamed)

    ca, cb = content(a), content(b)
    assert cb == ca
    assert cb[5] == 5003 and cb[-1] == 5003


def test_one_writer_records_several_robots_with_a_channel_and_counts_per_robot(tmp_path):
    """Several prefixes (recorder.robots): each key's stream is decoded as its type, and named
    `<robot>/<stream>` in the counts, so two robots' gaps are told apart."""
    g = load_graph()
    meta, atts = session_info(g, 123)
    w = SessionWriter(tmp_path / "two.mcap", prefix=["locoman/r0", "locoman/r1"], meta=meta, attachments=atts)
    for s in range(5):
        w.write("locoman/r0/operator/left/force", force(s), (s + 1) * MS)
        if s != 2:  # r1 loses one
            w.write("locoman/r1/operator/left/force", force(s), (s + 1) * MS)
    w.write("locoman/r1/operator/left/force", b"{not json", 9 * MS)
    w.close()
    _, msgs, rec, _ = read(tmp_path / "two.mcap")
    assert rec.messages == {"r0/operator/left/force": 5, "r1/operator/left/force": 5}
    assert rec.gaps == {"r0/operator/left/force": 0, "r1/operator/left/force": 1}
    assert json.loads(rec.recording["decode_errors"]) == {"r0/operator/left/force": 0, "r1/operator/left/force": 1}
    assert {ch.topic for _, ch, _ in msgs} == {"locoman/r0/operator/left/force", "locoman/r1/operator/left/force"}
    assert {sc.name for sc, _, _ in msgs} == {SCHEMA_PREFIX + "OperatorForce"}
