"""A front-to-back MCAP scanner that files every message into arrays without decoding it.

Written by hand because the reference ``StreamReader`` was most of a read (docs/recorder.md).
No Python runs per message: a chunk's message offsets come from its message index records
(checked to tile the chunk, else the chunk is walked record by record), message headers are
read with numpy for all messages at once, and payloads stay in one joined buffer addressed by
(offset, length). It is one algorithm, kept whole: a single pass whose state (the open chunk
and its pending indexes, the run of top-level messages, channel registrations) every record
type reads and changes.

Layouts follow the MCAP spec (https://mcap.dev/spec). Schema, Channel, Metadata, Chunk
("zstd", "lz4", ""), Message (in and outside chunks) and Footer records are read; everything
else is skipped by its length. A file that ends early or is corrupt part-way is read up to the
first record that does not parse (a torn chunk is dropped whole), and :attr:`McapScan.tear`
says where and why.
"""

from __future__ import annotations

import struct
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np
import zstandard
from numpy.lib.stride_tricks import sliding_window_view

from recorder.errors import NotARecordingError

try:
    import lz4.frame as lz4_frame
except ImportError:  # pragma: no cover - lz4 is optional, as it is for mcap itself
    lz4_frame = None

MAGIC = b"\x89MCAP0\r\n"
PADDING = 16  # zero bytes after the last payload in McapScan.data

_RECORD = struct.Struct("<BQ")  # opcode, record length
_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_CHANNEL_IDS = struct.Struct("<HH")  # channel id, schema id
_CHUNK_HEAD = struct.Struct("<QQQI")  # start time, end time, uncompressed size, crc
_U64 = struct.Struct("<Q")
# A message record: opcode u8, length u64, channel id u16, sequence u32, log time u64,
# publish time u64, payload; byte offsets of its fields from the record start.
_CHANNEL_AT, _SEQUENCE_AT, _LOG_TIME_AT, _PUBLISH_TIME_AT, _PAYLOAD_AT = 9, 11, 15, 23, 31
_HEAD = _PAYLOAD_AT
_MESSAGE_FIXED = _HEAD - 9  # what the record length counts before the payload
_NEVER = np.iinfo(np.int64).max
# The largest uncompressed size a chunk may claim: 64 MiB, or 1024 times its compressed
# length (zstd's ratio on a real chunk is far below; the writers' chunks are 256 KiB–1 MiB).
_CHUNK_FLOOR, _CHUNK_RATIO = 1 << 26, 1024


class Opcode(IntEnum):
    """The record opcodes this scanner reads; others are skipped."""

    HEADER = 0x01
    FOOTER = 0x02
    SCHEMA = 0x03
    CHANNEL = 0x04
    MESSAGE = 0x05
    CHUNK = 0x06
    MESSAGE_INDEX = 0x07
    METADATA = 0x0C


# Plain ints for the hot loops: comparing against an IntEnum member is slower.
_MESSAGE, _SCHEMA, _CHANNEL = int(Opcode.MESSAGE), int(Opcode.SCHEMA), int(Opcode.CHANNEL)
_MESSAGE_INDEX = int(Opcode.MESSAGE_INDEX)


class McapScanError(NotARecordingError, ValueError):
    """The data is not MCAP: bad magic, or no complete record after it."""


class UnsupportedCompression(McapScanError):
    """A chunk uses a compression this process cannot decompress."""


@dataclass(frozen=True)
class Schema:
    id: int
    name: str
    encoding: str
    data: bytes = field(repr=False)


@dataclass(frozen=True)
class Channel:
    """A Channel record, with the schema its ``schema_id`` named when it was registered."""

    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: dict[str, str]
    schema: Schema | None


@dataclass(frozen=True)
class Metadata:
    name: str
    metadata: dict[str, str]


@dataclass(frozen=True, eq=False)
class Messages:
    """One channel's messages in file order; payload i is ``data[offset[i]:][:length[i]]``.

    Attributes
    ----------
    index : (n,) int64, position among all the file's messages (file order).
    log_time, publish_time : (n,) int64, ns, as the writer put them.
    sequence : (n,) uint32.
    offset, length : (n,) int64, payload bytes in :attr:`McapScan.data`.
    """

    index: np.ndarray
    log_time: np.ndarray
    publish_time: np.ndarray
    sequence: np.ndarray
    offset: np.ndarray
    length: np.ndarray


@dataclass(frozen=True)
class Tear:
    """Where reading stopped before the end: the offending record's file offset, and why."""

    offset: int
    reason: str


@dataclass(frozen=True, eq=False)
class McapScan:
    """Everything a scan found.

    Attributes
    ----------
    data : the decompressed chunks and the stretches of messages outside chunks, joined,
        then ``PADDING`` zero bytes; what ``Messages.offset`` points into.
    channels : Channel records by id, first registration of each id, in file order.
    messages : per channel id, the messages that came after their channel record.
    metadata : Metadata records in file order.
    complete : the footer was reached.
    tear : where and why reading stopped early; None when the file read to its end.
    """

    data: bytes = field(repr=False)
    channels: dict[int, Channel]
    messages: dict[int, Messages]
    metadata: list[Metadata]
    complete: bool
    tear: Tear | None


class _Corrupt(Exception):
    """A record that does not parse; the scan stops before it."""


def scan_mcap(data: bytes) -> McapScan:
    """Scan a whole MCAP file held in memory, front to back.

    Raises
    ------
    McapScanError
        ``data`` does not start with the MCAP magic and one complete record.
    UnsupportedCompression
        A chunk's compression is unknown, or is lz4 without the ``lz4`` package.
    """
    if data[: len(MAGIC)] != MAGIC:
        raise McapScanError(f"expected the MCAP magic, found {bytes(data[:len(MAGIC)])!r}")
    return _Scanner(data).run()


class _Scanner:
    """State of one scan: segments of message records, channel registrations, metadata."""

    def __init__(self, data: bytes) -> None:
        self._data = data
        self._segments: list[bytes | memoryview] = []  # joined into McapScan.data
        self._positions: list[np.ndarray] = []  # message record offsets in each segment
        self._heads: list[np.ndarray] = []  # and their first _HEAD bytes, (n, _HEAD) uint8
        self._n_messages = 0  # in closed segments
        self._run: list[int] = []  # top-level message records not yet in a segment
        self._run_start = self._run_end = 0
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._registered = np.full(1 << 16, _NEVER, dtype=np.int64)  # message index, by id
        self._metadata: list[Metadata] = []
        self._chunk_at: tuple[int, int] | None = None  # the chunk waiting for its indexes
        self._chunk_index: list[tuple[int, int]] = []
        self._records = 0
        self._complete = False
        self._tear: Tear | None = None
        self._decompressed: dict[int, Future[bytes]] = {}

    def run(self) -> McapScan:
        # Chunks decompress in a worker thread (zstd releases the GIL) while this one parses
        # the chunks before them.
        with ThreadPoolExecutor(max_workers=1, thread_name_prefix="mcap-zstd") as pool:
            self._decompressed = self._decompress_ahead(pool)
            try:
                self._top_level()
            except _Corrupt as exc:
                if not self._records:
                    raise McapScanError(str(exc)) from exc
            finally:
                for fut in self._decompressed.values():
                    fut.cancel()
        self._close_run()
        return self._result()

    def _decompress_ahead(self, pool: ThreadPoolExecutor) -> dict[int, Future[bytes]]:
        """Start decompressing every chunk the file holds whole, by chunk body offset."""
        data, size, pos = self._data, len(self._data), len(MAGIC)
        out: dict[int, Future[bytes]] = {}
        unpack = _RECORD.unpack_from
        while pos + _RECORD.size <= size:
            op, length = unpack(data, pos)
            end = pos + _RECORD.size + length
            if end > size or op == Opcode.FOOTER:
                break
            if op == Opcode.CHUNK:
                try:
                    compression, at, n, raw_size = _chunk_payload(data, pos + _RECORD.size, end)
                except (_Corrupt, struct.error, ValueError):
                    break  # the main pass finds and reports it
                out[pos + _RECORD.size] = pool.submit(
                    _decompress, compression, memoryview(data)[at : at + n], raw_size)
            pos = end
        return out

    # -- records in the data section ------------------------------------------------------

    def _top_level(self) -> None:
        data, size, pos = self._data, len(self._data), len(MAGIC)
        unpack = _RECORD.unpack_from
        run = self._run
        while pos < size:
            if size - pos < _RECORD.size:
                self._stop(pos, "file ends inside a record header")
            op, length = unpack(data, pos)
            end = pos + _RECORD.size + length
            if end > size:
                self._stop(pos, f"record of {length} bytes runs past the end of the file")
            if op == _MESSAGE_INDEX and self._chunk_at is not None:
                self._chunk_index.append((pos + _RECORD.size, end))
                pos = end
                continue
            self._end_chunk()
            if op == _MESSAGE:
                if length < _MESSAGE_FIXED:
                    self._stop(pos, f"message record of {length} bytes, shorter than its header")
                if not run:
                    self._run_start = pos
                run.append(pos - self._run_start)
                self._run_end = end
            elif op == Opcode.CHUNK:
                # Filed once its message indexes (the records after it) have been read.
                self._close_run()
                self._chunk_at = (pos, end)
                pos = end
                continue
            elif op == Opcode.FOOTER:
                self._records += 1
                self._complete = True
                if data[end : end + len(MAGIC)] != MAGIC:
                    self._stop(end, "no closing magic after the footer")
                return
            else:
                try:
                    self._record(op, pos + _RECORD.size, end)
                except _Corrupt as exc:
                    self._stop(pos, str(exc))
            self._records += 1
            pos = end
        self._stop(pos, "file ends before its footer")

    def _stop(self, pos: int, reason: str) -> None:
        self._end_chunk()  # a chunk read whole before the tear still counts
        self._tear = Tear(pos, reason)
        raise _Corrupt(reason)

    def _end_chunk(self) -> None:
        """File the chunk read last, if any; one that does not parse is where reading stops."""
        if self._chunk_at is None:
            return
        pos, end = self._chunk_at
        self._chunk_at = None
        index, self._chunk_index = self._chunk_index, []
        try:
            self._chunk(pos + _RECORD.size, end, index)
        except McapScanError:
            raise
        except (struct.error, ValueError) as exc:
            self._stop(pos, f"chunk record: {exc}")
        except _Corrupt as exc:
            self._stop(pos, str(exc))
        self._records += 1

    def _record(self, op: int, body: int, end: int) -> None:
        data = self._data
        try:
            if op == Opcode.SCHEMA:
                self._add_schema(_schema(data, body, end))
            elif op == Opcode.CHANNEL:
                channel = _with_schema(_channel(data, body, end), self._schemas)
                self._add_channel(channel, self._message_count())
            elif op == Opcode.METADATA:
                name, pos = _string(data, body, end)
                self._metadata.append(Metadata(name, _string_map(data, pos, end)[0]))
        except (struct.error, ValueError) as exc:  # UnicodeDecodeError is a ValueError
            raise _Corrupt(f"{Opcode(op).name.lower()} record: {exc}") from exc

    def _message_count(self) -> int:
        return self._n_messages + len(self._run)

    def _close_run(self) -> None:
        """Top-level messages so far become a segment (the file bytes that hold them)."""
        if self._run:
            view = memoryview(self._data)[self._run_start : self._run_end]
            positions = np.asarray(self._run, dtype=np.int64)
            heads = _heads(view, positions)
            assert heads is not None  # each record was checked against the file's end
            self._add_segment(view, positions, heads)
            self._run.clear()

    def _add_segment(self, buf: bytes | memoryview, positions: np.ndarray,
                     heads: np.ndarray) -> None:
        self._segments.append(buf)
        self._positions.append(positions)
        self._heads.append(heads)
        self._n_messages += len(positions)

    def _add_schema(self, schema: Schema) -> None:
        self._schemas[schema.id] = schema

    def _add_channel(self, channel: Channel, first_message: int) -> None:
        if channel.id not in self._channels:
            self._channels[channel.id] = channel
            self._registered[channel.id] = first_message

    # -- chunks ---------------------------------------------------------------------------

    def _chunk(self, body: int, end: int, index: list[tuple[int, int]]) -> None:
        """Decompress a chunk and file its records; a chunk that does not parse adds nothing.

        ``index`` holds the (body, end) of the chunk's message index records, if any.
        """
        data = self._data
        ahead = self._decompressed.pop(body, None)
        if ahead is not None:
            buf = ahead.result()  # raises what decompressing raised
        else:
            compression, pos, n, size = _chunk_payload(data, body, end)
            buf = _decompress(compression, memoryview(data)[pos : pos + n], size)
        others: list[tuple[int, int, int, int]] = []
        positions = _indexed(data, index)
        heads = None if positions is None else _heads(buf, positions)
        if positions is None or heads is None or not _back_to_back(heads, positions, len(buf)):
            positions, others = _walk(buf)
            heads = _heads(buf, positions)
        if heads is None or (len(heads) and _field(heads, 1, "<u8").min() < _MESSAGE_FIXED):
            raise _Corrupt("chunk holds a message record shorter than its header")
        # Schemas and channels inside the chunk count only once the whole chunk has parsed.
        first = self._message_count()
        parsed = [(_schema(buf, b, e) if op == _SCHEMA else _channel(buf, b, e), k)
                  for op, b, e, k in others]
        for record, k in parsed:
            if isinstance(record, Schema):
                self._add_schema(record)
            else:
                self._add_channel(_with_schema(record, self._schemas), first + k)
        self._add_segment(buf, positions, heads)

    # -- the result -----------------------------------------------------------------------

    def _result(self) -> McapScan:
        bases = np.cumsum([0, *(len(s) for s in self._segments)])
        blob = b"".join([*self._segments, bytes(PADDING)])
        pos = np.concatenate([np.zeros(0, np.int64),
                              *(p + b for p, b in zip(self._positions, bases, strict=False))])
        heads = np.concatenate([np.zeros((0, _HEAD), np.uint8), *self._heads])
        cid = _field(heads, _CHANNEL_AT, "<u2")
        # A message before its channel record belongs to no channel (only a corrupt file).
        kept = np.flatnonzero(self._registered[cid] <= np.arange(len(pos)))
        order = kept[np.argsort(cid[kept], kind="stable")]  # radix sort of uint16
        ends = np.cumsum(np.bincount(cid[order], minlength=1 << 16))
        offset = pos[order] + _HEAD
        log_time = _field(heads, _LOG_TIME_AT, "<i8")[order]
        publish_time = _field(heads, _PUBLISH_TIME_AT, "<i8")[order]
        sequence = _field(heads, _SEQUENCE_AT, "<u4")[order]
        length = _field(heads, 1, "<i8")[order] - _MESSAGE_FIXED
        messages = {}
        for c in self._channels:
            sel = slice(int(ends[c - 1]) if c else 0, int(ends[c]))
            messages[c] = Messages(index=order[sel], log_time=log_time[sel],
                                   publish_time=publish_time[sel], sequence=sequence[sel],
                                   offset=offset[sel], length=length[sel])
        return McapScan(data=blob, channels=dict(self._channels), messages=messages,
                        metadata=self._metadata, complete=self._complete, tear=self._tear)


def byte_view(u8: np.ndarray, dtype: str | np.dtype) -> np.ndarray:
    """A view of ``u8`` whose element i is the ``dtype`` value stored at byte i.

    Indexing it with byte offsets reads unaligned fields at those offsets in one gather.
    """
    dt = np.dtype(dtype)
    return np.ndarray((max(len(u8) - dt.itemsize + 1, 0),), dt, buffer=u8, strides=(1,))


def _indexed(data: bytes, index: list[tuple[int, int]]) -> np.ndarray | None:
    """Sorted message offsets from a chunk's message index records; None without any."""
    parts = []
    for body, end in index:
        (n,) = _U32.unpack_from(data, body + _U16.size)
        start = body + _U16.size + _U32.size
        if start + n > end or n % 16:
            return None
        parts.append(np.frombuffer(data, "<u8", n // 8, start)[1::2])
    if not parts:
        return None
    return np.sort(np.concatenate(parts)).astype(np.int64)


def _back_to_back(heads: np.ndarray, positions: np.ndarray, size: int) -> bool:
    """Whether the records at ``positions`` are all messages and fill the chunk exactly, so
    that the chunk's message indexes stand for walking it record by record."""
    if not len(positions) or positions[0] != 0 or (heads[:, 0] != _MESSAGE).any():
        return False
    ends = positions + _RECORD.size + _field(heads, 1, "<i8")
    return bool((ends[:-1] == positions[1:]).all() and ends[-1] == size)


def _heads(buf: bytes | memoryview, positions: np.ndarray) -> np.ndarray | None:
    """(n, _HEAD) uint8: the message records at ``positions`` up to their payloads; None when
    one runs past the end of ``buf``."""
    u8 = np.frombuffer(buf, dtype=np.uint8)
    if not len(positions):
        return np.zeros((0, _HEAD), dtype=np.uint8)
    # min and max, not the ends: offsets from a damaged message index need not be sorted
    # once read as int64 (an offset of 2**63 or more turns negative).
    if positions.min() < 0 or positions.max() > len(u8) - _HEAD:
        return None
    return sliding_window_view(u8, _HEAD)[positions]


def _field(heads: np.ndarray, at: int, dtype: str) -> np.ndarray:
    """Column ``at`` of ``heads`` read as ``dtype``, copied out."""
    if not len(heads):
        return np.zeros(0, dtype)
    return np.ndarray((len(heads),), dtype, buffer=heads, offset=at, strides=(_HEAD,)).copy()


def _walk(buf: bytes) -> tuple[np.ndarray, list[tuple[int, int, int, int]]]:
    """Offsets of the message records in a chunk, and (opcode, body, end, messages before)
    of its schema and channel records. Everything else in a chunk is skipped, as by mcap."""
    positions: list[int] = []
    append = positions.append
    others: list[tuple[int, int, int, int]] = []
    unpack = _RECORD.unpack_from
    pos, size = 0, len(buf)
    try:
        while pos < size:
            op, length = unpack(buf, pos)
            if op == _MESSAGE:
                append(pos)
            elif op == _SCHEMA or op == _CHANNEL:
                others.append((op, pos + _RECORD.size, pos + _RECORD.size + length,
                               len(positions)))
            pos += _RECORD.size + length
    except struct.error as exc:
        raise _Corrupt(f"chunk ends inside a record header at {pos}") from exc
    if pos != size:
        raise _Corrupt(f"a record runs {pos - size} bytes past the end of its chunk")
    return np.asarray(positions, dtype=np.int64), others


def _chunk_payload(data: bytes, body: int, end: int) -> tuple[str, int, int, int]:
    """A chunk record's compression, data offset, data length and uncompressed size."""
    _start, _end, size, _crc = _CHUNK_HEAD.unpack_from(data, body)
    compression, pos = _string(data, body + _CHUNK_HEAD.size, end)
    (n,) = _U64.unpack_from(data, pos)
    pos += _U64.size
    if pos + n > end:
        raise _Corrupt(f"chunk data of {n} bytes runs past its record")
    return compression, pos, n, size


def implausible_chunk(compression: str, data: bytes | memoryview, size: int) -> str | None:
    """Why a chunk's sizes cannot be right, or None: decompressing allocates what its record
    (``size``, bytes uncompressed) or its zstd/lz4 frame header claims, so a damaged size
    field would ask for terabytes or overflow a C size."""
    if size > max(_CHUNK_FLOOR, _CHUNK_RATIO * len(data)):
        return f"{compression} chunk of {len(data)} bytes claims {size} bytes uncompressed"
    try:
        if compression == "zstd":
            claimed = zstandard.get_frame_parameters(data).content_size
            unknown = zstandard.CONTENTSIZE_UNKNOWN
        elif compression == "lz4" and lz4_frame is not None:
            claimed, unknown = lz4_frame.get_frame_info(data)["content_size"], 0
        else:
            return None
    except (zstandard.ZstdError, RuntimeError) as exc:
        return f"{compression} chunk does not decompress: {exc}"
    if claimed not in (unknown, size):
        return f"{compression} chunk's frame holds {claimed} bytes, its record says {size}"
    return None


def _decompress(compression: str, data: memoryview, size: int) -> bytes:
    if compression == "":
        return bytes(data)
    why = implausible_chunk(compression, data, size)
    if why is not None:
        raise _Corrupt(why)
    try:
        if compression == "zstd":
            return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
        if compression == "lz4":
            if lz4_frame is None:
                raise UnsupportedCompression(
                    "chunk compressed with lz4: install the lz4 package to read it")
            out: bytes = lz4_frame.decompress(data)
            return out
    except (zstandard.ZstdError, RuntimeError) as exc:
        raise _Corrupt(f"{compression} chunk does not decompress: {exc}") from exc
    raise UnsupportedCompression(f"unsupported chunk compression {compression!r}")


def _string(buf: bytes, pos: int, end: int) -> tuple[str, int]:
    (n,) = _U32.unpack_from(buf, pos)
    start = pos + _U32.size
    if start + n > end:
        raise _Corrupt(f"string of {n} bytes runs past its record")
    return str(buf[start : start + n], "utf-8"), start + n


def _string_map(buf: bytes, pos: int, end: int) -> tuple[dict[str, str], int]:
    (n,) = _U32.unpack_from(buf, pos)
    pos += _U32.size
    stop = pos + n
    if stop > end:
        raise _Corrupt(f"map of {n} bytes runs past its record")
    out: dict[str, str] = {}
    while pos < stop:
        key, pos = _string(buf, pos, stop)
        out[key], pos = _string(buf, pos, stop)
    return out, pos


def _schema(buf: bytes, body: int, end: int) -> Schema:
    (sid,) = _U16.unpack_from(buf, body)
    name, pos = _string(buf, body + _U16.size, end)
    encoding, pos = _string(buf, pos, end)
    (n,) = _U32.unpack_from(buf, pos)
    pos += _U32.size
    if pos + n > end:
        raise _Corrupt(f"schema data of {n} bytes runs past its record")
    return Schema(sid, name, encoding, bytes(buf[pos : pos + n]))


def _channel(buf: bytes, body: int, end: int) -> Channel:
    cid, sid = _CHANNEL_IDS.unpack_from(buf, body)
    topic, pos = _string(buf, body + _CHANNEL_IDS.size, end)
    encoding, pos = _string(buf, pos, end)
    metadata, _ = _string_map(buf, pos, end)
    return Channel(cid, sid, topic, encoding, metadata, None)


def _with_schema(channel: Channel, schemas: dict[int, Schema]) -> Channel:
    schema = schemas.get(channel.schema_id)
    return Channel(channel.id, channel.schema_id, channel.topic, channel.message_encoding,
                   channel.metadata, schema)
