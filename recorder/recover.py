"""Recovering a recording whose writer died: keep every complete record that reached disk.

A killed recorder leaves a file without summary or footer; the indexed reader refuses it.
Reading it front to back (mcap's StreamReader) yields every complete record up to the cut;
those are written again into a well-formed file with the statistics recomputed.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, BinaryIO, cast

import zstandard
from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, Chunk, McapRecord, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from recorder.errors import NotARecordingError
from recorder.mcap_scan import implausible_chunk
from recorder.raw import StreamStats, metadata_json


@dataclass
class RecoverReport:
    """What a recovery kept."""

    source: str
    messages: int = 0
    channels: int = 0
    metadata: int = 0
    truncated: bool = False
    reason: str = ""
    streams: list[StreamStats] = field(default_factory=list)


# What a damaged record raises inside mcap's reader: a bad length (struct, EOF, a size no C
# int holds), text that is not UTF-8, a chunk that does not decompress (zstd; lz4 raises
# RuntimeError).
_DAMAGE = (McapError, EOFError, struct.error, ValueError, OverflowError, zstandard.ZstdError,
           RuntimeError)


def iter_records(path: Path, report: RecoverReport) -> Iterator[object]:
    """Every complete record of ``path`` in file order; a cut or a damaged record ends the
    iteration quietly, with ``report.truncated`` and the reason set."""
    try:
        with open(path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            reader = StreamReader(cast(IO[bytes], _Clamped(f, size)), skip_magic=False,
                                  emit_chunks=True, record_size_limit=max(size, 1))
            try:
                for record in reader.records:
                    if isinstance(record, Chunk):
                        yield from _chunk_records(record)
                    else:
                        yield record
            except _DAMAGE as exc:
                report.truncated, report.reason = True, f"{type(exc).__name__}: {exc}"
    except OSError as exc:
        raise NotARecordingError(f"cannot read {path}: {exc.strerror or exc}") from exc


def _chunk_records(chunk: Chunk) -> list[McapRecord]:
    why = implausible_chunk(chunk.compression, chunk.data, chunk.uncompressed_size)
    if why is not None:
        raise ValueError(why)
    return breakup_chunk(chunk)


class _Clamped:
    """A file whose reads never ask for more than it holds: a damaged length field then
    reads what is there instead of allocating the terabytes it claims (a buffered read
    allocates what it is asked for first)."""

    def __init__(self, f: BinaryIO, size: int) -> None:
        self._f, self._left = f, size

    def read(self, n: int = -1) -> bytes:
        data = self._f.read(self._left if n < 0 else min(n, self._left))
        self._left -= len(data)
        return data


_MAGIC = b"\x89MCAP0\r\n"


def _not_mcap(src: Path, report: RecoverReport, exc: BaseException) -> NotARecordingError:
    """The one-line refusal of a file that does not start as an MCAP file, with why."""
    try:
        with open(src, "rb") as f:
            head = f.read(len(_MAGIC))
    except OSError:
        head = b""
    if not head:
        why = "the file is empty"
    elif head != _MAGIC[:len(head)] or len(head) < len(_MAGIC):
        why = f"it does not start with the MCAP magic; its first bytes are {head!r}"
    else:
        why = report.reason or str(exc) or type(exc).__name__
    return NotARecordingError(f"{src} is not an MCAP file: {why}")


def recover(src: Path, dst: Path) -> RecoverReport:
    """Rewrite what ``src`` holds into a readable, indexed ``dst``: the source's profile, each
    schema and channel once (a finished file repeats them in its summary section)."""
    report = RecoverReport(str(src))
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    stats: dict[int, StreamStats] = {}
    records = iter_records(src, report)
    try:
        first = next(records)
    except NotARecordingError:
        raise
    except Exception as exc:  # noqa: BLE001 - bad magic surfaces as various errors
        raise _not_mcap(src, report, exc) from exc
    with open(dst, "wb") as out:
        writer = Writer(out, compression=CompressionType.ZSTD)
        writer.start(profile=getattr(first, "profile", ""), library="pbdlab recover")
        for rec in records:
            if isinstance(rec, Schema):
                if rec.id not in schema_ids:
                    schema_ids[rec.id] = writer.register_schema(rec.name, rec.encoding,
                                                                rec.data)
            elif isinstance(rec, Channel) and rec.id not in channel_ids:
                channel_ids[rec.id] = writer.register_channel(
                    rec.topic, rec.message_encoding, schema_ids.get(rec.schema_id, 0),
                    rec.metadata)
                stats[rec.id] = StreamStats(rec.topic, rec.message_encoding)
            elif isinstance(rec, Message) and rec.channel_id in channel_ids:
                writer.add_message(channel_ids[rec.channel_id], rec.log_time, rec.data,
                                   rec.publish_time, rec.sequence)
                st = stats[rec.channel_id]
                st.messages += 1
                if st.schema == "protobuf":  # raw and quarantine channels have no sequence
                    st.account(rec.sequence, rec.log_time)
                report.messages += 1
            elif isinstance(rec, Metadata):
                writer.add_metadata(rec.name, rec.metadata)
                report.metadata += 1
            elif isinstance(rec, Attachment):
                writer.add_attachment(rec.create_time, rec.log_time, rec.name,
                                      rec.media_type, rec.data)
        report.channels = len(channel_ids)
        report.streams = list(stats.values())
        writer.add_metadata("recovered", metadata_json({
            "source": str(src),
            "truncated": report.truncated,
            "reason": report.reason,
            "messages": report.messages,
            "streams": [s.as_dict() for s in report.streams],
        }))
        writer.finish()
    return report
