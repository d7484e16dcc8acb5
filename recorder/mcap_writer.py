"""An MCAP writer whose message path is a single struct.pack.

Not ``mcap.writer.Writer``, whose per-message cost caps the recorder (figures in
docs/recorder.md). Everything but the message record itself (schemas, channels, chunks,
indexes, summary, footer) is still written with the reference library's record classes, so
the layout is the library's.

Schema and channel records go in the data section outside chunks (allowed by the spec), so a
file cut short is still readable front to back by any MCAP stream reader.
"""

from __future__ import annotations

import struct
import zlib
from collections import defaultdict
from typing import IO

import numpy as np
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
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
_MESSAGE_INDEX = struct.Struct("<BQHI")  # opcode, record length, channel, records length


class McapWriter:
    """Chunked, zstd-compressed, indexed MCAP output to a binary stream."""

    _parts: list[bytes]
    _index: dict[int, list[tuple[int, int]]]
    _bulk_index: dict[int, list[np.ndarray]]
    _chunk_len: int
    _chunk_start: int
    _chunk_end: int

    def __init__(self, stream: IO[bytes], *, chunk_size: int = 256 * 1024,
                 profile: str = "", library: str = "pbdlab", zstd_level: int = 1) -> None:
        self._out = stream
        self._pos = 0
        self._chunk_size = chunk_size
        self._zstd = zstandard.ZstdCompressor(level=zstd_level)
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

    def add_fixed_messages(self, channel_id: int, log_times: np.ndarray, payloads: np.ndarray,
                           sequences: np.ndarray) -> None:
        """Append n messages whose payloads are the rows of a structured array, in one go.

        ``publish_time`` = ``log_time``. Records are built as one numpy structured array, so
        writing a 100 Hz aligned stream costs no Python per message.
        """
        n = len(payloads)
        if n == 0:
            return
        size = payloads.dtype.itemsize
        rec = np.empty(n, dtype=np.dtype([("op", "u1"), ("len", "<u8"), ("ch", "<u2"),
                                          ("seq", "<u4"), ("log", "<u8"), ("pub", "<u8"),
                                          ("data", f"V{size}")]))
        rec["op"] = Opcode.MESSAGE
        rec["len"] = _MESSAGE_FIXED + size
        rec["ch"] = channel_id
        rec["seq"] = np.asarray(sequences, dtype=np.int64) & 0xFFFFFFFF
        rec["log"] = log_times
        rec["pub"] = log_times
        rec["data"] = np.ascontiguousarray(payloads).view(f"V{size}")
        rec_size = rec.dtype.itemsize
        pos = 0
        while pos < n:
            room = max(1, (self._chunk_size - self._chunk_len) // rec_size)
            part = rec[pos : pos + room]
            offsets = self._chunk_len + np.arange(len(part), dtype=np.uint64) * rec_size
            self._bulk_index[channel_id].append(
                np.column_stack([part["log"].astype(np.uint64), offsets]))
            self._parts.append(part.tobytes())
            self._chunk_len += len(part) * rec_size
            self._chunk_start = min(self._chunk_start, int(part["log"].min()))
            self._chunk_end = max(self._chunk_end, int(part["log"].max()))
            pos += len(part)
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
        self._bulk_index = defaultdict(list)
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
        index_offsets = {}
        pieces = []
        size = 0
        # Message index records are built with numpy: the library's writer loops in Python
        # over every (log_time, offset) pair.
        for cid in sorted(set(self._index) | set(self._bulk_index)):
            blocks = [np.asarray(self._index.get(cid, []), dtype=np.uint64).reshape(-1, 2),
                      *self._bulk_index.get(cid, [])]
            entries = np.concatenate(blocks)
            entries = entries[np.argsort(entries[:, 1], kind="stable")]  # file order
            body = entries.astype("<u8").tobytes()
            record = _MESSAGE_INDEX.pack(Opcode.MESSAGE_INDEX, 2 + 4 + len(body), cid,
                                         len(body)) + body
            index_offsets[cid] = self._pos + size
            pieces.append(record)
            size += len(record)
            self._counts[cid] += len(entries)
            self._messages += len(entries)
        index_data = b"".join(pieces)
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
