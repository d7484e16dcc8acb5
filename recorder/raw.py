"""Raw MCAP writing: one channel per key, schemas embedded, malformed payloads quarantined.

The writer never decodes a payload to write it: bytes go into the file as they arrived. It
does parse each protobuf payload once to decide whether it belongs on its channel or in
quarantine (docs/recorder.md says why).
"""

from __future__ import annotations

import heapq
import json
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import IO

from google.protobuf.message import DecodeError, Message

import schemas
from recorder.errors import RecordingError
from recorder.mcap_writer import McapWriter

CHUNK_SIZE_BYTES = 256 * 1024
MAX_SPANS = 64  # missing-sequence spans kept per stream: the longest ones
QUARANTINE_PREFIX = "quarantine/"
RAW_ENCODING = "application/octet-stream"
PROFILE = "pbdlab-raw"


@dataclass
class StreamStats:
    """What one channel received: counts and sequence accounting.

    A missing span is a run of sequence numbers never seen (a device's dropout, a device
    process restarted, a link cut): ``(first missing, last missing, log time of the sample
    before it, log time of the sample after it)``. The :data:`MAX_SPANS` longest are kept,
    so a long outage is always named however many single dropouts a stream has.
    """

    key: str
    schema: str
    messages: int = 0
    gaps: int = 0  # sequence numbers never seen (device drops or transport loss)
    out_of_order: int = 0  # sequence numbers at or below one already seen
    first_seq: int | None = None
    last_seq: int | None = None
    quarantined: int = 0
    last_log_ns: int | None = None
    _spans: list[tuple[int, int, int, int, int]] = field(default_factory=list, repr=False)

    def account(self, seq: int, log_ns: int | None = None) -> None:
        """Count ``seq`` (received at ``log_ns``) against the expected next sequence number."""
        if self.first_seq is None:
            self.first_seq = seq
        if self.last_seq is None:
            pass
        elif seq > self.last_seq + 1:
            self.gaps += seq - self.last_seq - 1
            if log_ns is not None:
                self._keep_span(self.last_seq + 1, seq - 1, self.last_log_ns or 0, log_ns)
        elif seq <= self.last_seq:
            self.out_of_order += 1
            return
        self.last_seq = seq
        self.last_log_ns = log_ns

    def restart(self) -> None:
        """A new session: its device counts from its own first sequence number again."""
        self.last_seq = self.last_log_ns = None

    def _keep_span(self, first: int, last: int, after_ns: int, before_ns: int) -> None:
        span = (last - first + 1, first, last, after_ns, before_ns)
        if len(self._spans) < MAX_SPANS:
            heapq.heappush(self._spans, span)
        elif span > self._spans[0]:
            heapq.heapreplace(self._spans, span)

    @property
    def missing_spans(self) -> list[dict[str, int]]:
        """The longest missing spans kept, in sequence order."""
        return [{"first_missing": first, "last_missing": last, "after_unix_ns": after,
                 "before_unix_ns": before}
                for _n, first, last, after, before in sorted(self._spans, key=lambda s: s[1])]

    def as_dict(self) -> dict[str, object]:
        return {
            "key": self.key,
            "schema": self.schema,
            "messages": self.messages,
            "gaps": self.gaps,
            "out_of_order": self.out_of_order,
            "first_seq": self.first_seq,
            "last_seq": self.last_seq,
            "quarantined": self.quarantined,
            "missing_spans": self.missing_spans,
        }


@dataclass
class Channel:
    """A channel of the file: where one (key, encoding) pair is filed."""

    id: int
    key: str
    encoding: str
    stats: StreamStats
    probe: Message | None  # reused to validate payloads; None: bytes, never validated


@dataclass
class RawWriter:
    """Writes zenoh samples into a raw pbdlab MCAP file.

    ``channel_metadata(key)`` is asked once per new key for the names that never change
    (patch names, joint names, nominal rate); it returns a flat str→str mapping.
    """

    stream: IO[bytes]
    chunk_size: int = CHUNK_SIZE_BYTES
    channel_metadata: Callable[[str], Mapping[str, str]] | None = None
    _writer: McapWriter = field(init=False)
    _channels: dict[tuple[str, str], Channel] = field(init=False, default_factory=dict)
    _quarantine: dict[str, int] = field(init=False, default_factory=dict)
    _schemas: dict[str, int] = field(init=False, default_factory=dict)
    quarantined: int = field(init=False, default=0)
    messages: int = field(init=False, default=0)

    def __post_init__(self) -> None:
        self._writer = McapWriter(self.stream, chunk_size=self.chunk_size, profile=PROFILE,
                                  library="pbdlab recorder")

    @property
    def streams(self) -> list[StreamStats]:
        return [ch.stats for ch in self._channels.values()]

    def channel(self, key: str, encoding: str) -> Channel:
        """The channel for ``key`` with ``encoding``, registered on first use."""
        return self._channels.get((key, encoding)) or self._open_channel(key, encoding)

    def write_to(self, ch: Channel, payload: bytes, log_time_ns: int, seq: int | None,
                 stamp_ns: int | None) -> None:
        """File one sample into ``ch``; ``seq``/``stamp_ns`` come from its attachment, if any."""
        probe = ch.probe
        if probe is not None:
            try:
                probe.ParseFromString(payload)
            except DecodeError as exc:
                self._quarantine_sample(ch.key, ch.encoding, payload, log_time_ns, str(exc))
                ch.stats.quarantined += 1
                return
            if seq is None:
                seq, stamp_ns = _seq_and_stamp(probe)
        if seq is not None:
            ch.stats.account(seq, log_time_ns)
        ch.stats.messages += 1
        self.messages += 1
        publish = stamp_ns if stamp_ns is not None and stamp_ns >= 0 else log_time_ns
        self._writer.add_message(ch.id, log_time_ns, payload, publish, (seq or 0) & 0xFFFFFFFF)

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        self._writer.add_metadata(name, dict(data))

    def flush(self) -> None:
        """Close the chunk in progress and push it to the OS (what a crash cannot lose)."""
        self._writer.flush()

    def finish(self) -> None:
        self._writer.finish()
        self.stream.flush()

    def _open_channel(self, key: str, encoding: str) -> Channel:
        media, schema_name = schemas.parse_encoding(encoding)
        cls = schemas.message_type(schema_name) if media == schemas.PROTOBUF_ENCODING else None
        meta = {"zenoh_encoding": encoding}
        if self.channel_metadata is not None:
            meta.update(self.channel_metadata(key))
        if cls is not None:
            schema_id = self._schema_id(cls)
            cid = self._writer.register_channel(key, "protobuf", schema_id, meta)
        else:
            cid = self._writer.register_channel(key, RAW_ENCODING, 0, meta)
        ch = Channel(cid, key, encoding, StreamStats(key, schema_name if cls else encoding),
                     cls() if cls is not None else None)
        self._channels[(key, encoding)] = ch
        return ch

    def _schema_id(self, cls: type[Message]) -> int:
        name = cls.DESCRIPTOR.full_name
        if name not in self._schemas:
            self._schemas[name] = self._writer.register_schema(
                name, "protobuf", schemas.file_descriptor_set(cls)
            )
        return self._schemas[name]

    def _quarantine_sample(
        self, key: str, encoding: str, payload: bytes, log_time_ns: int, reason: str
    ) -> None:
        cid = self._quarantine.get(key)
        if cid is None:
            meta = {"key": key, "zenoh_encoding": encoding, "first_error": reason}
            cid = self._writer.register_channel(QUARANTINE_PREFIX + key, RAW_ENCODING, 0, meta)
            self._quarantine[key] = cid
        self.quarantined += 1
        self._writer.add_message(cid, log_time_ns, payload, log_time_ns)


def _seq_and_stamp(msg: Message) -> tuple[int | None, int | None]:
    """Sequence and device stamp read from a decoded message that came without attachment."""
    if hasattr(msg, "seq") and hasattr(msg, "stamp_ns"):
        return int(msg.seq), int(msg.stamp_ns)
    ts = getattr(msg, "timestamp", None)
    if ts is not None:
        return None, ts.seconds * 1_000_000_000 + ts.nanos
    return None, None


def metadata_json(values: Mapping[str, object]) -> dict[str, str]:
    """MCAP metadata is str→str: scalars as text, anything nested as JSON."""
    return {k: v if isinstance(v, str) else json.dumps(v) for k, v in values.items()}


def device_record_name(rig: str, device: str, first: bool) -> str:
    """The metadata record of a device's ``@info``: ``device/<device>`` for the first rig of
    the file to have that device (a one-rig file's only), ``device/<rig>/<device>`` for
    every other rig's."""
    return f"device/{device}" if first else f"device/{rig}/{device}"


def device_record(metadata: Mapping[str, Mapping[str, str]], rig: str,
                  device: str) -> Mapping[str, str] | None:
    """The ``@info`` record of ``rig``'s ``device`` in a file's metadata (see
    :func:`device_record_name`), None when the file has none."""
    return metadata.get(f"device/{rig}/{device}", metadata.get(f"device/{device}"))


def open_output(path: str) -> IO[bytes]:
    """Open ``path`` for a new recording, with an error that names it."""
    try:
        return open(path, "wb")  # noqa: SIM115 - owned by the recorder until finish
    except OSError as exc:
        raise RecordingError(f"cannot write {path}: {exc.strerror or exc}") from exc
