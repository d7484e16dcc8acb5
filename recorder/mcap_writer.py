"""An MCAP writer whose message path is a single struct.pack.

Why not ``mcap.writer.Writer``: it builds a record object per message and costs ~4.5 µs a
message here (bench/recorder_ingest.py), which caps the recorder near 65 k msg/s. Everything
but the message record itself (schemas, channels, chunks, indexes, summary, footer) is still
written with the reference library's record classes, so the layout is the library's.

Schema and channel records go in the data section outside chunks (allowed by the spec), so a
file cut short is still readable front to back by any MCAP stream reader.
"""

from __future__ import annotations

import struct
import zlib
from collections import defaultdict
from typing import IO

import zstandard
from mcap.data_stream import RecordBuilder
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Opcode,
    Schema,
    Statistics,
    SummaryOffset,
)

MAGIC = b"\x89MCAP0\r\n"
_MESSAGE = struct.Struct("<BQHIQQ")  # opcode, record length, channel, sequence, log, publish
_MESSAGE_FIXED = 2 + 4 + 8 + 8


class McapWriter:
    """Chunked, zstd-compressed, indexed MCAP output to a binary stream."""

    _parts: list[bytes]
    _index: dict[int, list[tuple[int, int]]]
    _chunk_len: int
    _chunk_start: int
    _chunk_end: int

    def __init__(self, stream: IO[bytes], *, chunk_size: int = 256 * 1024,
                 profile: str = "", library: str = "pbdlab") -> None:
        self._out = stream
        self._pos = 0
        self._chunk_size = chunk_size
        self._zstd = zstandard.ZstdCompressor(level=1)
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._chunk_indexes: list[ChunkIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._counts: dict[int, int] = defaultdict(int)
        self._messages = 0
        self._start_time: int | None = None
        self._end_time = 0
        self._reset_chunk()
        self._write(MAGIC)
        self._write_record(Header(profile=profile, library=library))

    # -- records outside chunks ----------------------------------------------------------

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        sid = len(self._schemas) + 1
        self._schemas[sid] = Schema(id=sid, name=name, encoding=encoding, data=data)
        self._write_record(self._schemas[sid])
        return sid

    def register_channel(self, topic: str, message_encoding: str, schema_id: int,
                         metadata: dict[str, str] | None = None) -> int:
        cid = len(self._channels) + 1
        self._channels[cid] = Channel(id=cid, topic=topic, message_encoding=message_encoding,
                                      schema_id=schema_id, metadata=dict(metadata or {}))
        self._write_record(self._channels[cid])
        return cid

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        offset = self._pos
        length = self._write_record(Metadata(name=name, metadata=dict(data)))
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=length, name=name))

    # -- the hot path --------------------------------------------------------------------

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int,
                    sequence: int = 0) -> None:
        """Append one message to the open chunk; close the chunk when it is full."""
        self._index[channel_id].append((log_time, self._chunk_len))
        self._parts.append(_MESSAGE.pack(Opcode.MESSAGE, _MESSAGE_FIXED + len(data),
                                         channel_id, sequence, log_time, publish_time))
        self._parts.append(data)
        self._chunk_len += 31 + len(data)
        if log_time < self._chunk_start:
            self._chunk_start = log_time
        if log_time > self._chunk_end:
            self._chunk_end = log_time
        if self._chunk_len >= self._chunk_size:
            self._finish_chunk()

    def flush(self) -> None:
        """Write the open chunk and push everything to the OS."""
        self._finish_chunk()
        self._out.flush()

    def finish(self) -> None:
        """Write the last chunk, the summary and the footer."""
        self._finish_chunk()
        self._write_record(DataEnd(data_section_crc=0))
        summary_start = self._pos
        b = RecordBuilder()
        offsets = []
        groups = (
            (Opcode.SCHEMA, list(self._schemas.values())),
            (Opcode.CHANNEL, list(self._channels.values())),
            (Opcode.STATISTICS, [self._statistics()]),
            (Opcode.CHUNK_INDEX, self._chunk_indexes),
            (Opcode.METADATA_INDEX, self._metadata_indexes),
        )
        for opcode, records in groups:
            if not records:
                continue
            start = b.count
            for rec in records:
                rec.write(b)
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + start,
                                         group_length=b.count - start))
        summary_offset_start = summary_start + b.count
        for off in offsets:
            off.write(b)
        summary = b.end()
        crc = zlib.crc32(summary)
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start,
                                     summary_offset_start), crc)
        self._write(summary)
        self._write_record(Footer(summary_start=summary_start,
                                  summary_offset_start=summary_offset_start, summary_crc=crc))
        self._write(MAGIC)
        self._out.flush()

    @property
    def message_count(self) -> int:
        return self._messages + sum(len(v) for v in self._index.values())

    # -- internals -----------------------------------------------------------------------

    def _reset_chunk(self) -> None:
        self._parts = []
        self._index = defaultdict(list)
        self._chunk_len = 0
        self._chunk_start = 2**64 - 1
        self._chunk_end = 0

    def _finish_chunk(self) -> None:
        if not self._parts:
            return
        raw = b"".join(self._parts)
        packed = self._zstd.compress(raw)
        chunk = Chunk(compression="zstd", data=packed, message_start_time=self._chunk_start,
                      message_end_time=self._chunk_end, uncompressed_crc=zlib.crc32(raw),
                      uncompressed_size=len(raw))
        chunk_offset = self._pos
        chunk_length = self._write_record(chunk)
        b = RecordBuilder()
        index_offsets = {}
        for cid, entries in self._index.items():
            index_offsets[cid] = self._pos + b.count
            MessageIndex(channel_id=cid, records=entries).write(b)
            self._counts[cid] += len(entries)
            self._messages += len(entries)
        index_data = b.end()
        self._write(index_data)
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=self._chunk_start, message_end_time=self._chunk_end,
            chunk_start_offset=chunk_offset, chunk_length=chunk_length,
            message_index_offsets=index_offsets, message_index_length=len(index_data),
            compression="zstd", compressed_size=len(packed), uncompressed_size=len(raw)))
        if self._start_time is None or self._chunk_start < self._start_time:
            self._start_time = self._chunk_start
        self._end_time = max(self._end_time, self._chunk_end)
        self._reset_chunk()

    def _statistics(self) -> Statistics:
        return Statistics(
            message_count=self._messages, schema_count=len(self._schemas),
            channel_count=len(self._channels), attachment_count=0,
            metadata_count=len(self._metadata_indexes), chunk_count=len(self._chunk_indexes),
            message_start_time=self._start_time or 0, message_end_time=self._end_time,
            channel_message_counts=dict(self._counts))

    def _write_record(self, record: object) -> int:
        b = RecordBuilder()
        record.write(b)  # type: ignore[attr-defined]
        data = b.end()
        self._write(data)
        return len(data)

    def _write(self, data: bytes) -> None:
        self._out.write(data)
        self._pos += len(data)
