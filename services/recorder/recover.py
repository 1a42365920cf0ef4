"""`locoman recover FILE [-o OUT]`: rewrite a truncated MCAP (a killed recorder, a full disk) into a complete,
indexed one.

The file is read sequentially (no footer needed) until it ends: every schema, channel, message,
metadata record and attachment in a complete record (for messages: a complete chunk) is kept, the rest
(the chunk being built when the recorder died) is lost. With the recorder's flush every `flush_s`, that is
at most the last `flush_s` of messages. The sequence gaps are recounted and written into a new
`locoman.recording` metadata record (with `recovered = true`). Default OUT: `<stem>.recovered.mcap`.
"""

from __future__ import annotations

import argparse
import struct
import sys
from dataclasses import dataclass
from pathlib import Path

import msgspec
from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, DataEnd, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

import locoman
from locoman.schemas.messages import HEAD, message_type

from .mcap_out import McapWriter
from .writer import META_RECORDING, ChannelStats, format_summary, recording_metadata


@dataclass
class Recovered:
    path: Path
    messages: int
    complete_input: bool  # the input already had a footer (nothing was lost)
    error: str  # why reading stopped early ("" if the input was complete)
    stats: dict[str, ChannelStats]


def recover(src: str | Path, out: str | Path) -> Recovered:
    """Copy every complete record of `src` into a new, finished MCAP `out`."""
    src, out = Path(src), Path(out)
    if src.resolve() == out.resolve():
        raise ValueError("recover writes a new file: OUT must differ from FILE")
    schemas: dict[int, int] = {}  # old schema id -> new
    channels: dict[int, int] = {}  # old channel id -> new
    stats: dict[int, ChannelStats] = {}
    decoders: dict[int, msgspec.json.Decoder | None] = {}
    n = 0
    complete = False
    err = ""
    with open(src, "rb") as fi, open(out, "wb") as fo:
        w = McapWriter(fo)
        w.start(profile="", library=f"locoman {locoman.__version__} (recovered)")
        try:
            for rec in StreamReader(fi, record_size_limit=1 << 31).records:
                if isinstance(rec, Schema):
                    if rec.id not in schemas:
                        schemas[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data) if rec.id else 0
                elif isinstance(rec, Channel):
                    if rec.id not in channels:
                        channels[rec.id] = w.register_channel(rec.topic, rec.message_encoding,
                                                              schemas.get(rec.schema_id, 0), dict(rec.metadata))
                        stream = rec.metadata.get("stream", rec.topic)
                        stats[rec.id] = ChannelStats(stream)
                        tp = message_type(stream)
                        decoders[rec.id] = msgspec.json.Decoder(tp) if tp is not None else None
                elif isinstance(rec, Message):
                    cid = channels.get(rec.channel_id)
                    if cid is None:  # a message before its channel: not a valid MCAP; skip it
                        continue
                    w.add_message(cid, rec.log_time, rec.data, rec.publish_time, rec.sequence)
                    st = stats[rec.channel_id]
                    st.messages += 1
                    st.bytes += len(rec.data)
                    dec = decoders[rec.channel_id]
                    if dec is not None:
                        try:
                            dec.decode(rec.data)
                        except msgspec.DecodeError:
                            st.decode_errors += 1
                    seq = _seq(rec.data)
                    if seq is not None:
                        st.on_seq(seq)
                    n += 1
                elif isinstance(rec, Metadata):
                    if rec.name != META_RECORDING:  # recounted below
                        w.add_metadata(rec.name, dict(rec.metadata))
                elif isinstance(rec, Attachment):
                    w.add_attachment(rec.create_time, rec.log_time, rec.name, rec.media_type, rec.data)
                elif isinstance(rec, DataEnd | Footer):
                    complete = True
                    break
        except (McapError, struct.error, EOFError, ValueError) as e:  # the truncated tail
            err = f"{type(e).__name__}: {e}"
        by_key = {str(k): s for k, s in stats.items()}
        w.add_metadata(META_RECORDING, recording_metadata(by_key, complete=complete, recovered="true",
                                                          recovered_from=str(src)))
        w.finish()
    return Recovered(out, n, complete, err, by_key)


def _seq(data: bytes) -> int | None:
    """The message's own `seq` (the MCAP sequence is the same mod 2^32, and 0 for messages without one)."""
    try:
        s = HEAD.decode(data).seq
    except msgspec.DecodeError:
        return None
    return s if s is not None and s >= 0 else None


def default_out(src: Path) -> Path:
    return src.with_name(f"{src.stem}.recovered{src.suffix or '.mcap'}")


def run(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="locoman recover", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("file", help="the truncated MCAP file")
    ap.add_argument("-o", "--output", default=None, help="where to write (default: <stem>.recovered.mcap)")
    args = ap.parse_args(argv)
    src = Path(args.file)
    if not src.is_file():
        print(f"locoman recover: no such file {src}", file=sys.stderr)
        return 2
    out = Path(args.output) if args.output else default_out(src)
    try:
        r = recover(src, out)
    except (ValueError, McapError, OSError) as e:
        print(f"locoman recover: cannot read {src}: {e}", file=sys.stderr)
        return 2
    print(f"{src}: " + ("complete (had a footer); rewritten" if r.complete_input
                        else f"truncated ({r.error or 'no footer'}); recovered every complete chunk"))
    print(format_summary(r.stats, [r.path]))
    return 0
