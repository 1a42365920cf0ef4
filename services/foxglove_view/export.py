"""`locoman export FILE [FILE ...] --foxglove OUT.mcap`: a recorded session for Foxglove's 3D panel.

OUT is a copy of the recording (every schema, channel, message with its log time, publish time and sequence,
metadata record and attachment, unchanged) plus, at a display rate (`--rate`, default the panel's), the
topics of `locoman.foxglove_view.entities`: the robot's and the scene's bodies as `foxglove.FrameTransforms`
(forward kinematics of `state/joints` on the MuJoCo scene the session's sim ran), their MJCF geoms and the
panel's overlays (ellipsoids, VTR arrows, thresholds, command and base velocity arrows) as
`foxglove.SceneUpdate`. The added messages use the Foxglove SDK's schemas and protobuf encoding
(`foxglove.messages`); each is logged at, and stamped with, the log time of the `state/joints` message it
shows, so Foxglove plays it with the recorded channels. Open OUT with the layout `deploy/foxglove.json`
(README, "Foxglove").

`--render PNG` also draws the exported geometry and overlays of one frame (`--render-at SECONDS` into the
session, default its middle) with matplotlib, read back from OUT (`locoman.foxglove_view.render`).
"""

from __future__ import annotations

import argparse
import bisect
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

from mcap.records import Attachment, Channel, Message, Metadata, Schema
from mcap.writer import CompressionType, Writer

from locoman.schemas.config import GraphConfig
from locoman.schemas.keys import ARMS, CMD_BASE, OPERATOR_FORCE, STATE_JOINTS, STATE_SCENE, VTR_PER_ARM
from locoman.sessions.reader import Scan, Session, SessionError, read_session

from .entities import SCHEMA_OF, FoxScene, Inputs, world_kinematics

STREAMS = (STATE_JOINTS, STATE_SCENE, CMD_BASE, *(s.format(arm=a) for s in (VTR_PER_ARM, OPERATOR_FORCE) for a in ARMS))


class ExportError(ValueError):
    """The session cannot be exported."""


class _AtStamp:
    """The newest message of a stream stamped at or before a time (frames are asked in increasing time)."""

    def __init__(self, msgs: list) -> None:
        self.msgs, self.i = msgs, 0

    def at(self, stamp_ns: int):
        while self.i < len(self.msgs) and self.msgs[self.i].stamp_ns <= stamp_ns:
            self.i += 1
        return self.msgs[self.i - 1] if self.i else None


def frames(sess: Session, rate_hz: float) -> Iterator[tuple[int, Inputs]]:
    """(log time [ns], what the frame shows) for the `state/joints` messages at most `rate_hz` apart in sim
    time (the first of each display period), each with the newest scene, VTR, operator force and base command
    stamped at or before it."""
    period = int(round(1e9 / rate_hz))
    js, logs = sess.msgs(STATE_JOINTS), sess.log_times(STATE_JOINTS)
    scene, base = _AtStamp(sess.msgs(STATE_SCENE)), _AtStamp(sess.msgs(CMD_BASE))
    vtr = {a: _AtStamp(sess.msgs(VTR_PER_ARM.format(arm=a))) for a in ARMS}  # (the reader's per-arm views)
    force = {a: _AtStamp(sess.msgs(OPERATOR_FORCE.format(arm=a))) for a in ARMS}
    nxt: int | None = None
    for m, log in zip(js, logs, strict=True):
        if nxt is not None and m.stamp_ns < nxt:
            continue
        nxt = m.stamp_ns + period
        s = m.stamp_ns
        yield log, Inputs(joints=m, scene=scene.at(s), vtr={a: v.at(s) for a, v in vtr.items()},
                          force={a: f.at(s) for a, f in force.items()}, base=base.at(s))


def export(files: list[Path], out: Path, rate_hz: float | None = None) -> dict[str, int]:
    """Write the Foxglove copy of a recorded session (module doc). Returns the messages added per topic."""
    try:
        sess = read_session(files, STREAMS)
    except SessionError as e:
        raise ExportError(str(e)) from e
    if not sess.msgs(STATE_JOINTS):
        raise ExportError(f"{', '.join(map(str, files))}: no {STATE_JOINTS} messages: nothing to draw the robot from")
    g = sess.graph or GraphConfig()
    with tempfile.TemporaryDirectory(prefix="locoman-scene-") as d:
        scene = sess.scene_file(Path(d))  # (an evaluation's patched scene is gone: the copy the session carries)
        if scene is None:
            raise ExportError(f"the session's sim scene {g.sim.scene!r} is not on this machine, and the session "
                              "does not carry a copy of it")
        try:
            wk = world_kinematics(scene, g.sim.base)
        except ValueError as e:
            raise ExportError(f"the session's sim scene {scene!r} does not load here: {e}") from e
    fox = FoxScene(wk, g.panel, ARMS)
    added: list[tuple[int, str, bytes]] = []  # (log time, topic, protobuf)
    for log, inp in frames(sess, rate_hz or g.panel.rate_hz):
        added += [(log, topic, msg.encode()) for topic, msg in fox.frame(log, inp)]
    added.sort(key=lambda x: x[0])
    counts: dict[str, int] = {}
    with open(out, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="", library="locoman export")
        new_chan = {}
        for topic, tp in SCHEMA_OF.items():
            s = tp.get_schema()
            sid = w.register_schema(name=s.name, encoding=s.encoding, data=bytes(s.data))
            new_chan[topic] = w.register_channel(topic=topic, message_encoding="protobuf", schema_id=sid)
        times = [a[0] for a in added]
        j = 0

        def flush(upto: int | None) -> None:  # the added messages logged before `upto` (None: all)
            nonlocal j
            end = len(added) if upto is None else bisect.bisect_left(times, upto, lo=j)
            for log, topic, data in added[j:end]:
                w.add_message(new_chan[topic], log_time=log, data=data, publish_time=log, sequence=counts.get(topic, 0))
                counts[topic] = counts.get(topic, 0) + 1
            j = end

        _copy(sess.paths, w, flush)
        flush(None)
        w.finish()
    return counts


def _copy(paths: list[Path], w: Writer, flush) -> None:
    """Every record of the recorded files, as recorded (channels and schemas of a split recording once)."""
    schemas: dict[tuple, int] = {}
    chans: dict[tuple, int] = {}
    for p in paths:
        sid_map: dict[int, int] = {0: 0}
        cid_map: dict[int, int] = {}
        for rec in Scan(p):
            if isinstance(rec, Message):
                if rec.channel_id in cid_map:
                    flush(rec.log_time)
                    w.add_message(cid_map[rec.channel_id], log_time=rec.log_time, data=rec.data,
                                  publish_time=rec.publish_time, sequence=rec.sequence)
            elif isinstance(rec, Schema):
                key = (rec.name, rec.encoding, bytes(rec.data))
                if key not in schemas:
                    schemas[key] = w.register_schema(name=rec.name, encoding=rec.encoding, data=bytes(rec.data))
                sid_map[rec.id] = schemas[key]
            elif isinstance(rec, Channel):
                key = (rec.topic, rec.message_encoding, sid_map.get(rec.schema_id, 0),
                       tuple(sorted(rec.metadata.items())))
                if key not in chans:
                    chans[key] = w.register_channel(topic=rec.topic, message_encoding=rec.message_encoding,
                                                    schema_id=key[2], metadata=dict(rec.metadata))
                cid_map[rec.id] = chans[key]
            elif isinstance(rec, Metadata) and p == paths[0]:
                w.add_metadata(rec.name, dict(rec.metadata))
            elif isinstance(rec, Attachment) and p == paths[0]:
                w.add_attachment(create_time=rec.create_time, log_time=rec.log_time, name=rec.name,
                                 media_type=rec.media_type, data=bytes(rec.data))


def run(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="locoman export", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("files", nargs="+", metavar="FILE", help="a recorded session (several: the files of a split one)")
    ap.add_argument("--foxglove", required=True, metavar="OUT.mcap", help="the Foxglove copy to write")
    ap.add_argument("--rate", type=float, default=None, metavar="HZ",
                    help="display rate of the added topics [Hz] (default: the graph's panel.rate_hz)")
    ap.add_argument("--render", default=None, metavar="PNG", help="also draw one exported frame with matplotlib")
    ap.add_argument("--render-at", type=float, default=None, metavar="SECONDS",
                    help="the frame to draw, in seconds from the start of the export (default: its middle)")
    args = ap.parse_args(argv)
    out = Path(args.foxglove)
    if args.rate is not None and not args.rate > 0:
        print("locoman export: --rate must be > 0", file=sys.stderr)
        return 2
    if any(out.resolve() == Path(f).resolve() for f in args.files):
        print("locoman export: --foxglove must not be one of the input files", file=sys.stderr)
        return 2
    try:
        counts = export([Path(f) for f in args.files], out, args.rate)
    except (ExportError, OSError) as e:
        print(f"locoman export: {e}", file=sys.stderr)
        return 2
    print(f"wrote {out}: " + ", ".join(f"{n} {t}" for t, n in counts.items()))
    if args.render:
        from .render import render
        t = render(out, Path(args.render), args.render_at)
        print(f"wrote {args.render} (the frame at {t:.3f} s)")
    return 0
