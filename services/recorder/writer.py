"""The recorder's core, without Zenoh: what arrived on the wire, written into self-contained MCAP files.

- One channel per key (topic = the full key, e.g. `locoman/centauro/vtr/left`), message encoding `json`.
  A stream with a registered message type gets a JSON Schema (`foxglove_schema(tp)`, schema encoding
  `jsonschema`, one schema record per type); other keys (`params/<svc>` change requests) are schemaless.
- The payload is written byte for byte, valid or not: the file is the truth of what was on the wire.
  Undecodable payloads are counted per channel (`decode_errors`).
- log time = receive time [ns, wall epoch derived from CLOCK_MONOTONIC: the caller passes it];
  publish time = the message's `stamp_ns` (sim time) when it has one, else the log time;
  sequence = the message's `seq` (mod 2^32).
- Sequence gaps are counted per key (`ChannelStats.gaps`: messages missing between two consecutive seqs
  of one publisher; a seq that goes back means a publisher (re)started and is counted in `resets`).
- Chunks are zstd-compressed and flushed every `flush_s` of log time, so a killed recorder loses at most
  that much; `locoman recover` rebuilds such a file.
- The file starts with a `locoman.session` metadata record (graph config, version, git commit of the running
  code (`software_commit`, see `locoman.version`), model hash) and the
  model files and graph config as attachments; `close()` adds a `locoman.recording` metadata record with
  the per-channel counts (messages, gaps, decode errors) and finishes the index.
- Split by size (`split_mb`) or duration (`split_s`): the next file is `<stem>_001.mcap`, `_002`, ...
  Every file is self-contained (its own metadata, attachments, schemas).
"""

from __future__ import annotations

import fnmatch
import hashlib
import json
import time
from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import IO

import msgspec
from mcap.well_known import MessageEncoding, SchemaEncoding

import locoman
from locoman.schemas.config import GraphConfig
from locoman.schemas.messages import HEAD, foxglove_schema, message_type
from locoman.version import software_commit

from .mcap_out import McapWriter

META_SESSION = "locoman.session"  # written first: graph config, version, commit, model hash
META_RECORDING = "locoman.recording"  # written at close: per-channel counts
SCHEMA_PREFIX = "locoman."  # schema name = SCHEMA_PREFIX + type name
SEQ_MOD = 1 << 32  # MCAP sequence is uint32


@dataclass
class ChannelStats:
    """Counts of one key. `gaps` are messages missing between consecutive seqs of one publisher."""

    stream: str
    messages: int = 0
    bytes: int = 0  # payload bytes [B]
    decode_errors: int = 0  # payload not valid for its stream's type (or not a JSON object)
    gaps: int = 0  # messages lost (seq jumped forward by more than 1)
    gap_events: int = 0  # how many jumps
    resets: int = 0  # seq went back: a publisher (re)started or a second publisher on this key
    repeats: int = 0  # the same seq again (e.g. several senders of `estop` with seq 0)
    first_seq: int = -1  # seq of the first message recorded (> 0: the publisher was running before)
    last_seq: int = -1
    last_ns: int = 0  # log time of the newest message [ns]
    gap_at: list[tuple[int, int]] = field(default_factory=list)  # (seq before, messages lost): the first 20

    GAP_LOG = 20

    def on_seq(self, s: int) -> int:
        """Account for seq `s`; returns the number of messages lost just before it."""
        last, self.last_seq = self.last_seq, s
        if last < 0:
            self.first_seq = s
            return 0
        d = s - last
        if d == 1:
            return 0
        if d > 1:
            self.gaps += d - 1
            self.gap_events += 1
            if len(self.gap_at) < self.GAP_LOG:
                self.gap_at.append((last, d - 1))
            return d - 1
        if d == 0:
            self.repeats += 1
        else:
            self.resets += 1
        return 0

    def copy(self) -> ChannelStats:
        return replace(self, gap_at=list(self.gap_at))

    def minus(self, base: ChannelStats | None) -> ChannelStats:
        """Counts since `base` (a copy taken earlier), for one file of a split recording."""
        out = self.copy()
        if base is None:
            return out
        out.gap_at = self.gap_at[len(base.gap_at):]
        for f in ("messages", "bytes", "decode_errors", "gaps", "gap_events", "resets", "repeats"):
            setattr(out, f, getattr(self, f) - getattr(base, f))
        out.first_seq = base.last_seq + 1 if base.last_seq >= 0 else self.first_seq
        return out


@dataclass(frozen=True)
class Attachment:
    name: str
    media_type: str
    data: bytes
    create_time: int = 0  # [ns] wall epoch


@dataclass
class _Channel:
    """Per key: its stats (across files), its decoder, and its channel id in the current file (0: none)."""

    stats: ChannelStats
    tp: type | None
    decoder: msgspec.json.Decoder | None
    cid: int = 0


def wall_offset_ns() -> int:
    """Add to `time.monotonic_ns()` to get a wall-epoch time [ns]: taken once, used for every log time of
    a recording, so log times are monotonic and comparable with the publishers' `t_pub_ns` (monotonic)."""
    return time.time_ns() - time.monotonic_ns()


def model_files(graph: GraphConfig) -> list[Path]:
    """The robot model files a session depends on: robot_models/centauro/*.xml (+ a custom sim scene)."""
    from locoman.robot_models import CENTAURO_DIR

    files = sorted(CENTAURO_DIR.glob("*.xml"))
    if graph.sim.scene:
        p = Path(graph.sim.scene).resolve()
        if p.is_file() and p not in files:
            files.append(p)
    return files


def model_hash(files: Iterable[Path]) -> str:
    """sha256 over the model files, in the given order (file name, NUL, content, per file)."""
    h = hashlib.sha256()
    for p in files:
        h.update(p.name.encode() + b"\0" + p.read_bytes())
    return "sha256:" + h.hexdigest()


def graph_json(graph: GraphConfig) -> bytes:
    """The resolved graph config as JSON, with the Zenoh password (if any) redacted."""
    d = msgspec.to_builtins(graph)
    if d.get("zenoh", {}).get("password"):
        d["zenoh"]["password"] = "<redacted>"
    return json.dumps(d, indent=1, sort_keys=True).encode()


def session_info(graph: GraphConfig, offset_ns: int) -> tuple[dict[str, str], list[Attachment]]:
    """The `locoman.session` metadata and the attachments that make a recording self-contained."""
    files = model_files(graph)
    gj = graph_json(graph)
    meta = {
        "graph_config": gj.decode(),
        "software_version": locoman.__version__,
        "software_commit": software_commit(),  # git HEAD of the running code (+ "-dirty"), "" if not a checkout
        "robot": graph.robot,
        "robot_model_hash": model_hash(files),
        "robot_model_files": json.dumps([p.name for p in files]),
        "clock": graph.clock,
        "rate_hz": repr(graph.rate_hz),
        "log_time": "receive time [ns]: CLOCK_MONOTONIC + log_time_offset_ns (wall epoch)",
        "log_time_offset_ns": str(offset_ns),
        "publish_time": "message stamp_ns (sim time) when it has one, else log time [ns]",
    }
    now = time.time_ns()
    atts = [Attachment("graph.json", "application/json", gj, now)]
    atts += [Attachment(f"robot_models/{p.parent.name}/{p.name}", "application/xml", p.read_bytes(),
                        p.stat().st_mtime_ns) for p in files]
    return meta, atts


def split_path(path: Path, index: int) -> Path:
    """File `index` of a split recording: 0 is `path` itself, then `<stem>_001<suffix>`, ..."""
    return path if index == 0 else path.with_name(f"{path.stem}_{index:03d}{path.suffix}")


def free_path(path: Path) -> Path:
    """`path`, or `<stem>-1<suffix>`, `-2`, ... if it exists (a restarted recorder keeps the crashed file)."""
    p, i = path, 0
    while p.exists() or split_path(p, 1).exists():
        i += 1
        p = path.with_name(f"{path.stem}-{i}{path.suffix}")
    return p


class SessionWriter:
    """Writes received messages into MCAP. Not thread-safe: one thread calls write/tick/close."""

    def __init__(self, path: str | Path, *, prefix: str | Iterable[str] = "", meta: dict[str, str] | None = None,
                 attachments: Iterable[Attachment] = (), flush_s: float = 0.5, split_mb: float = 0.0,
                 split_s: float = 0.0, exclude: Iterable[str] = (), validate: bool = True,
                 chunk_size: int = 1 << 20) -> None:
        self.base = Path(path)
        """prefix: the key prefix of the robot recorded (`locoman/<robot>`), stripped for the stream's name and
        type; several (one per robot): each key's own, and a channel's stream is named `<robot>/<stream>`."""
        ps = [prefix] if isinstance(prefix, str) else list(prefix)
        self.prefixes = tuple(p if p.endswith("/") else p + "/" for p in ps if p)
        self.prefix = self.prefixes[0] if self.prefixes else ""
        self.meta = dict(meta or {})
        self.attachments = list(attachments)
        self.validate = validate
        self.chunk_size = chunk_size
        self.set_params(flush_s=flush_s, split_mb=split_mb, split_s=split_s, exclude=exclude)
        self.channels: dict[str, _Channel] = {}
        self.paths: list[Path] = []
        self.messages = 0
        self.excluded = 0
        self._file_base: dict[str, ChannelStats] = {}  # stats at the start of the current file
        self._f: IO[bytes] | None = None
        self._w: McapWriter | None = None
        self._schemas: dict[str, int] = {}
        self._t_file = self._t_flush = -1  # log time of the file start / last flush [ns]; -1: no message yet
        self._n_since_size = 0
        self._open(0, -1)

    # ---- config ----------------------------------------------------------------------------------
    def set_params(self, *, flush_s: float, split_mb: float, split_s: float, exclude: Iterable[str]) -> None:
        """Change the flush period, split limits and exclude globs (live, from `params/recorder`)."""
        if flush_s <= 0:
            raise ValueError(f"flush_s must be > 0, got {flush_s}")
        self.flush_ns = int(flush_s * 1e9)
        self.split_bytes = int(split_mb * 1e6)
        self.split_ns = int(split_s * 1e9)
        self.exclude = tuple(exclude)
        self._excluded_keys: dict[str, bool] = {}

    def _is_excluded(self, key: str, stream: str) -> bool:
        v = self._excluded_keys.get(key)
        if v is None:
            v = self._excluded_keys[key] = any(fnmatch.fnmatchcase(stream, g) for g in self.exclude)
        return v

    # ---- files -----------------------------------------------------------------------------------
    def _open(self, index: int, t_ns: int) -> None:
        p = split_path(self.base, index)
        p.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(p, "wb")  # noqa: SIM115 - closed in _close_file
        w = McapWriter(self._f, chunk_size=self.chunk_size)
        w.start(profile="", library=f"locoman {locoman.__version__}")
        w.add_metadata(META_SESSION, self.meta | {"file_index": str(index)})
        for a in self.attachments:
            w.add_attachment(create_time=a.create_time, log_time=t_ns if t_ns >= 0 else time.time_ns(), name=a.name,
                             media_type=a.media_type, data=a.data)
        w.flush()
        self._w = w
        self.paths.append(p)
        self._schemas = {}
        for ch in self.channels.values():
            ch.cid = 0
        self._file_base = {k: ch.stats.copy() for k, ch in self.channels.items()}
        self._t_file = self._t_flush = t_ns

    def file_stats(self) -> dict[str, ChannelStats]:
        """Per-key counts of the current file."""
        return {k: ch.stats.minus(self._file_base.get(k)) for k, ch in self.channels.items()}

    def _close_file(self) -> None:
        w = self._w
        assert w is not None and self._f is not None
        st = self.file_stats()
        w.add_metadata(META_RECORDING, recording_metadata(st) | {
            "file_index": str(len(self.paths) - 1), "excluded_messages": str(self.excluded)})
        w.finish()
        self._f.close()
        self._w = self._f = None

    def _roll(self, t_ns: int) -> None:
        self._close_file()
        self._open(len(self.paths), t_ns)

    # ---- messages --------------------------------------------------------------------------------
    def _channel(self, key: str) -> _Channel:
        p = next((p for p in self.prefixes if key.startswith(p)), "")
        stream = key[len(p):]
        tp = message_type(stream)
        dec = msgspec.json.Decoder(tp) if (tp is not None and self.validate) else None
        name = f"{p.rstrip('/').rsplit('/', 1)[-1]}/{stream}" if p and len(self.prefixes) > 1 else stream
        ch = self.channels[key] = _Channel(ChannelStats(name), tp, dec)
        return ch

    def _register(self, key: str, ch: _Channel) -> int:
        w = self._w
        assert w is not None
        sid = 0
        if ch.tp is not None:
            name = SCHEMA_PREFIX + ch.tp.__name__
            sid = self._schemas.get(name, 0)
            if not sid:
                sid = self._schemas[name] = w.register_schema(
                    name=name, encoding=SchemaEncoding.JSONSchema,
                    data=json.dumps(foxglove_schema(ch.tp)).encode())
        ch.cid = w.register_channel(topic=key, message_encoding=MessageEncoding.JSON, schema_id=sid,
                                    metadata={"stream": ch.stats.stream,
                                              "type": ch.tp.__name__ if ch.tp else ""})
        return ch.cid

    def write(self, key: str, data: bytes, log_ns: int) -> None:
        """Record one payload received on `key` at `log_ns` [ns]."""
        ch = self.channels.get(key)
        if ch is None:
            ch = self._channel(key)
        st = ch.stats
        if self._t_file < 0:
            self._t_file = self._t_flush = log_ns
        if self.exclude and self._is_excluded(key, st.stream):
            self.excluded += 1
            return
        stamp = seq = None
        try:
            m = ch.decoder.decode(data) if ch.decoder is not None else HEAD.decode(data)
            stamp, seq = getattr(m, "stamp_ns", None), getattr(m, "seq", None)
        except msgspec.DecodeError:
            st.decode_errors += 1
            try:  # invalid for its type, but maybe still a JSON object with a seq: keep counting gaps
                h = HEAD.decode(data)
                stamp, seq = h.stamp_ns, h.seq
            except msgspec.DecodeError:
                pass
        if seq is not None and seq >= 0:
            st.on_seq(seq)
        else:
            seq = 0
        if stamp is None or stamp < 0:
            stamp = log_ns
        cid = ch.cid or self._register(key, ch)
        self._w.add_message(channel_id=cid, log_time=log_ns, data=data, publish_time=stamp,  # type: ignore[union-attr]
                            sequence=seq % SEQ_MOD)
        st.messages += 1
        st.bytes += len(data)
        st.last_ns = log_ns
        self.messages += 1
        self._n_since_size += 1
        if log_ns - self._t_flush >= self.flush_ns:
            self.tick(log_ns)
        elif self.split_ns and log_ns - self._t_file >= self.split_ns:
            self._roll(log_ns)
        elif self.split_bytes and self._n_since_size >= 1024:
            self._n_since_size = 0
            if self._w.written >= self.split_bytes:  # type: ignore[union-attr]
                self._roll(log_ns)

    def tick(self, now_ns: int) -> None:
        """Flush the chunk in progress if `flush_s` has passed, and split by duration or size: call it when
        idle too (with the same clock as the log times)."""
        if self._w is None or self._t_file < 0:
            return
        if now_ns - self._t_flush >= self.flush_ns:
            self._w.flush()
            self._t_flush = now_ns
            if self.split_bytes and self._w.written >= self.split_bytes:
                self._roll(now_ns)
                return
        if self.split_ns and now_ns - self._t_file >= self.split_ns:
            self._roll(now_ns)

    def close(self) -> dict[str, ChannelStats]:
        """Finish the current file (summary, index, `locoman.recording` counts); returns the per-key counts
        of the whole recording."""
        if self._w is not None:
            self._close_file()
        return self.stats()

    def stats(self) -> dict[str, ChannelStats]:
        return {k: ch.stats for k, ch in self.channels.items()}

    @property
    def gaps(self) -> int:
        return sum(ch.stats.gaps for ch in self.channels.values())

    @property
    def decode_errors(self) -> int:
        return sum(ch.stats.decode_errors for ch in self.channels.values())


def recording_metadata(stats: dict[str, ChannelStats], complete: bool = True, **extra: str) -> dict[str, str]:
    """The `locoman.recording` metadata record: per-stream counts (JSON objects keyed by stream)."""
    per = {s.stream: s for s in stats.values()}

    def col(f: str) -> str:
        return json.dumps({k: getattr(s, f) for k, s in sorted(per.items())})

    return {
        "complete": "true" if complete else "false",
        "messages": col("messages"),
        "gaps": col("gaps"),
        "gap_events": col("gap_events"),
        "decode_errors": col("decode_errors"),
        "resets": col("resets"),
        "repeats": col("repeats"),
        "first_seq": col("first_seq"),
        "last_seq": col("last_seq"),
        "gap_at": json.dumps({k: s.gap_at for k, s in sorted(per.items()) if s.gap_at}),
        "total_messages": str(sum(s.messages for s in per.values())),
        "total_gaps": str(sum(s.gaps for s in per.values())),
        "total_decode_errors": str(sum(s.decode_errors for s in per.values())),
    } | extra


def format_summary(stats: dict[str, ChannelStats], paths: Iterable[Path]) -> str:
    """The end-of-recording report: files, totals, and every stream with gaps, resets or decode errors."""
    st = list(stats.values())
    n = sum(s.messages for s in st)
    gaps = sum(s.gaps for s in st)
    bad = sum(s.decode_errors for s in st)
    files = ", ".join(str(p) for p in paths)
    lines = [f"recorded {n} messages on {len(st)} channels into {files}; "
             f"sequence gaps: {gaps}; decode errors: {bad}"]
    for s in sorted(st, key=lambda s: s.stream):
        notes = []
        if s.gaps:
            at = ", ".join(f"{n} after seq {q}" for q, n in s.gap_at[:5])
            notes.append(f"{s.gaps} lost in {s.gap_events} gaps ({at}{', ...' if s.gap_events > 5 else ''})")
        if s.resets:
            notes.append(f"{s.resets} seq resets (publisher restarts)")
        if s.decode_errors:
            notes.append(f"{s.decode_errors} decode errors")
        if notes:
            lines.append(f"  {s.stream}: {s.messages} messages, " + ", ".join(notes))
    return "\n".join(lines)


@dataclass
class RecordingMeta:
    """A recorded file, read back: per-stream counts from its `locoman.recording` record (if complete)."""

    session: dict[str, str] = field(default_factory=dict)
    recording: dict[str, str] = field(default_factory=dict)

    @property
    def gaps(self) -> dict[str, int]:
        return json.loads(self.recording.get("gaps", "{}"))

    @property
    def messages(self) -> dict[str, int]:
        return json.loads(self.recording.get("messages", "{}"))


def read_recording_meta(reader) -> RecordingMeta:
    """The locoman metadata records of an MCAP reader (`mcap.reader.make_reader(f)`)."""
    out = RecordingMeta()
    for rec in reader.iter_metadata():
        if rec.name == META_SESSION:
            out.session = dict(rec.metadata)
        elif rec.name == META_RECORDING:
            out.recording = dict(rec.metadata)
    return out
