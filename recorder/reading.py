"""Reading raw pbdlab recordings: every message of an MCAP file decoded into arrays.

One front-to-back pass (:mod:`recorder.mcap_scan`), so a file cut short (a killed recorder) is
read up to the cut. The four sensor streams are decoded with numpy straight from the payload
bytes, with protobuf for any payload that does not have the usual layout; session events go
through protobuf. Arrays are sorted by host receive time (MCAP ``log_time``); device stamps
are kept as they are, each on its own clock.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
from google.protobuf.message import DecodeError, Message
from numpy.lib.stride_tricks import sliding_window_view

from recorder import pbwire
from recorder.errors import NotARecordingError
from recorder.mcap_scan import (
    PADDING,
    Channel,
    McapScan,
    McapScanError,
    UnsupportedCompression,
    scan_mcap,
)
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


@dataclass(frozen=True, eq=False)
class _Stream:
    """Every message of one stream, in file order: one or more channels of a topic that share
    an encoding and a schema name (a restarted writer registers its topics again)."""

    channel: Channel
    log_time: np.ndarray
    offset: np.ndarray
    length: np.ndarray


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
    scan = _scan(path)
    streams = _streams(scan)
    metadata = {m.name: dict(m.metadata) for m in scan.metadata}
    rig = _choose_rig(path, streams, metadata, rig)
    starts = [int(s.log_time.min()) for s in streams if len(s.log_time)]
    if not starts:
        raise RecordingReadError(f"{path}: holds no messages")
    arrays: dict[str, Any] = {"wrench": None, "tactile": None, "skeleton": None, "events": None}
    poses: dict[str, Poses] = {}
    messages: dict[str, int] = {}
    skipped: dict[str, int] = {}
    u8 = np.frombuffer(scan.data, dtype=np.uint8)
    for st in sorted(streams, key=lambda s: s.channel.topic):
        topic = st.channel.topic
        if not len(st.log_time):
            continue
        decoded = _decode(st, rig, scan.data, u8)
        if decoded is None:
            skipped[topic] = skipped.get(topic, 0) + len(st.log_time)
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
        start_ns=min(starts),
        poses=poses,
        metadata=metadata,
        messages=messages,
        skipped=skipped,
        truncated=not scan.complete,
        **arrays,
    )


def _scan(path: Path) -> McapScan:
    """Every record of the file; a torn tail is logged and left out."""
    if not path.is_file():
        raise RecordingReadError(f"{path}: no such file")
    try:
        scan = scan_mcap(path.read_bytes())
    except UnsupportedCompression as exc:
        raise RecordingReadError(f"{path}: {exc}") from exc
    except McapScanError as exc:
        raise RecordingReadError(f"{path}: not an MCAP file ({exc})") from exc
    if scan.tear is not None:
        log.warning("%s: unreadable near byte %d (%s); keeping what came before",
                    path, scan.tear.offset, scan.tear.reason)
    return scan


def _streams(scan: McapScan) -> list[_Stream]:
    """Channels grouped by (topic, encoding, schema name), in order of first registration."""
    groups: dict[tuple[str, str, str], list[Channel]] = {}
    for ch in scan.channels.values():
        key = (ch.topic, ch.message_encoding, ch.schema.name if ch.schema else "")
        groups.setdefault(key, []).append(ch)
    streams = []
    for channels in groups.values():
        parts = [scan.messages[ch.id] for ch in channels]
        if len(parts) == 1:
            m = parts[0]
            streams.append(_Stream(channels[0], m.log_time, m.offset, m.length))
            continue
        order = np.argsort(np.concatenate([m.index for m in parts]))
        columns = ([getattr(m, name) for m in parts] for name in ("log_time", "offset", "length"))
        log_time, offset, length = (np.concatenate(c)[order] for c in columns)
        streams.append(_Stream(channels[0], log_time, offset, length))
    return streams


def _choose_rig(
    path: Path, streams: list[_Stream], metadata: dict[str, dict[str, str]], rig: str | None
) -> str:
    rigs = sorted({r for st in streams if (r := _rig_of(st.channel.topic)) is not None})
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
    st: _Stream, rig: str, data: bytes, u8: np.ndarray
) -> tuple[Wrench | Poses | Tactile | Skeleton | Events, int] | None:
    """Decode a stream the view shows; None for one it skips."""
    topic, schema = st.channel.topic, st.channel.schema
    prefix = f"pbd/{rig}/"
    if not topic.startswith(prefix) or schema is None:
        return None
    if st.channel.message_encoding != "protobuf" or schema.encoding != "protobuf":
        return None
    key = topic.removeprefix(prefix)
    if key.startswith(_MOCAP_PREFIX) and len(key) > len(_MOCAP_PREFIX):
        cls: type[Message] | None = FrameTransform
    else:
        cls = _STREAMS.get(key)
    if cls is None or schema.name != cls.DESCRIPTOR.full_name:
        return None
    order = np.argsort(st.log_time, kind="stable")
    receive_ns = st.log_time[order]
    p = _Payloads(data, u8, st.offset[order], st.length[order])
    meta = st.channel.metadata
    if cls is ForceTorque:
        return _wrench(topic, receive_ns, p)
    if cls is FrameTransform:
        return _poses(topic, receive_ns, p)
    if cls is TactileFrame:
        return _tactile(topic, receive_ns, p, meta)
    if cls is SkeletonFrame:
        return _skeleton(topic, receive_ns, p, meta)
    msgs, ok = p.parse(cls, np.arange(len(p)))
    return _events(topic, receive_ns[ok], msgs), len(p) - len(ok)


_BLOCK = 1 << 14  # rows per block: keeps the payloads and temporaries in cache
_SIDE_BY_SIDE_MAX = 1 << 26  # bytes


@dataclass(frozen=True, eq=False)
class _Payloads:
    """One stream's payloads in receive order: row i is ``data[off[i]:off[i] + ln[i]]``."""

    data: bytes
    u8: np.ndarray
    off: np.ndarray
    ln: np.ndarray

    def __len__(self) -> int:
        return len(self.off)

    def parse(self, cls: type[M], rows: np.ndarray) -> tuple[list[M], np.ndarray]:
        """Decode ``rows`` with protobuf; the messages and the rows that decoded."""
        data, parse = self.data, cls.FromString
        msgs: list[M] = []
        ok = np.ones(len(rows), dtype=bool)
        for i, (o, n) in enumerate(zip(self.off[rows].tolist(), self.ln[rows].tolist(),
                                       strict=True)):
            try:
                msgs.append(parse(data[o : o + n]))
            except DecodeError:
                ok[i] = False
        return msgs, rows[ok]

    def blocks(self, size: int = _BLOCK) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """The payloads ``size`` rows at a time, each block as from :func:`_side_by_side`."""
        for i in range(0, len(self.off), size):
            yield _side_by_side(self.u8, self.off[i : i + size], self.ln[i : i + size])


def _side_by_side(u8: np.ndarray, off: np.ndarray, ln: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(buffer, start, end): the payloads copied into rows as wide as the longest, so that the
    fast decoders' many passes find them in cache instead of all over the file's buffer. The
    file's buffer itself when the copy would be large, or would read past its end."""
    width = int(ln.max()) if len(ln) else 0
    if not width or len(ln) * width > _SIDE_BY_SIDE_MAX or int(off.max()) + width > len(u8):
        return u8, off, off + ln
    rows = sliding_window_view(u8, width)[off]
    buf = np.concatenate([rows.reshape(-1), np.zeros(PADDING, dtype=np.uint8)])
    start = np.arange(len(off), dtype=np.int64) * width
    return buf, start, start + ln


def _wrench(topic: str, receive_ns: np.ndarray, p: _Payloads) -> tuple[Wrench, int]:
    parts = [pbwire.wrench_fast(*block) for block in p.blocks()]
    ok, stamp, seq, values = pbwire.joined(parts)
    msgs, rows = p.parse(ForceTorque, np.flatnonzero(~ok))
    if len(rows):
        n = len(msgs)
        stamp[rows] = np.fromiter((m.stamp_ns for m in msgs), np.int64, n)
        seq[rows] = np.fromiter((m.seq for m in msgs), np.uint64, n)
        values[rows] = np.array([(m.force_x, m.force_y, m.force_z, m.torque_x, m.torque_y,
                                  m.torque_z) for m in msgs], dtype=np.float64).reshape(n, 6)
        ok[rows] = True
    receive_ns, stamp, seq, values = _kept(ok, receive_ns, stamp, seq, values)
    wrench = Wrench(topic=topic, receive_ns=receive_ns, stamp_ns=stamp, seq=seq,
                    force_n=values[:, :3], torque_nm=values[:, 3:])
    return wrench, int(len(ok) - ok.sum())


def _poses(topic: str, receive_ns: np.ndarray, p: _Payloads) -> tuple[Poses, int]:
    parts = [pbwire.poses_fast(*block) for block in p.blocks()]
    ok, stamp, translation, rotation = pbwire.joined(parts)
    msgs, rows = p.parse(FrameTransform, np.flatnonzero(~ok))
    if len(rows):
        n = len(msgs)
        stamp[rows] = np.fromiter(
            (m.timestamp.seconds * 1_000_000_000 + m.timestamp.nanos for m in msgs), np.int64, n)
        t = [m.translation for m in msgs]
        q = [m.rotation for m in msgs]
        translation[rows] = np.array([(v.x, v.y, v.z) for v in t], dtype=np.float64).reshape(n, 3)
        rotation[rows] = np.array([(v.x, v.y, v.z, v.w) for v in q], dtype=np.float64).reshape(
            n, 4)
        ok[rows] = True
    decoded = np.flatnonzero(ok)
    first = p.parse(FrameTransform, decoded[:1])[0][0] if len(decoded) else FrameTransform()
    receive_ns, stamp, translation, rotation = _kept(ok, receive_ns, stamp, translation, rotation)
    poses = Poses(
        topic=topic,
        parent_frame=first.parent_frame_id,
        child_frame=first.child_frame_id or topic.rsplit("/", 1)[-1],
        receive_ns=receive_ns,
        stamp_ns=stamp,
        translation_m=translation,
        rotation_xyzw=rotation,
    )
    return poses, int(len(ok) - ok.sum())


def _tactile(
    topic: str, receive_ns: np.ndarray, p: _Payloads, meta: dict[str, str]
) -> tuple[Tactile, int]:
    names = tuple(str(x) for x in _json_list(meta.get("patch_names")))
    areas = _json_list(meta.get("patch_area_mm2"))
    parts = [pbwire.tactile_fast(*block) for block in p.blocks()]
    ok, stamp, seq, lengths, at = pbwire.joined(parts)
    at += p.off
    fast_ok = ok.copy()
    msgs, rows = p.parse(TactileFrame, np.flatnonzero(~ok))
    n = len(msgs)
    stamp[rows] = np.fromiter((m.stamp_ns for m in msgs), np.int64, n)
    seq[rows] = np.fromiter((m.seq for m in msgs), np.uint64, n)
    lengths[rows] = np.fromiter((len(m.pressure_kpa) for m in msgs), np.int64, n)
    ok[rows] = True
    n_bad = int(len(ok) - ok.sum())
    n_patches = len(names) or (int(np.bincount(lengths[ok]).argmax()) if ok.any() else 0)
    # A frame with another patch count cannot be matched to the names and areas.
    keep = ok & (lengths == n_patches)
    if (ok & ~keep).any():
        log.warning("%s: %d frames without %d patches; skipped", topic, (ok & ~keep).sum(),
                    n_patches)
    pressure = np.empty((len(ok), n_patches), dtype=np.float32)
    fast = np.flatnonzero(fast_ok & keep)
    if len(fast) and n_patches:
        pressure[fast] = pbwire.floats(p.u8, at[fast], n_patches)
    for i, m in zip(rows.tolist(), msgs, strict=True):
        if keep[i]:
            pressure[i] = m.pressure_kpa
    area = np.asarray(areas, dtype=np.float64) if len(areas) == n_patches else None
    if area is None:
        log.warning("%s: no patch_area_mm2 for %d patches; no tactile sum", topic, n_patches)
    receive_ns, stamp, seq, pressure = _kept(keep, receive_ns, stamp, seq, pressure)
    tactile = Tactile(
        topic=topic,
        patch_names=names or tuple(f"patch_{i}" for i in range(n_patches)),
        patch_area_mm2=area,
        receive_ns=receive_ns,
        stamp_ns=stamp,
        seq=seq,
        pressure_kpa=pressure,
    )
    return tactile, n_bad + int((ok & ~keep).sum())


def _kept(ok: np.ndarray, *columns: np.ndarray) -> tuple[np.ndarray, ...]:
    """The rows of each column where ``ok``; the columns themselves when all are."""
    return columns if ok.all() else tuple(c[ok] for c in columns)


def _skeleton(
    topic: str, receive_ns: np.ndarray, p: _Payloads, meta: dict[str, str]
) -> tuple[Skeleton, int]:
    names = tuple(str(x) for x in _json_list(meta.get("joint_names")))
    ok, stamp, seq, body_id, count, joints = pbwire.skeleton_fast(*next(p.blocks(len(p))))
    msgs, rows = p.parse(SkeletonFrame, np.flatnonzero(~ok))
    n_joints = max([len(names), *count[ok].tolist(), *(len(m.joints) for m in msgs)])
    position = np.full((len(ok), n_joints, 3), np.nan)
    state = np.zeros((len(ok), n_joints), dtype=np.int8)
    for j, (at, xyz, st) in enumerate(joints):
        fast = ok[at]
        position[at[fast], j] = xyz[fast]
        state[at[fast], j] = st[fast]
    for i, m in zip(rows.tolist(), msgs, strict=True):
        stamp[i], seq[i], body_id[i] = m.stamp_ns, m.seq, m.body_id
        if m.joints:
            values = np.array([(j.x, j.y, j.z, j.state) for j in m.joints], dtype=np.float64)
            position[i, : len(values)] = values[:, :3]
            state[i, : len(values)] = values[:, 3]
    ok[rows] = True
    names = names + tuple(f"joint_{i}" for i in range(len(names), n_joints))
    receive_ns, stamp, seq, body_id, position, state = _kept(
        ok, receive_ns, stamp, seq, body_id, position, state)
    skeleton = Skeleton(
        topic=topic,
        joint_names=names,
        receive_ns=receive_ns,
        stamp_ns=stamp,
        seq=seq,
        body_id=body_id,
        position_m=position,
        state=state,
    )
    return skeleton, int(len(ok) - ok.sum())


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
