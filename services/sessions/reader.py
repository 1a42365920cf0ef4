"""A recorded session (MCAP, as the recorder writes it), read back into per-stream lists of msgspec Structs.

Shared by `locoman resim` and `locoman report`. Pure: no Zenoh, no processes.

The file format (the recorder's contract): one channel per Zenoh key, topic = the full key
(`locoman/<robot>/vtr/left`), message encoding `json`; log time = receive time [ns], publish time = the
message's `stamp_ns` (sim time), sequence = its `seq`; a metadata record with the resolved graph config
(`locoman.session`/`graph_config`; the older contract name `locoman`/`graph` is read too).

The streams that carry both arms (`vtr`, `cmd/arm`) are also read as the per-arm streams (`vtr/<arm>`,
`cmd/arm/<arm>`) that recordings made before they did hold, so the tools read either kind of file the same way.

The file is read sequentially, so a truncated one (a killed recorder) is read up to its last complete chunk
(`truncated` says so). Messages that do not decode as their stream's type are counted in `decode_errors`
and left out. Streams without a message type (liveliness `@alive/*`, `params/<svc>` change requests) are
kept as plain JSON values.
"""

from __future__ import annotations

import fnmatch
import json
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec
from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, DataEnd, Footer, Message, Metadata
from mcap.stream_reader import StreamReader
from mcap.writer import MCAP0_MAGIC

from locoman.schemas.config import GraphConfig, without_removed
from locoman.schemas.keys import ROOT
from locoman.schemas.messages import PER_ARM, arm_views, message_type, per_arm_streams

# Metadata records and keys holding the resolved graph config (recorder first, then the contract's names).
GRAPH_META = (("locoman.session", "graph_config"), ("locoman", "graph"))
VERSION_KEYS = ("software_version", "version")
COMMIT_KEYS = ("software_commit",)  # git HEAD (+ "-dirty") of the code that recorded it; "" / absent: unknown
MODEL_HASH_KEYS = ("robot_model_hash", "model_hash")


class SessionError(ValueError):
    """The file cannot be read as a locoman session."""


@dataclass
class Stream:
    """One stream's messages, in receive (log time) order."""

    name: str  # below `locoman/<robot>/`, e.g. `vtr/left`
    tp: type | None  # msgspec type, None: plain JSON values
    msgs: list[Any] = field(default_factory=list)
    log_ns: list[int] = field(default_factory=list)  # receive time of each message [ns]
    publish_ns: list[int] = field(default_factory=list)  # the MCAP publish time (the stamp) [ns]
    decode_errors: int = 0


@dataclass
class Session:
    paths: list[Path]
    robot: str
    prefix: str  # `locoman/<robot>`
    metadata: dict[str, dict[str, str]]  # record name -> its key/values (the first file's, if split)
    graph_dict: dict | None  # the resolved graph config as recorded
    graph: GraphConfig | None  # the same, decoded (None if it no longer decodes with this version)
    attachments: dict[str, bytes]
    streams: dict[str, Stream]
    truncated: bool = False  # a file ended before its footer (read up to its last complete chunk)
    read_error: str = ""
    notes: list[str] = field(default_factory=list)

    # ---- access -------------------------------------------------------------------------------------
    def msgs(self, stream: str) -> list:
        """The messages of one stream (empty if it was not recorded)."""
        s = self.streams.get(stream)
        return s.msgs if s is not None else []

    def log_times(self, stream: str) -> list[int]:
        s = self.streams.get(stream)
        return s.log_ns if s is not None else []

    def matching(self, glob: str) -> dict[str, list]:
        """Streams whose name matches an fnmatch glob (`*` also matches `/`), e.g. `operator/*/force`."""
        return {n: s.msgs for n, s in sorted(self.streams.items()) if fnmatch.fnmatchcase(n, glob)}

    def by_stamp(self, stream: str) -> dict[int, Any]:
        """stamp_ns -> the first message of that stamp (a re-published tick keeps its first message)."""
        out: dict[int, Any] = {}
        for m in self.msgs(stream):
            out.setdefault(m.stamp_ns, m)
        return out

    def scene_file(self, dst: Path) -> str | None:
        """The sim scene to run or draw this session on: "" (the default scene of its base), its recorded
        `sim.scene` when that file is on this machine, else the copy it carries, rebuilt in `dst`
        (`attached_scene`). None: the recorded file is not here and the session carries no copy."""
        scene = self.graph.sim.scene if self.graph is not None else ""
        if not scene or Path(scene).is_file():
            return scene
        p = self.attached_scene(dst)
        return None if p is None else str(p)

    def attached_scene(self, dst: Path) -> Path | None:
        """The session's sim scene (`sim.scene`) rebuilt in the folder `dst` from the model files the recorder
        attached (`robot_models/<folder>/<file>.xml`: the robot's, then the scene's own folder's, so its
        includes resolve beside it), for a session whose scene file is not on this machine (an evaluation's
        patched scene, in a temporary folder since removed). None: no such scene or no attachment of it."""
        if self.graph is None or not self.graph.sim.scene:
            return None
        scene = Path(self.graph.sim.scene)
        own = f"robot_models/{scene.parent.name}/{scene.name}"
        if own not in self.attachments:
            return None
        dst.mkdir(parents=True, exist_ok=True)
        models = sorted(n for n in self.attachments if n.startswith("robot_models/") and n.endswith(".xml"))
        for n in sorted(models, key=lambda n: n.rsplit("/", 2)[-2] == scene.parent.name):  # own folder last
            (dst / Path(n).name).write_bytes(self.attachments[n])
        return dst / scene.name

    @property
    def version(self) -> str:
        return _first_key(self.metadata, VERSION_KEYS)

    @property
    def commit(self) -> str:
        """The git commit of the code that recorded the session ("" if not recorded or not a checkout)."""
        return _first_key(self.metadata, COMMIT_KEYS)

    @property
    def model_hash(self) -> str:
        return _first_key(self.metadata, MODEL_HASH_KEYS)

    @property
    def dt(self) -> float:
        """Control period [s] of the recorded graph (1 ms if the config is missing)."""
        if self.graph is not None:
            return self.graph.dt
        if self.graph_dict and "rate_hz" in self.graph_dict:
            return 1.0 / float(self.graph_dict["rate_hz"])
        return 1e-3


def _first_key(meta: dict[str, dict[str, str]], keys: Iterable[str]) -> str:
    for rec in meta.values():
        for k in keys:
            if k in rec:
                return rec[k]
    return ""


class Scan:
    """One sequential pass over an MCAP file that tolerates truncation (a killed recorder): its records up to the
    last complete one. After the pass, `complete` says whether the end of its data (DataEnd or Footer) was
    reached, and `error` what stopped it early. The one reader of locoman's files (sessions, replay)."""

    def __init__(self, path: Path) -> None:
        self.path, self.complete, self.error = Path(path), False, ""

    def __iter__(self) -> Iterator[Any]:
        with open(self.path, "rb") as f:
            try:
                for rec in StreamReader(f, record_size_limit=1 << 31).records:
                    if isinstance(rec, DataEnd | Footer):
                        self.complete = True
                        return
                    yield rec
            except (McapError, struct.error, EOFError, ValueError) as e:
                self.error = f"{self.path}: {type(e).__name__}: {e}"


def stream_of(ch: Channel, prefix: str | None) -> str:
    s = ch.metadata.get("stream") if ch.metadata else None
    if s:
        return s
    parts = ch.topic.split("/")
    if prefix and ch.topic.startswith(prefix + "/"):
        return ch.topic[len(prefix) + 1:]
    if len(parts) > 2 and parts[0] == ROOT:
        return "/".join(parts[2:])
    return ch.topic


def read_session(paths: str | Path | Iterable[str | Path], streams: Iterable[str] | None = None) -> Session:
    """Read one recorded file, or the files of a split recording in order. `streams`: fnmatch globs of the
    streams to decode (None: all); the others are skipped without decoding."""
    ps = [Path(paths)] if isinstance(paths, str | Path) else [Path(p) for p in paths]
    if not ps:
        raise SessionError("no file given")
    globs = tuple(streams) if streams is not None else None
    metadata: dict[str, dict[str, str]] = {}
    attachments: dict[str, bytes] = {}
    out: dict[str, Stream] = {}
    truncated = False
    errors: list[str] = []
    robot: str | None = None
    for p in ps:
        if not p.is_file():
            raise SessionError(f"no such file: {p}")
        with open(p, "rb") as f:
            if f.read(len(MCAP0_MAGIC)) != MCAP0_MAGIC:
                raise SessionError(f"{p} is not an MCAP file (it does not start with the MCAP magic bytes)")
        chans: dict[int, Stream | None] = {}  # channel id (per file) -> its stream, None: skipped
        decoders: dict[int, msgspec.json.Decoder] = {}
        file_meta: dict[str, dict[str, str]] = {}
        scan = Scan(p)
        for rec in scan:
            if isinstance(rec, Message):
                st = chans.get(rec.channel_id)
                if st is None:
                    continue
                try:
                    m = decoders[rec.channel_id].decode(rec.data)
                except msgspec.DecodeError:
                    st.decode_errors += 1
                    continue
                st.msgs.append(m)
                st.log_ns.append(rec.log_time)
                st.publish_ns.append(rec.publish_time)
            elif isinstance(rec, Channel):
                if robot is None:
                    robot = _robot_from(file_meta, rec.topic)
                name = stream_of(rec, f"{ROOT}/{robot}" if robot else None)
                if rec.message_encoding != "json":  # not a locoman stream (the protobuf topics of a Foxglove export)
                    chans[rec.id] = None
                    continue
                read_as = (name, *per_arm_streams(name))  # a stream of both arms is read per arm too
                if globs is not None and not any(fnmatch.fnmatchcase(n, g) for n in read_as for g in globs):
                    chans[rec.id] = None
                    continue
                tp = message_type(name)
                if name.startswith("@alive/"):
                    tp = None
                st = out.setdefault(name, Stream(name, tp))
                chans[rec.id] = st
                decoders[rec.id] = msgspec.json.Decoder(tp) if tp is not None else msgspec.json.Decoder()
            elif isinstance(rec, Metadata):
                file_meta.setdefault(rec.name, dict(rec.metadata))
            elif isinstance(rec, Attachment):
                attachments.setdefault(rec.name, bytes(rec.data))
        complete = scan.complete
        if scan.error:
            errors.append(scan.error)
        if not complete:
            truncated = True
        for k, v in file_meta.items():
            metadata.setdefault(k, v)
    for st in out.values():  # receive order (split files and chunks are already in order; stable anyway)
        if any(b < a for a, b in zip(st.log_ns, st.log_ns[1:], strict=False)):
            order = sorted(range(len(st.log_ns)), key=st.log_ns.__getitem__)
            st.msgs = [st.msgs[i] for i in order]
            st.log_ns = [st.log_ns[i] for i in order]
            st.publish_ns = [st.publish_ns[i] for i in order]
    for st in [st for st in out.values() if per_arm_streams(st.name)]:
        _read_per_arm(st, out)
    graph_dict, graph, notes = _graph(metadata, attachments)
    if robot is None:
        robot = (graph_dict or {}).get("robot") or "centauro"
    if truncated:
        notes.append("the file has no footer (truncated): read up to its last complete chunk"
                     + (f" ({errors[0]})" if errors else ""))
    return Session(paths=ps, robot=robot, prefix=f"{ROOT}/{robot}", metadata=metadata, graph_dict=graph_dict,
                   graph=graph, attachments=attachments, streams=out, truncated=truncated,
                   read_error="; ".join(errors), notes=notes)


def _read_per_arm(st: Stream, out: dict[str, Stream]) -> None:
    """A stream that carries both arms (`vtr`, `cmd/arm`) also read as the per-arm streams (`vtr/left`, ...) of
    the recordings made before it did, which the tools read (`messages.arm_views`)."""
    for m, log_ns, pub_ns in zip(st.msgs, st.log_ns, st.publish_ns, strict=True):
        for a, v in arm_views(m).items():
            name = PER_ARM[st.name].format(arm=a)
            s = out.setdefault(name, Stream(name, type(v)))
            s.msgs.append(v)
            s.log_ns.append(log_ns)
            s.publish_ns.append(pub_ns)


def _robot_from(meta: dict[str, dict[str, str]], topic: str) -> str | None:
    for rec in meta.values():
        if rec.get("robot"):
            return rec["robot"]
    parts = topic.split("/")
    return parts[1] if len(parts) > 2 and parts[0] == ROOT else None


def _graph(metadata: dict[str, dict[str, str]], attachments: dict[str, bytes]):
    notes: list[str] = []
    raw: str | bytes | None = None
    for rec, key in GRAPH_META:
        if key in metadata.get(rec, {}):
            raw = metadata[rec][key]
            break
    if raw is None:
        raw = attachments.get("graph.json")
    if raw is None:
        notes.append("no graph config in the file's metadata")
        return None, None, notes
    try:
        d = json.loads(raw)
    except json.JSONDecodeError as e:
        notes.append(f"the recorded graph config is not JSON: {e}")
        return None, None, notes
    d, _ = without_removed(d)  # fields an older version recorded that nothing read
    try:
        g = msgspec.convert(d, GraphConfig)
    except (msgspec.ValidationError, ValueError) as e:
        notes.append(f"the recorded graph config does not decode with this version: {e}")
        g = None
    return d, g, notes
