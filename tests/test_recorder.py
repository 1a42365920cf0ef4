"""The recorder in a real graph (real processes, Zenoh on loopback): a recorded session is complete and
self-describing (every message validates against its channel's JSON Schema and its msgspec type; the
counts match what the publishers' diag says they sent); a SIGKILLed recorder's file is recovered up to its
last flush; a standalone `locoman record` closes its file complete on SIGTERM."""

from __future__ import annotations

import ctypes
import io
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import jsonschema
import msgspec
import pytest
import zenoh
from graphs import Graph, wait_for
from mcap.reader import NonSeekingReader, make_reader

import locoman
from locoman.graph_client import ParamsError
from locoman.recorder.writer import model_files, model_hash, read_recording_meta
from locoman.registry import SERVICES
from locoman.schemas.config import CONTROL_RATE_HZ, GraphConfig
from locoman.schemas.messages import Diag, message_type

PUBLISHERS = ("vtr", "arm", "base", "ingest")  # publish only on state ticks


def read_all(path: Path):
    with open(path, "rb") as f:
        r = make_reader(f)
        summary = r.get_summary()
        msgs = list(r.iter_messages(log_time_order=True))
        meta = read_recording_meta(r)
        atts = {a.name: a.data for a in r.iter_attachments()}
    return summary, msgs, meta, atts


def cli(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "locoman.cli", *args], capture_output=True, text=True,
                          timeout=timeout)


class _Seq(msgspec.Struct):
    seq: int


class Timed:
    """A subscriber keeping (monotonic receive time [ns], seq) of each `state/joints` message."""

    def __init__(self, g: Graph) -> None:
        self.rx: list[tuple[int, int]] = []
        self.lock = threading.Lock()
        dec = msgspec.json.Decoder(_Seq)

        def cb(s) -> None:
            t = time.monotonic_ns()
            with self.lock:
                self.rx.append((t, dec.decode(s.payload.to_bytes()).seq))

        self.sub = g.session.declare_subscriber(g.keys.state_joints, cb)

    def snapshot(self) -> list[tuple[int, int]]:
        with self.lock:
            return list(self.rx)


def test_recorded_session_is_complete_and_valid(tmp_path):
    out = tmp_path / "session.mcap"
    g = Graph({"clock": "lockstep", "sim": {"duration_s": 0.4}, "recorder": {"out": str(out)}},
              enable=("recorder",), disable=("panel",), paused=True)
    with g:
        diags = g.collect("diag/*", Diag)
        g.go()  # the 0.4 s of sim must not be over before this test's session has met the graph
        assert g.params("recorder", {"flush_s": 0.25})["flush_s"] == 0.25  # live params
        with pytest.raises(ParamsError, match="cannot change at run time"):
            g.params("recorder", {"out": str(tmp_path / "elsewhere.mcap")})
        wait_for(lambda: g.proc("sim").poll() is not None, 120, "the sim to finish its 0.4 s")
        t_end = time.monotonic_ns()

        def settled() -> dict[str, Diag] | None:
            # two diags of each publisher after the sim stopped, with the same counts: nothing in flight
            last: dict[str, list[Diag]] = {}
            for d in diags.snapshot():
                if d.t_pub_ns > t_end:
                    last.setdefault(d.service, []).append(d)
            if all(len(last.get(s, [])) >= 2 and last[s][-1].published == last[s][-2].published
                   for s in PUBLISHERS):
                return {s: last[s][-1] for s in PUBLISHERS}
            return None

        final = wait_for(settled, 30, "the publishers' diag counts to settle")
        assert g.proc("sim").returncode == 0
    assert not list(tmp_path.glob("session-*.mcap"))  # one recorder, one file

    summary, msgs, meta, atts = read_all(out)
    assert summary.statistics.message_count == len(msgs) > 0
    # every message decodes as its stream's type and validates against its channel's JSON Schema
    validators = {sid: jsonschema.Draft202012Validator(json.loads(sc.data)) for sid, sc in summary.schemas.items()}
    decoders: dict[str, msgspec.json.Decoder] = {}
    count: dict[str, int] = {}
    seqs: dict[str, list[int]] = {}
    for sc, ch, m in msgs:
        stream = ch.metadata["stream"]
        assert ch.topic == f"{g.keys.prefix}/{stream}" and ch.message_encoding == "json"
        count[stream] = count.get(stream, 0) + 1
        obj = json.loads(m.data)
        tp = message_type(stream)
        if tp is None:  # params change requests, liveliness: schemaless JSON channels
            assert ch.schema_id == 0
            continue
        assert sc is not None and sc.encoding == "jsonschema" and sc.name == f"locoman.{tp.__name__}"
        validators[ch.schema_id].validate(obj)
        dec = decoders.setdefault(stream, msgspec.json.Decoder(tp))
        msg = dec.decode(m.data)
        assert m.sequence == msg.seq
        if hasattr(msg, "stamp_ns"):
            assert m.publish_time == msg.stamp_ns
        seqs.setdefault(stream, []).append(msg.seq)
    # the view mirrors (@view/..., copies for displays) are not recorded: `**` does not match a verbatim chunk
    assert "state/joints" in count and not [st for st in count if st.startswith("@view")]
    # counts per channel = what each publisher says it sent (its final diag)
    for svc, d in final.items():
        for stream, n in d.published.items():
            assert count.get(stream, 0) == n, f"{stream} (from {svc}): recorded {count.get(stream, 0)}, sent {n}"
    # the sim stopped without a final diag: its streams must be contiguous from seq 0
    for stream in ("state/joints", "state/scene"):
        assert seqs[stream] == list(range(len(seqs[stream]))), stream
    assert count["state/joints"] >= 0.4 * CONTROL_RATE_HZ  # 0.4 s at the default rate (+ the final state)
    for stream in ("cmd/arm", "cmd/base", "vtr"):  # both arms in one message
        assert count[stream] > 0 and seqs[stream] == list(range(count[stream])), stream
    assert "@alive/sim" in count  # liveliness changes are recorded too
    # the file's own account: no gaps, nothing failed to decode, and it says so
    assert meta.recording["complete"] == "true"
    assert all(v == 0 for v in meta.gaps.values()) and meta.recording["total_decode_errors"] == "0"
    assert meta.messages == count
    # self-contained: config, version, model hash and files
    cfg = msgspec.json.decode(meta.session["graph_config"].encode(), type=GraphConfig)
    assert cfg == g.graph
    assert meta.session["software_version"] == locoman.__version__
    assert meta.session["robot_model_hash"] == model_hash(model_files(g.graph))
    assert msgspec.json.decode(atts["graph.json"], type=GraphConfig) == g.graph
    for p in model_files(g.graph):
        assert atts[f"robot_models/centauro/{p.name}"] == p.read_bytes()
    assert "sequence gaps: 0" in g.logs()


def test_sigkill_then_recover_and_standalone_record(tmp_path):
    out = tmp_path / "live.mcap"
    flush_s = 0.2
    g = Graph({"rate_hz": 250.0, "recorder": {"out": str(out), "flush_s": flush_s}}, enable=("recorder",),
              disable=("panel",))
    with g:
        rx = Timed(g)
        rec_diag = g.collect("diag/recorder", Diag)
        # a standalone recorder beside the graph's own one
        solo = tmp_path / "solo.mcap"
        solo_log = open(tmp_path / "solo.log", "w+")  # noqa: SIM115 - a file, not a pipe that could fill up
        proc = subprocess.Popen([sys.executable, "-m", "locoman.cli", "record", str(solo), "--set",
                                 f"zenoh.connect={json.dumps(g.graph.zenoh.connect)}"],
                                stdout=solo_log, stderr=subprocess.STDOUT, text=True)
        try:
            solo_key = g.keys.alive(f"record-{proc.pid}")
            wait_for(lambda: any(r.ok for r in g.session.liveliness().get(solo_key, timeout=1.0)), 60,
                     "the standalone recorder to be up")
            n0 = len(rx.snapshot())
            wait_for(lambda: len(rx.snapshot()) > n0 + 250, 60, "1 s of state after it came up")
            rec = g.proc("recorder")
            wait_for(lambda: len(rx.snapshot()) > 500, 60, "2 s of state")
            # The flush bound is about what the recorder has taken in: kill it when its diag says it keeps up
            # (its queue is empty; a CPU-starved recorder lags, and a kill loses what it had not processed).
            n_d = len(rec_diag)
            wait_for(lambda: any(d.counters.get("queue", 1e9) < 50 for d in rec_diag.snapshot()[n_d:]), 60,
                     "a recorder diag with an empty queue")
            on_disk = out.read_bytes()  # what had been flushed just before the kill
            t_kill = time.monotonic_ns()
            rec.kill()
            rec.wait(10)
            seen = rx.snapshot()
            proc.send_signal(signal.SIGTERM)
            proc.wait(60)
        finally:
            if proc.poll() is None:
                proc.kill()
            solo_log.seek(0)
            solo_out = solo_log.read()
            solo_log.close()
        # its exit code says whether anything was lost (a recorder joining a running graph over a loaded
        # machine can see Zenoh drop a link; it must then report the gaps, and the file must say the same)
        solo_gaps = int(solo_out.split("sequence gaps: ")[1].split(";")[0])
        assert proc.returncode == (1 if solo_gaps else 0), solo_out
        # the launcher restarts the killed recorder; it must not overwrite the crashed file
        wait_for(lambda: (tmp_path / "live-1.mcap").exists(), 60, "the restarted recorder's new file")
        # and let it record a while (its diag counts what it has written) before the graph stops
        n_d = len(rec_diag)
        wait_for(lambda: any(d.counters.get("recorded", 0) > 3000 for d in rec_diag.snapshot()[n_d:]), 60,
                 "the restarted recorder to have recorded 3000 messages (about 1.5 s)")

    # the crashed file: no footer; recover rebuilds an indexed file with everything up to the last flush
    try:
        with open(out, "rb") as f:
            make_reader(f).get_summary()
        raise AssertionError("a SIGKILLed recording should have no summary")
    except Exception as e:  # noqa: BLE001 - any reader error is the expected outcome
        assert not isinstance(e, AssertionError), e
    fixed = tmp_path / "fixed.mcap"
    r = cli("recover", str(out), "-o", str(fixed))
    assert r.returncode == 0, r.stderr
    assert "truncated" in r.stdout
    summary, msgs, meta, atts = read_all(fixed)
    assert summary.statistics.message_count == len(msgs) > 0
    flushed = 0
    with pytest.raises(Exception):  # noqa: B017, PT011 - the snapshot ends inside a record: any read error
        for _ in NonSeekingReader(io.BytesIO(on_disk)).iter_messages(log_time_order=False):
            flushed += 1
    assert len(msgs) >= flushed > 0  # everything flushed before the kill is in the recovered file
    got = [m.sequence for _, ch, m in msgs if ch.metadata["stream"] == "state/joints"]
    assert got == list(range(len(got)))  # from the first tick, no gap
    margin_ns = int((flush_s + 0.8) * 1e9)  # "a SIGKILL loses at most the last second"
    old = [seq for t, seq in seen if t < t_kill - margin_ns]
    assert old and max(old) <= got[-1], f"lost flushed messages: last recovered {got[-1]}, seen {max(old)}"
    assert meta.recording["recovered"] == "true" and meta.gaps.get("state/joints") == 0
    assert meta.session["software_version"] == locoman.__version__ and "graph.json" in atts

    # the restarted recorder and the standalone one closed their files complete and indexed
    for p in (tmp_path / "live-1.mcap", solo):
        summary, msgs, meta, _ = read_all(p)
        assert meta.recording["complete"] == "true", p
        js = [m.sequence for _, ch, m in msgs if ch.metadata["stream"] == "state/joints"]
        assert len(js) > 100 and js[-1] - js[0] + 1 - len(js) == meta.gaps["state/joints"], p
    assert int(read_all(solo)[2].recording["total_gaps"]) == solo_gaps
    assert os.path.getsize(solo) > 0


def test_record_cli_duration_and_no_overwrite(tmp_path):
    """`locoman record FILE --duration S` against a graph (here only its router): stops by itself, the file
    is complete, with the liveliness it saw; an existing FILE is refused unless --force."""
    out = tmp_path / "idle.mcap"
    with Graph(disable=tuple(n for n in SERVICES if n != "router")) as g:
        connect = f"zenoh.connect={json.dumps(g.graph.zenoh.connect)}"
        r = cli("record", str(out), "--duration", "1.5", "--set", connect)
        assert r.returncode == 0, r.stdout + r.stderr
        assert "sequence gaps: 0" in r.stdout
        again = cli("record", str(out), "--duration", "0.1", "--set", connect)
        assert again.returncode == 2 and "exists" in again.stderr
    summary, msgs, meta, atts = read_all(out)
    assert meta.recording["complete"] == "true" and "graph.json" in atts
    streams = {ch.metadata["stream"] for _, ch, _ in msgs}
    assert "@alive/router" in streams


def _standalone_recorder(g: Graph, out: Path) -> subprocess.Popen:
    """`locoman record OUT` on the graph's router, started and up (its liveliness token seen)."""
    proc = subprocess.Popen([sys.executable, "-m", "locoman.cli", "record", str(out), "--set",
                             f"zenoh.connect={json.dumps(g.graph.zenoh.connect)}"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    key = g.keys.alive(f"record-{proc.pid}")
    try:
        wait_for(lambda: any(r.ok for r in g.session.liveliness().get(key, timeout=1.0)), 60, "the recorder to be up")
    except BaseException:
        proc.kill()
        proc.wait()
        raise
    return proc


def _tgkill(pid: int, tid: int, sig: int) -> None:
    """Send `sig` to thread `tid` of process `pid` (Linux tgkill(2): what the kernel does to a process-directed
    signal when it picks that thread)."""
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.syscall(234, pid, tid, sig) != 0:  # 234: SYS_tgkill on x86_64
        raise OSError(ctypes.get_errno(), f"tgkill({pid}, {tid}, {sig})")


def test_a_stop_signal_taken_by_a_zenoh_thread_still_stops_the_recorder(tmp_path):
    """The kernel hands a process-directed SIGTERM to any thread that does not block it, here one of Zenoh's; Python
    runs the handler on the main thread only, when it wakes. A main thread parked in `Event.wait()` never woke, and
    `locoman record` did not stop (CI, test_sigkill_then_recover_and_standalone_record: 60 s, then killed, its file
    unfinished). It must stop, and finish its file, whichever thread takes the signal."""
    out = tmp_path / "signal.mcap"
    with Graph(disable=tuple(s for s in SERVICES if s != "router")) as g:
        proc = _standalone_recorder(g, out)
        try:
            task = Path(f"/proc/{proc.pid}/task")
            names = {int(t.name): (t / "comm").read_text().strip() for t in task.iterdir()}
            zenoh_threads = [t for t, n in names.items() if t != proc.pid and n not in ("python", "python3")
                             and not n.startswith(("recorder", "diag", "Thread"))]
            assert zenoh_threads, names
            _tgkill(proc.pid, zenoh_threads[0], signal.SIGTERM)
            try:
                out_text, _ = proc.communicate(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                raise AssertionError(f"SIGTERM taken by thread {names[zenoh_threads[0]]!r}: the recorder did "
                                     "not stop within 30 s") from None
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    assert proc.returncode == 0, out_text
    summary, _, meta, _ = read_all(out)
    assert meta.recording["complete"] == "true"


def test_a_stopped_recorder_keeps_what_was_in_flight(tmp_path):
    """A recorder stopped (SIGTERM) right after a burst: the messages already sent when it was told to stop, still on
    their way to it, are in the file (it records until the stream has gone quiet, within a bound)."""
    out, n = tmp_path / "burst.mcap", 3000
    with Graph(disable=tuple(s for s in SERVICES if s != "router")) as g:
        proc = _standalone_recorder(g, out)
        try:
            # (BLOCK, as the graph's streams: a DROP publisher may lose some of a burst itself, before the recorder)
            pub = g.session.declare_publisher(f"{g.keys.prefix}/diag/burst",
                                              congestion_control=zenoh.CongestionControl.BLOCK)
            for i in range(n):
                pub.put(msgspec.json.encode(Diag(service="burst", t_pub_ns=time.monotonic_ns(), seq=i, uptime_s=0.0,
                                                 rates_hz={}, ages_ms={}, received={}, rejected={}, published={},
                                                 latency={})))
            proc.send_signal(signal.SIGTERM)
            text, _ = proc.communicate(timeout=60)
        finally:
            if proc.poll() is None:
                proc.kill()
    assert proc.returncode == 0, text
    _, msgs, meta, _ = read_all(out)
    got = [m.sequence for _, ch, m in msgs if ch.metadata["stream"] == "diag/burst"]
    assert meta.recording["complete"] == "true"
    assert got == list(range(n)), f"{len(got)} of {n} recorded (the last {got[-1] if got else None})"
