"""What a replay publishes and when: an MCAP file's channels chosen, keyed and put in order.

No sockets here: a scanned file (:func:`load`) and a :class:`ReplayConfig` in, a
:class:`Schedule` out. The file is read by the project's scanner (:mod:`recorder.mcap_scan`),
so a file cut short plays up to its tear.

Keys. A pbdlab raw recording names each channel by its zenoh key and keeps the sample's
zenoh encoding in the channel metadata (``zenoh_encoding``); a quarantine channel
(``quarantine/<key>``) keeps the key its payloads came on. Any other channel is foreign: its
topic gives the key (``/a/b`` -> ``a/b``) and its MCAP message encoding the zenoh encoding.

Attachments. The recorder files the attachment's sequence number in MCAP's u32 ``sequence``
and the device stamp as ``publish_time`` (the receive time when there was none). A message
plays with the attachment ``(sequence, publish_time)``; the sequence is the payload's own
``seq`` field when the payload has one whose low 32 bits match, so a 64-bit sequence survives
the file. A message filed with sequence 0 and publish time = log time came without a device
stamp and plays without an attachment, as it arrived.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zenoh
from google.protobuf.message import DecodeError

import schemas
from learning.errors import ParameterError, PbdlabError
from recorder.mcap_scan import Channel, McapScan, McapScanError, scan_mcap
from recorder.raw import device_record

__all__ = ["Recording", "ReplayConfig", "ReplayError", "Schedule", "Stream", "load",
           "schedule"]

QUARANTINE_PREFIX = "quarantine/"
SESSION_ENCODING = schemas.encoding_for(schemas.SessionEvent)
NOT_AN_EVENT = -1

# MCAP's well-known message encodings (https://mcap.dev/spec/registry) -> zenoh encodings;
# the schema name, when there is one, follows a ';' as in pbdlab's own encodings.
FOREIGN_ENCODINGS = {
    "protobuf": "application/protobuf",
    "json": "application/json",
    "cdr": "application/cdr",
    "cbor": "application/cbor",
    "msgpack": "application/msgpack",
    "ros1": "application/x-ros1",
    "flatbuffer": "application/x-flatbuffer",
}


class ReplayError(PbdlabError):
    """A recording cannot be replayed: not MCAP, nothing selected, no listener, a timeout."""


@dataclass(frozen=True)
class ReplayConfig:
    """Which channels play, which part of the file, how fast, how long to wait for listeners.

    Attributes
    ----------
    speed : recorded seconds per wall second; 0 publishes as fast as the link takes.
    start_s, end_s : the part played, s from the file's first log time (None: from the
        first / to the last message), both ends included.
    keys, exclude : zenoh key expressions over each channel's source key (the topic as
        recorded, or the key derived from a foreign topic); a channel plays when a ``keys``
        expression includes it (every channel when empty) and no ``exclude`` one does.
    remap : (old, new) key prefixes, whole chunks; the first that matches a key applies,
        after ``rig``.
    rig : publish ``pbd/<any rig>/...`` as ``pbd/<rig>/...``; session events name this rig.
    loop : how many times the schedule plays.
    wait_subscribers_s : how long to wait for a subscriber on every key; 0 does not wait.
    delivery_timeout_s : how long the drain handshake waits for a recorder, s.
    status_interval_s : how often progress is reported, s.
    """

    speed: float = 1.0
    start_s: float | None = None
    end_s: float | None = None
    keys: tuple[str, ...] = ()
    exclude: tuple[str, ...] = ()
    remap: tuple[tuple[str, str], ...] = ()
    rig: str | None = None
    loop: int = 1
    wait_subscribers_s: float = 10.0
    delivery_timeout_s: float = 60.0
    status_interval_s: float = 1.0

    def check(self) -> None:
        """Raise ParameterError naming the first field out of range or malformed."""
        for name in ("speed", "wait_subscribers_s", "delivery_timeout_s", "status_interval_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ParameterError(f"{name} must be a finite number >= 0, got {v!r}")
        for name in ("start_s", "end_s"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v >= 0):
                raise ParameterError(f"{name} must be a number of seconds >= 0, got {v!r}")
        if self.start_s is not None and self.end_s is not None and self.start_s > self.end_s:
            raise ParameterError(f"start_s {self.start_s:g} is after end_s {self.end_s:g}")
        if not (isinstance(self.loop, int) and self.loop >= 1):
            raise ParameterError(f"loop must be an integer >= 1, got {self.loop!r}")
        for name in ("keys", "exclude"):
            for expr in getattr(self, name):
                key_expr(expr, name)
        for old, new in self.remap:
            for side in (old, new):
                if not _is_key(side):
                    raise ParameterError(f"remap {old}={new}: {side!r} is not a zenoh key "
                                         f"(chunks separated by '/', no wildcards)")
        if self.rig is not None and (not _is_key(self.rig) or "/" in self.rig):
            raise ParameterError(f"rig {self.rig!r} must be one key chunk, without '/' or "
                                 f"wildcards")


@dataclass(frozen=True)
class Recording:
    """A scanned MCAP file and its header's profile."""

    path: Path
    scan: McapScan
    profile: str

    @property
    def truncated(self) -> str | None:
        """Why and where reading stopped before the end; None for a whole file."""
        tear = self.scan.tear
        return None if tear is None else f"unreadable near byte {tear.offset} ({tear.reason})"


@dataclass(frozen=True)
class Stream:
    """Where one channel's messages go: its key and encoding on the bus."""

    topic: str  # as recorded
    key: str  # published on
    encoding: str
    events: bool = False  # the payloads are pbdlab SessionEvents


@dataclass(frozen=True, eq=False)
class Schedule:
    """Every message to publish, in play order (recorded log time; ties in file order).

    Attributes
    ----------
    streams : the publishing targets; ``stream[i]`` indexes it.
    t_ns : (n,) int64, recorded time of each message from the start of the window, ns.
    stream, offset, length : (n,) int64: target, payload bytes in ``data``.
    attachments : (n,) the 16-byte attachment of each message, or None.
    kind : (n,) int8, SessionEvent kind of a session event, else ``NOT_AN_EVENT``.
    payloads : replacement payloads by position (session events rewritten for the selection).
    skipped : (topic, why) of each channel that cannot be published.
    queryables : the ``@info`` replies a recorder asks for, by key.
    span_s : recorded time from the window's first to its last message, s.
    """

    path: Path
    profile: str
    data: bytes = field(repr=False)
    streams: list[Stream]
    t_ns: np.ndarray
    stream: np.ndarray
    offset: np.ndarray
    length: np.ndarray
    attachments: list[bytes | None] = field(repr=False)
    kind: np.ndarray
    payloads: dict[int, bytes] = field(repr=False)
    skipped: list[tuple[str, str]]
    queryables: dict[str, dict[str, object]]
    truncated: str | None
    span_s: float

    def __len__(self) -> int:
        return len(self.t_ns)

    def payload(self, i: int) -> bytes:
        got = self.payloads.get(i)
        if got is not None:
            return got
        off = int(self.offset[i])
        return self.data[off: off + int(self.length[i])]

    @property
    def bytes(self) -> int:
        return int(self.length.sum())

    def skipped_line(self) -> str | None:
        """The channels that cannot be published, in one line; None when there are none."""
        if not self.skipped:
            return None
        return (f"{len(self.skipped)} channel(s) not replayed: "
                + "; ".join(f"{t!r} ({why})" for t, why in self.skipped))


def key_expr(text: str, what: str) -> zenoh.KeyExpr:
    """``text`` as a zenoh key expression, or ParameterError naming ``what``."""
    try:
        return zenoh.KeyExpr(text)
    except zenoh.ZError as exc:
        raise ParameterError(f"{what} {text!r} is not a zenoh key expression: "
                             f"{str(exc).split(' at /')[0]}") from None


def _is_key(text: str) -> bool:
    """A concrete zenoh key: a valid key expression without wildcards."""
    if not text or "*" in text or "$" in text:
        return False
    try:
        zenoh.KeyExpr(text)
    except zenoh.ZError:
        return False
    return True


def load(path: Path) -> Recording:
    """Scan ``path``; ReplayError when it is missing or not MCAP."""
    path = Path(path)
    if not path.is_file():
        raise ReplayError(f"{path}: no such file" if not path.exists() else
                          f"{path}: not a file")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ReplayError(f"{path}: cannot read: {exc.strerror or exc}") from None
    try:
        scan = scan_mcap(data)
    except McapScanError as exc:
        raise ReplayError(f"{path}: not an MCAP file ({exc})") from None
    return Recording(path, scan, _profile(data))


def _profile(data: bytes) -> str:
    """The Header record's profile ('' when the file does not start with one)."""
    at = 8  # after the magic
    if len(data) < at + 13 or data[at] != 0x01:
        return ""
    n = int.from_bytes(data[at + 9: at + 13], "little")
    return data[at + 13: at + 13 + n].decode("utf-8", "replace")


def schedule(rec: Recording, cfg: ReplayConfig) -> Schedule:
    """What ``cfg`` selects of ``rec``, keyed and ordered; ReplayError when nothing is left."""
    cfg.check()
    scan = rec.scan
    include = [key_expr(k, "keys") for k in cfg.keys]
    exclude = [key_expr(k, "exclude") for k in cfg.exclude]
    skipped: list[tuple[str, str]] = []
    chosen: dict[int, Stream] = {}
    source_of: dict[int, str] = {}  # channel id -> the bus key its messages were counted on
    for cid, ch in scan.channels.items():
        planned = _plan(ch, cfg)
        if isinstance(planned, str):
            skipped.append((ch.topic, planned))
            continue
        source, stream = planned
        source_of[cid] = ch.metadata.get("key", source) if _quarantined(ch) else source
        selected = not include or any(e.includes(source) for e in include)
        if selected and not any(e.includes(source) for e in exclude):
            chosen[cid] = stream
    everything = [m for m in scan.messages.values() if len(m.log_time)]
    if not everything:
        raise ReplayError(f"{rec.path}: holds no messages")
    first_ns = min(int(m.log_time.min()) for m in everything)
    last_ns = max(int(m.log_time.max()) for m in everything)
    if not chosen:
        why = "; ".join(f"{t!r} ({w})" for t, w in skipped)
        raise ReplayError(f"{rec.path}: no channel left to replay"
                          + (f" after keys {list(cfg.keys)} / exclude {list(cfg.exclude)}"
                             if cfg.keys or cfg.exclude else "")
                          + (f"; not publishable: {why}" if why else ""))
    lo = first_ns + (round(cfg.start_s * 1e9) if cfg.start_s is not None else 0)
    hi = first_ns + round(cfg.end_s * 1e9) if cfg.end_s is not None else last_ns
    return _build(rec, cfg, chosen, source_of, skipped, lo, hi, first_ns, last_ns)


def _build(rec: Recording, cfg: ReplayConfig, chosen: dict[int, Stream],
           source_of: dict[int, str], skipped: list[tuple[str, str]], lo: int, hi: int,
           first_ns: int, last_ns: int) -> Schedule:
    scan = rec.scan
    streams: list[Stream] = []
    index_of: dict[Stream, int] = {}
    cols: dict[str, list[np.ndarray]] = {k: [] for k in
                                         ("t", "log", "index", "stream", "off", "len", "seq",
                                          "pub", "kind")}
    for cid, st in chosen.items():
        m = scan.messages.get(cid)
        if m is None or not len(m.log_time):
            continue
        si = index_of.setdefault(st, len(streams))
        if si == len(streams):
            streams.append(st)
        kind = (_event_kinds(scan.data, m.offset, m.length) if st.events
                else np.full(len(m.log_time), NOT_AN_EVENT, np.int8))
        # START and STOP bracket every window, so a recorder sees one whole session.
        bracket = (kind == schemas.SessionEvent.START) | (kind == schemas.SessionEvent.STOP)
        keep = ((m.log_time >= lo) & (m.log_time <= hi)) | bracket
        cols["t"].append(np.clip(m.log_time[keep], lo, hi) - lo)
        cols["log"].append(m.log_time[keep])
        cols["index"].append(m.index[keep])
        cols["stream"].append(np.full(int(keep.sum()), si, np.int64))
        cols["off"].append(m.offset[keep])
        cols["len"].append(m.length[keep])
        cols["seq"].append(_sequences(st, scan.data, m.sequence[keep], m.offset[keep],
                                      m.length[keep]))
        cols["pub"].append(m.publish_time[keep])
        cols["kind"].append(kind[keep])
    c = {k: np.concatenate(v) if v else np.zeros(0, np.int64) for k, v in cols.items()}
    # Clamped time first, then recorded time (a START before the window stays first), then
    # file order for equal times.
    order = np.lexsort((c["index"], c["log"], c["t"]))
    c = {k: v[order] for k, v in c.items()}
    if not ((c["log"] >= lo) & (c["log"] <= hi)).any():
        raise ReplayError(f"{rec.path}: no message between {(lo - first_ns) / 1e9:g} s and "
                          f"{(hi - first_ns) / 1e9:g} s (the file spans 0 to "
                          f"{(last_ns - first_ns) / 1e9:g} s)")
    seq = c["seq"].astype(np.uint64)
    attachments: list[bytes | None] = [
        None if s == 0 and p == g else schemas.pack_attachment(s, p)
        for s, p, g in zip(seq.tolist(), c["pub"].tolist(), c["log"].tolist(), strict=True)]
    payloads = _rewritten_events(rec, cfg, streams, c, chosen, source_of)
    t = c["t"].astype(np.int64)
    return Schedule(
        path=rec.path, profile=rec.profile, data=scan.data, streams=streams, t_ns=t,
        stream=c["stream"].astype(np.int64), offset=c["off"].astype(np.int64),
        length=c["len"].astype(np.int64), attachments=attachments,
        kind=c["kind"].astype(np.int8), payloads=payloads, skipped=skipped,
        queryables=_queryables(rec, streams), truncated=rec.truncated,
        span_s=float(t[-1] - t[0]) / 1e9 if len(t) else 0.0)


def _quarantined(ch: Channel) -> bool:
    return ch.topic.startswith(QUARANTINE_PREFIX) and "key" in ch.metadata


def _plan(ch: Channel, cfg: ReplayConfig) -> tuple[str, Stream] | str:
    """(source key, stream) for a channel, or why it cannot be published."""
    meta = ch.metadata
    if "zenoh_encoding" in meta:  # written by the pbdlab recorder
        source = ch.topic
        bus_key = meta["key"] if _quarantined(ch) else ch.topic
        encoding = meta["zenoh_encoding"]
        if not _is_key(bus_key):
            return f"{bus_key!r} is not a zenoh key"
    else:
        source = bus_key = ch.topic.strip("/")
        media = FOREIGN_ENCODINGS.get(ch.message_encoding)
        if media is None:
            return f"unknown message encoding {ch.message_encoding!r}"
        if not _is_key(bus_key):
            return "topic is not a zenoh key"
        name = ch.schema.name if ch.schema is not None else ""
        encoding = f"{media};{name}" if name else media
    key = _out_key(bus_key, cfg)
    if not _is_key(key):
        return f"remapped to {key!r}, not a zenoh key"
    return source, Stream(ch.topic, key, encoding, encoding == SESSION_ENCODING)


def _out_key(key: str, cfg: ReplayConfig) -> str:
    """``key`` after ``rig``, then the first ``remap`` that matches whole chunks."""
    if cfg.rig is not None:
        parts = key.split("/", 2)
        if len(parts) == 3 and parts[0] == "pbd":
            key = f"pbd/{cfg.rig}/{parts[2]}"
    for old, new in cfg.remap:
        if key == old or key.startswith(old + "/"):
            return new + key[len(old):]
    return key


def _event_kinds(data: bytes, offset: np.ndarray, length: np.ndarray) -> np.ndarray:
    out = np.full(len(offset), NOT_AN_EVENT, np.int8)
    for i, (o, n) in enumerate(zip(offset.tolist(), length.tolist(), strict=True)):
        try:
            out[i] = schemas.SessionEvent.FromString(data[o: o + n]).kind
        except DecodeError:
            continue  # a bad payload plays as bytes, like any other
    return out


def _sequences(st: Stream, data: bytes, file_seq: np.ndarray, offset: np.ndarray,
               length: np.ndarray) -> np.ndarray:
    """The attachment's sequence numbers: the payload's own ``seq`` where its low 32 bits
    are the file's (MCAP keeps 32), else the file's."""
    out = file_seq.astype(np.uint64)
    media, name = schemas.parse_encoding(st.encoding)
    cls = schemas.message_type(name) if media == schemas.PROTOBUF_ENCODING else None
    if cls is None or "seq" not in cls.DESCRIPTOR.fields_by_name:
        return out
    parse = cls.FromString
    low = out.tolist()
    for i, (o, n) in enumerate(zip(offset.tolist(), length.tolist(), strict=True)):
        try:
            s = int(parse(data[o: o + n]).seq)  # type: ignore[attr-defined]
        except DecodeError:
            continue
        if s & 0xFFFFFFFF == low[i] and s != low[i]:
            out[i] = s
    return out


def _rewritten_events(rec: Recording, cfg: ReplayConfig, streams: list[Stream],
                      c: dict[str, np.ndarray], chosen: dict[int, Stream],
                      source_of: dict[int, str]) -> dict[int, bytes]:
    """Session events whose text no longer holds for this selection, re-serialised.

    A ``published`` map counts samples per key; for a replay it names the keys as published
    and leaves out what the selection drops (the recorder checks its file against it). With
    ``rig``, every event names that rig. Otherwise an event plays byte for byte.
    """
    scan = rec.scan
    out: dict[int, bytes] = {}
    events = np.flatnonzero(c["kind"] != NOT_AN_EVENT)
    if not len(events):
        return out
    # Per bus key: log times of every message in the file, and of those this replay plays.
    every: dict[str, list[np.ndarray]] = {}
    for cid, key in source_of.items():
        m = scan.messages.get(cid)
        if m is not None:
            every.setdefault(key, []).append(m.log_time)
    all_t = {k: np.sort(np.concatenate(v)) for k, v in every.items()}
    played: dict[str, list[np.ndarray]] = {}
    sources = {st: source_of[cid] for cid, st in chosen.items()}
    for si, st in enumerate(streams):
        played.setdefault(sources[st], []).append(c["log"][c["stream"] == si])
    played_t = {k: np.sort(np.concatenate(v)) for k, v in played.items()}
    for i in events.tolist():
        raw = bytes(rec.scan.data[int(c["off"][i]): int(c["off"][i] + c["len"][i])])
        ev = schemas.SessionEvent.FromString(raw)
        changed = False
        if cfg.rig is not None and ev.rig != cfg.rig:
            ev.rig, changed = cfg.rig, True
        if ev.published:
            t = int(c["log"][i])
            new: dict[str, int] = {}
            for key, n in ev.published.items():
                if key in all_t and key not in played_t:
                    continue  # not selected: not announced
                dropped = _count_upto(all_t.get(key), t) - _count_upto(played_t.get(key), t)
                new[_out_key(key, cfg)] = n - dropped
            if new != dict(ev.published):
                ev.ClearField("published")
                ev.published.update(new)
                changed = True
        if changed:
            out[i] = ev.SerializeToString()
    return out


def _count_upto(times: np.ndarray | None, t: int) -> int:
    return 0 if times is None else int(np.searchsorted(times, t, side="right"))


def _unflatten(meta: dict[str, str]) -> dict[str, object]:
    """A metadata record back into the reply it was made of: the recorder wrote scalars as
    text and anything nested as JSON (:func:`recorder.raw.metadata_json`)."""
    out: dict[str, object] = {}
    for k, v in meta.items():
        try:
            parsed = json.loads(v)
        except ValueError:
            parsed = None
        out[k] = parsed if isinstance(parsed, (dict, list)) else v
    return out


def _queryables(rec: Recording, streams: list[Stream]) -> dict[str, dict[str, object]]:
    """The ``@info`` replies the recorder asks for, from the file's metadata records."""
    meta = {m.name: dict(m.metadata) for m in rec.scan.metadata}
    out: dict[str, dict[str, object]] = {}
    for st in streams:
        parts = st.key.split("/")
        if parts[0] != "pbd" or len(parts) < 3:
            continue
        rig = parts[1]
        record = device_record(meta, rig, parts[2]) if len(parts) == 4 else None
        if record is not None:
            out[f"pbd/{rig}/@info/{parts[2]}"] = _unflatten(dict(record))
        if parts[2] == "session" and len(parts) == 3 and ("session" in meta
                                                          or "sim_ground_truth" in meta):
            reply: dict[str, object] = {"session_id": meta.get("session", {}).get("session_id",
                                                                               "")}
            if "sim_ground_truth" in meta:
                reply["sim_ground_truth"] = _unflatten(meta["sim_ground_truth"])
            out[f"pbd/{rig}/@info/session"] = reply
    return out
