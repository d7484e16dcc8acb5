"""Reading raw pbdlab recordings: every message of an MCAP file decoded into arrays.

One pass with mcap's stream reader, so a file cut short (a killed recorder) is read up to the
cut. Arrays are sorted by host receive time (MCAP ``log_time``); device stamps are kept as
they are, each on its own clock.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, TypeVar

import numpy as np
from google.protobuf.message import DecodeError, Message
from mcap.records import Channel, Footer, McapRecord, Metadata, Schema
from mcap.records import Message as McapMessage
from mcap.stream_reader import StreamReader

from recorder.errors import NotARecordingError
from schemas import ForceTorque, FrameTransform, SessionEvent, SkeletonFrame, TactileFrame

log = logging.getLogger(__name__)

# Streams the view shows, by the key after ``pbd/<rig>/``; ``mocap/<body>`` is matched apart.
_STREAMS: dict[str, type[Message]] = {
    "ft/wrench": ForceTorque,
    "tactile/glove": TactileFrame,
    "kinect/skeleton": SkeletonFrame,
    "session": SessionEvent,
}
_MOCAP_PREFIX = "mocap/"

M = TypeVar("M", bound=Message)


class RecordingReadError(NotARecordingError, ValueError):
    """A recording that cannot be viewed; the message names the file and says why."""


@dataclass(frozen=True, eq=False)
class Wrench:
    """Force-torque samples, sorted by receive time.

    Attributes
    ----------
    receive_ns : (n,) int64, host receive time (MCAP ``log_time``), unix ns.
    stamp_ns : (n,) int64, device clock, ns.
    seq : (n,) uint64, per-stream sequence number.
    force_n : (n, 3) float64, force x/y/z in the sensor frame, N.
    torque_nm : (n, 3) float64, torque x/y/z in the sensor frame, N·m.
    """

    topic: str
    receive_ns: np.ndarray
    stamp_ns: np.ndarray
    seq: np.ndarray
    force_n: np.ndarray
    torque_nm: np.ndarray


@dataclass(frozen=True, eq=False)
class Poses:
    """Poses of one mocap body in its parent frame, sorted by receive time.

    Attributes
    ----------
    receive_ns : (n,) int64, host receive time, unix ns.
    stamp_ns : (n,) int64, device clock, ns.
    translation_m : (n, 3) float64, m.
    rotation_xyzw : (n, 4) float64, unit quaternion, x y z w.
    """

    topic: str
    parent_frame: str
    child_frame: str
    receive_ns: np.ndarray
    stamp_ns: np.ndarray
    translation_m: np.ndarray
    rotation_xyzw: np.ndarray


@dataclass(frozen=True, eq=False)
class Tactile:
    """Tactile frames, sorted by receive time.

    Attributes
    ----------
    patch_names : (p,) names from the channel metadata.
    patch_area_mm2 : (p,) float64 patch areas, mm², or None when the channel does not say.
    receive_ns, stamp_ns, seq : (n,) as in :class:`Wrench`.
    pressure_kpa : (n, p) float32, kPa.
    """

    topic: str
    patch_names: tuple[str, ...]
    patch_area_mm2: np.ndarray | None
    receive_ns: np.ndarray
    stamp_ns: np.ndarray
    seq: np.ndarray
    pressure_kpa: np.ndarray

    def total_force_n(self) -> np.ndarray | None:
        """(n,) Σ pressure × area over all patches, N (kPa·mm² = 1e-3 N); None without areas."""
        if self.patch_area_mm2 is None:
            return None
        return self.pressure_kpa.astype(np.float64) @ self.patch_area_mm2 * 1e-3


@dataclass(frozen=True, eq=False)
class Skeleton:
    """Skeleton frames in the depth camera's frame, sorted by receive time.

    Attributes
    ----------
    joint_names : (j,) names from the channel metadata.
    receive_ns, stamp_ns, seq : (n,) as in :class:`Wrench`.
    body_id : (n,) uint32.
    position_m : (n, j, 3) float64, camera frame (y up, z away from the camera), m.
    state : (n, j) int8, ``SkeletonFrame.TrackingState`` (0 not tracked, 1 inferred, 2 tracked).
    """

    topic: str
    joint_names: tuple[str, ...]
    receive_ns: np.ndarray
    stamp_ns: np.ndarray
    seq: np.ndarray
    body_id: np.ndarray
    position_m: np.ndarray
    state: np.ndarray


@dataclass(frozen=True, eq=False)
class Events:
    """Session events, sorted by receive time: (n,) receive_ns, kind names and one-line texts."""

    topic: str
    receive_ns: np.ndarray
    kind: tuple[str, ...]
    text: tuple[str, ...]


@dataclass(frozen=True, eq=False)
class RecordingArrays:
    """One rig's streams of a raw recording, decoded into arrays.

    Attributes
    ----------
    start_ns : host receive time of the file's first message, unix ns: zero of the timeline.
    poses : mocap bodies by name (``cap``, ``hand``).
    metadata : MCAP metadata records by name (``session``, ``device/ft``, ...).
    messages : decoded messages per topic that the view shows.
    skipped : messages per topic that it leaves out (quarantine, other rigs, streams it does
        not show, payloads that do not decode).
    truncated : the file ended before its footer; what was readable was kept.
    """

    path: Path
    rig: str
    start_ns: int
    wrench: Wrench | None
    poses: dict[str, Poses]
    tactile: Tactile | None
    skeleton: Skeleton | None
    events: Events | None
    metadata: dict[str, dict[str, str]]
    messages: dict[str, int]
    skipped: dict[str, int]
    truncated: bool

    @property
    def duration_s(self) -> float:
        """Receive time from the first to the last shown message, s."""
        ends = [int(a.receive_ns[-1]) for a in self._streams() if len(a.receive_ns)]
        return (max(ends) - self.start_ns) / 1e9 if ends else 0.0

    def _streams(self) -> list[Wrench | Poses | Tactile | Skeleton | Events]:
        found = [self.wrench, self.tactile, self.skeleton, self.events, *self.poses.values()]
        return [s for s in found if s is not None]





# --- reading ---------------------------------------------------------------------------------


@dataclass
class _Channel:
    """Raw messages of one channel, gathered while scanning the file."""

    record: Channel
    schema: Schema | None
    log_time: list[int] = field(default_factory=list)
    data: list[bytes] = field(default_factory=list)


def read_recording(path: str | os.PathLike[str], *, rig: str | None = None) -> RecordingArrays:
    """Decode every message of a raw pbdlab MCAP recording into arrays.

    The file is read front to back, so a recording whose writer died (no summary, a torn last
    chunk) yields everything before the tear, with ``truncated`` set.

    Parameters
    ----------
    path : the ``.mcap`` file.
    rig : which rig's ``pbd/<rig>/...`` channels to read; by default the ``session`` metadata's
        rig, else the only rig in the file.

    Raises
    ------
    ViewError
        The file is missing, is not MCAP, or holds no pbdlab channel to show.
    """
    path = Path(path)
    channels, metadata, start_ns, truncated = _scan(path)
    rig = _choose_rig(path, channels, metadata, rig)
    if start_ns is None:
        raise RecordingReadError(f"{path}: holds no messages")
    arrays: dict[str, Any] = {"wrench": None, "tactile": None, "skeleton": None, "events": None}
    poses: dict[str, Poses] = {}
    messages: dict[str, int] = {}
    skipped: dict[str, int] = {}
    for ch in sorted(channels, key=lambda c: c.record.topic):
        topic = ch.record.topic
        if not ch.data:
            continue
        decoded = _decode(ch, rig)
        if decoded is None:
            skipped[topic] = skipped.get(topic, 0) + len(ch.data)
            continue
        stream, n_bad = decoded
        if n_bad:
            log.warning("%s: %d messages on %s do not decode; skipped", path, n_bad, topic)
            skipped[topic] = skipped.get(topic, 0) + n_bad
        if not len(stream.receive_ns):
            continue
        messages[topic] = len(stream.receive_ns)
        if isinstance(stream, Poses):
            poses[topic.removeprefix(f"pbd/{rig}/{_MOCAP_PREFIX}")] = stream
        else:
            slot = {Wrench: "wrench", Tactile: "tactile", Skeleton: "skeleton", Events: "events"}
            arrays[slot[type(stream)]] = stream
    if not messages:
        raise RecordingReadError(f"{path}: no decodable pbdlab messages for rig {rig!r}")
    return RecordingArrays(
        path=path,
        rig=rig,
        start_ns=start_ns,
        poses=poses,
        metadata=metadata,
        messages=messages,
        skipped=skipped,
        truncated=truncated,
        **arrays,
    )


def _scan(path: Path) -> tuple[list[_Channel], dict[str, dict[str, str]], int | None, bool]:
    """Gather each channel's raw messages and the metadata records in one pass.

    Returns the channels, metadata by name, the first receive time (unix ns, None without
    messages) and whether the file ended before its footer.
    """
    if not path.is_file():
        raise RecordingReadError(f"{path}: no such file")
    schemas: dict[int, Schema] = {}
    channels: dict[int, _Channel] = {}
    # A topic re-registered with the same encoding and schema (a restarted writer) is one
    # stream; the recorder gives a key another channel for each encoding it arrives in.
    streams: dict[tuple[str, str, str], _Channel] = {}
    metadata: dict[str, dict[str, str]] = {}
    start_ns: int | None = None
    complete = False
    with path.open("rb") as f:
        for record in _records(path, f):
            if isinstance(record, McapMessage):
                ch = channels.get(record.channel_id)
                if ch is None:
                    continue  # a message before its channel: only a corrupt file does this
                ch.log_time.append(record.log_time)
                ch.data.append(record.data)
                if start_ns is None or record.log_time < start_ns:
                    start_ns = record.log_time
            elif isinstance(record, Channel):
                if record.id not in channels:
                    schema = schemas.get(record.schema_id)
                    key = (record.topic, record.message_encoding, schema.name if schema else "")
                    if key not in streams:
                        streams[key] = _Channel(record, schema)
                    channels[record.id] = streams[key]
            elif isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Metadata):
                metadata[record.name] = dict(record.metadata)
            elif isinstance(record, Footer):
                complete = True
    return list(streams.values()), metadata, start_ns, not complete


def _records(path: Path, f: IO[bytes]) -> Iterator[McapRecord]:
    """MCAP records front to back; a torn tail ends the iteration with a warning."""
    records = StreamReader(f).records
    first = True
    while True:
        try:
            record = next(records)
        except StopIteration:
            return
        # A truncated file fails in many ways (short reads, bad lengths, torn zstd frames);
        # whatever came before the tear is still good.
        except Exception as exc:
            if first:
                raise RecordingReadError(
                    f"{path}: not an MCAP file ({type(exc).__name__})") from exc
            log.warning("%s: unreadable near byte %d (%s); keeping what came before",
                        path, f.tell(), type(exc).__name__)
            return
        first = False
        yield record


def _choose_rig(
    path: Path, channels: list[_Channel], metadata: dict[str, dict[str, str]], rig: str | None
) -> str:
    rigs = sorted({r for ch in channels if (r := _rig_of(ch.record.topic)) is not None})
    if not rigs:
        raise RecordingReadError(f"{path}: holds no pbdlab channels (pbd/<rig>/...)")
    if rig is None:
        rig = metadata.get("session", {}).get("rig")
        if rig not in rigs:
            if len(rigs) > 1:
                raise RecordingReadError(
                    f"{path}: holds several rigs ({', '.join(rigs)}); choose one")
            rig = rigs[0]
    elif rig not in rigs:
        raise RecordingReadError(f"{path}: no channels for rig {rig!r} (found {', '.join(rigs)})")
    return rig


def _rig_of(topic: str) -> str | None:
    parts = topic.split("/", 2)
    return parts[1] if len(parts) == 3 and parts[0] == "pbd" and parts[1] else None


def _decode(
    ch: _Channel, rig: str
) -> tuple[Wrench | Poses | Tactile | Skeleton | Events, int] | None:
    """Decode a channel the view shows; None for one it skips."""
    topic, schema = ch.record.topic, ch.schema
    prefix = f"pbd/{rig}/"
    if not topic.startswith(prefix) or schema is None:
        return None
    if ch.record.message_encoding != "protobuf" or schema.encoding != "protobuf":
        return None
    key = topic.removeprefix(prefix)
    if key.startswith(_MOCAP_PREFIX) and len(key) > len(_MOCAP_PREFIX):
        cls: type[Message] | None = FrameTransform
    else:
        cls = _STREAMS.get(key)
    if cls is None or schema.name != cls.DESCRIPTOR.full_name:
        return None
    receive_ns = np.asarray(ch.log_time, dtype=np.int64)
    order = np.argsort(receive_ns, kind="stable")
    msgs, ok = _parse(cls, [ch.data[i] for i in order])
    receive_ns = receive_ns[order][ok]
    n_bad = int(len(ok) - ok.sum())
    meta = ch.record.metadata
    if cls is ForceTorque:
        return _wrench(topic, receive_ns, msgs), n_bad
    if cls is FrameTransform:
        return _poses(topic, receive_ns, msgs), n_bad
    if cls is TactileFrame:
        return _tactile(topic, receive_ns, msgs, meta, n_bad)
    if cls is SkeletonFrame:
        return _skeleton(topic, receive_ns, msgs, meta), n_bad
    return _events(topic, receive_ns, msgs), n_bad


def _parse(cls: type[M], payloads: list[bytes]) -> tuple[list[M], np.ndarray]:
    """Parse each payload; the mask marks those that decoded."""
    parse = cls.FromString
    msgs: list[M] = []
    ok = np.ones(len(payloads), dtype=bool)
    for i, data in enumerate(payloads):
        try:
            msgs.append(parse(data))
        except DecodeError:
            ok[i] = False
    return msgs, ok


def _wrench(topic: str, receive_ns: np.ndarray, msgs: list[ForceTorque]) -> Wrench:
    n = len(msgs)
    values = np.array(
        [(m.force_x, m.force_y, m.force_z, m.torque_x, m.torque_y, m.torque_z) for m in msgs],
        dtype=np.float64,
    ).reshape(n, 6)
    return Wrench(
        topic=topic,
        receive_ns=receive_ns,
        stamp_ns=np.fromiter((m.stamp_ns for m in msgs), np.int64, n),
        seq=np.fromiter((m.seq for m in msgs), np.uint64, n),
        force_n=values[:, :3],
        torque_nm=values[:, 3:],
    )


def _poses(topic: str, receive_ns: np.ndarray, msgs: list[FrameTransform]) -> Poses:
    n = len(msgs)
    translation = [m.translation for m in msgs]
    rotation = [m.rotation for m in msgs]
    t_m = np.array([(t.x, t.y, t.z) for t in translation], dtype=np.float64).reshape(n, 3)
    q = np.array([(r.x, r.y, r.z, r.w) for r in rotation], dtype=np.float64).reshape(n, 4)
    stamps = np.fromiter(
        (m.timestamp.seconds * 1_000_000_000 + m.timestamp.nanos for m in msgs), np.int64, n
    )
    first = msgs[0] if msgs else FrameTransform()
    return Poses(
        topic=topic,
        parent_frame=first.parent_frame_id,
        child_frame=first.child_frame_id or topic.rsplit("/", 1)[-1],
        receive_ns=receive_ns,
        stamp_ns=stamps,
        translation_m=t_m,
        rotation_xyzw=q,
    )


def _tactile(
    topic: str,
    receive_ns: np.ndarray,
    msgs: list[TactileFrame],
    meta: dict[str, str],
    n_bad: int,
) -> tuple[Tactile, int]:
    names = tuple(str(x) for x in _json_list(meta.get("patch_names")))
    areas = _json_list(meta.get("patch_area_mm2"))
    lengths = np.fromiter((len(m.pressure_kpa) for m in msgs), np.int64, len(msgs))
    n_patches = len(names) or (int(np.bincount(lengths).argmax()) if len(lengths) else 0)
    # A frame with another patch count cannot be matched to the names and areas.
    keep = lengths == n_patches
    if not keep.all():
        log.warning("%s: %d frames without %d patches; skipped", topic, (~keep).sum(), n_patches)
    kept = [m for m, k in zip(msgs, keep, strict=True) if k]
    pressure = np.array([m.pressure_kpa for m in kept], dtype=np.float32).reshape(
        len(kept), n_patches
    )
    area = np.asarray(areas, dtype=np.float64) if len(areas) == n_patches else None
    if area is None:
        log.warning("%s: no patch_area_mm2 for %d patches; no tactile sum", topic, n_patches)
    tactile = Tactile(
        topic=topic,
        patch_names=names or tuple(f"patch_{i}" for i in range(n_patches)),
        patch_area_mm2=area,
        receive_ns=receive_ns[keep],
        stamp_ns=np.fromiter((m.stamp_ns for m in kept), np.int64, len(kept)),
        seq=np.fromiter((m.seq for m in kept), np.uint64, len(kept)),
        pressure_kpa=pressure,
    )
    return tactile, n_bad + int((~keep).sum())


def _skeleton(
    topic: str, receive_ns: np.ndarray, msgs: list[SkeletonFrame], meta: dict[str, str]
) -> Skeleton:
    names = tuple(str(x) for x in _json_list(meta.get("joint_names")))
    n = len(msgs)
    n_joints = max([len(names), *(len(m.joints) for m in msgs)])
    position = np.full((n, n_joints, 3), np.nan)
    state = np.zeros((n, n_joints), dtype=np.int8)
    for i, m in enumerate(msgs):
        joints = m.joints
        if joints:
            values = np.array([(j.x, j.y, j.z, j.state) for j in joints], dtype=np.float64)
            position[i, : len(joints)] = values[:, :3]
            state[i, : len(joints)] = values[:, 3]
    names = names + tuple(f"joint_{i}" for i in range(len(names), n_joints))
    return Skeleton(
        topic=topic,
        joint_names=names,
        receive_ns=receive_ns,
        stamp_ns=np.fromiter((m.stamp_ns for m in msgs), np.int64, n),
        seq=np.fromiter((m.seq for m in msgs), np.uint64, n),
        body_id=np.fromiter((m.body_id for m in msgs), np.uint32, n),
        position_m=position,
        state=state,
    )


def _events(topic: str, receive_ns: np.ndarray, msgs: list[SessionEvent]) -> Events:
    kind_name = SessionEvent.Kind.Name
    kinds = tuple(kind_name(m.kind) if m.kind in SessionEvent.Kind.values() else str(m.kind)
                  for m in msgs)
    texts = tuple(_event_text(k, m) for k, m in zip(kinds, msgs, strict=True))
    return Events(topic=topic, receive_ns=receive_ns, kind=kinds, text=texts)


def _event_text(kind: str, m: SessionEvent) -> str:
    parts = [kind, m.session_id or m.setup]
    if m.device:
        parts.append(f"device={m.device}")
    if m.published:
        parts.append(f"published={sum(m.published.values())}")
    if m.note:
        parts.append(m.note)
    return " ".join(p for p in parts if p)


def _json_list(text: str | None) -> list[Any]:
    if not text:
        return []
    try:
        value = json.loads(text)
    except json.JSONDecodeError:
        return []
    return value if isinstance(value, list) else []
