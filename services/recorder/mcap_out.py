"""A lean MCAP writer for the recorder's hot path: the same file `mcap.writer.Writer` writes (chunked,
zstd, message indexes, chunk/attachment/metadata indexes, statistics, summary offsets, CRCs), with the
message record packed straight into the chunk buffer. `mcap.writer.Writer` builds a `Message` dataclass
and writes it field by field through a `RecordBuilder`, about 4 us per message; this is about a quarter of
that, which matters for a recorder taking a 1 kHz graph (~5 000 msg/s) off Zenoh on a 2-core machine.

Every record other than the message (header, schema, channel, chunk, indexes, summary, footer) is written
by `mcap.records`, so the format logic stays in the mcap package. Same method names and arguments as
`mcap.writer.Writer` for what the recorder uses. Not thread-safe.
"""

from __future__ import annotations

import struct
import zlib
from typing import IO

import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

MAGIC = b"\x89MCAP0\r\n"
_MSG = struct.Struct("<BQHIQQ")  # opcode, record length, channel id, sequence, log time, publish time
_MSG_FIXED = 2 + 4 + 8 + 8  # bytes of a message record body before its data


# zstd level 1, not 3: on the graph's own messages (40,000 of a 1 kHz recording, `SessionWriter` with validation)
# the writer took 10 us a message instead of 16-19, and the file was 11 % smaller (15.6 against 17.5 MB)
ZSTD_LEVEL = 1


class McapWriter:
    def __init__(self, stream: IO[bytes], chunk_size: int = 1 << 20, zstd_level: int = ZSTD_LEVEL) -> None:
        self._out = stream
        self._pos = 0  # bytes written to the stream so far
        self.chunk_size = chunk_size
        self._zstd = zstandard.ZstdCompressor(level=zstd_level)
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._chunk = bytearray()
        self._index: dict[int, list[int]] = {}  # channel id -> [log time, offset, log time, offset, ...]
        self._c_start = self._c_end = -1  # log time range of the open chunk [ns]
        self._counts: dict[int, int] = {}  # channel id -> messages
        self._n = 0
        self._t_start = self._t_end = -1
        self._chunk_indexes: list[ChunkIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._finished = False

    # ---- low level ---------------------------------------------------------------------------------
    def _write(self, b: bytes | bytearray) -> None:
        self._out.write(b)
        self._pos += len(b)

    def _record(self, rec) -> tuple[int, int]:
        """Write one record outside chunks; returns (offset, length)."""
        rb = RecordBuilder()
        rec.write(rb)
        b = rb.end()
        off = self._pos
        self._write(b)
        return off, len(b)

    @property
    def written(self) -> int:
        """Bytes in the file so far [B] (the open chunk not included)."""
        return self._pos

    # ---- the API -----------------------------------------------------------------------------------
    def start(self, profile: str = "", library: str = "locoman") -> None:
        self._write(MAGIC)
        self._record(Header(profile=profile, library=library))

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        s = Schema(id=len(self._schemas) + 1, name=name, encoding=encoding, data=data)
        self._schemas.append(s)
        self._record(s)  # before any message that needs it (outside the open chunk: also after a crash)
        return s.id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int,
                         metadata: dict[str, str] | None = None) -> int:
        c = Channel(id=len(self._channels) + 1, schema_id=schema_id, topic=topic,
                    message_encoding=message_encoding, metadata=dict(metadata or {}))
        self._channels.append(c)
        self._record(c)
        return c.id

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0) -> None:
        buf = self._chunk
        idx = self._index.get(channel_id)
        if idx is None:
            idx = self._index[channel_id] = []
        idx.append(log_time)
        idx.append(len(buf))
        buf += _MSG.pack(Opcode.MESSAGE, _MSG_FIXED + len(data), channel_id, sequence, log_time, publish_time)
        buf += data
        if self._c_start < 0 or log_time < self._c_start:
            self._c_start = log_time
        if log_time > self._c_end:
            self._c_end = log_time
        self._counts[channel_id] = self._counts.get(channel_id, 0) + 1
        self._n += 1
        if len(buf) >= self.chunk_size:
            self._finish_chunk()

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        rec = Metadata(name=name, metadata=dict(data))
        off, n = self._record(rec)
        self._metadata_indexes.append(MetadataIndex(offset=off, length=n, name=name))

    def add_attachment(self, create_time: int, log_time: int, name: str, media_type: str, data: bytes) -> None:
        rec = Attachment(create_time=create_time, log_time=log_time, name=name, media_type=media_type, data=data)
        off, n = self._record(rec)
        self._attachment_indexes.append(AttachmentIndex(offset=off, length=n, log_time=log_time,
                                                        create_time=create_time, data_size=len(data), name=name,
                                                        media_type=media_type))

    def flush(self) -> None:
        """Close the open chunk (if it has messages) and push everything to the OS (no fsync)."""
        self._finish_chunk()
        self._out.flush()

    def _finish_chunk(self) -> None:
        if not self._chunk:
            return
        raw = bytes(self._chunk)
        comp = self._zstd.compress(raw)
        chunk = Chunk(message_start_time=self._c_start, message_end_time=self._c_end, uncompressed_size=len(raw),
                      uncompressed_crc=zlib.crc32(raw), compression="zstd", data=comp)
        c_off, c_len = self._record(chunk)
        mi_start = self._pos
        parts: list[bytes] = []
        offsets: dict[int, int] = {}
        n = 0
        for cid, flat in self._index.items():  # MessageIndex records: channel, then (log time, offset) pairs
            offsets[cid] = mi_start + n
            b = struct.pack(f"<BQHI{len(flat)}Q", Opcode.MESSAGE_INDEX, 6 + 8 * len(flat), cid, 8 * len(flat), *flat)
            parts.append(b)
            n += len(b)
        mi = b"".join(parts)
        self._write(mi)
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=self._c_start, message_end_time=self._c_end, chunk_start_offset=c_off,
            chunk_length=c_len, message_index_offsets=offsets, message_index_length=len(mi), compression="zstd",
            compressed_size=len(comp), uncompressed_size=len(raw)))
        if self._t_start < 0 or self._c_start < self._t_start:
            self._t_start = self._c_start
        self._t_end = max(self._t_end, self._c_end)
        self._chunk = bytearray()
        self._index = {}
        self._c_start = self._c_end = -1

    def finish(self) -> None:
        """The summary (schemas, channels, statistics, indexes, offsets), the footer and the closing magic."""
        if self._finished:
            return
        self._finished = True
        self._finish_chunk()
        self._record(DataEnd(data_section_crc=0))
        summary_start = self._pos
        rb = RecordBuilder()
        offsets: list[SummaryOffset] = []

        def group(opcode: Opcode, records) -> None:
            start = rb.count
            for r in records:
                r.write(rb)
            if rb.count > start:
                offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + start,
                                             group_length=rb.count - start))

        stats = Statistics(message_count=self._n, schema_count=len(self._schemas),
                           channel_count=len(self._channels), attachment_count=len(self._attachment_indexes),
                           metadata_count=len(self._metadata_indexes), chunk_count=len(self._chunk_indexes),
                           message_start_time=max(self._t_start, 0), message_end_time=max(self._t_end, 0),
                           channel_message_counts=dict(self._counts))
        group(Opcode.SCHEMA, self._schemas)
        group(Opcode.CHANNEL, self._channels)
        group(Opcode.STATISTICS, [stats])
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        group(Opcode.ATTACHMENT_INDEX, self._attachment_indexes)
        group(Opcode.METADATA_INDEX, self._metadata_indexes)
        offset_start = summary_start + rb.count
        for o in offsets:
            o.write(rb)
        summary = rb.end()
        crc = zlib.crc32(summary)
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start, offset_start), crc)
        self._write(summary)
        self._record(Footer(summary_start=summary_start, summary_offset_start=offset_start, summary_crc=crc))
        self._write(MAGIC)
        self._out.flush()
