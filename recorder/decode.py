"""Decoding one stream's payloads into arrays: numpy straight from the protobuf bytes
(:mod:`recorder.pbwire`) for the usual layout, protobuf's ``FromString`` for the rest.

Payloads are addressed as (offset, length) into one buffer; rows come in receive order.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np
from google.protobuf.message import DecodeError, Message
from numpy.lib.stride_tricks import sliding_window_view

from recorder import pbwire
from recorder.arrays import Events, Poses, Skeleton, Tactile, Wrench
from recorder.mcap_scan import PADDING
from schemas import ForceTorque, FrameTransform, SessionEvent, SkeletonFrame, TactileFrame

__all__ = ["Payloads", "decode_payloads"]

log = logging.getLogger(__name__)

M = TypeVar("M", bound=Message)


def decode_payloads(
    cls: type[Message], topic: str, receive_ns: np.ndarray, p: Payloads, meta: dict[str, str]
) -> tuple[Wrench | Poses | Tactile | Skeleton | Events, int]:
    """The stream of message type ``cls`` (one of the schemas the reader shows), and how many
    payloads did not decode. ``meta`` is the channel metadata (patch and joint names)."""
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

_INT64_MIN, _INT64_MAX = -(2**63), 2**63 - 1
_BLOCK = 1 << 14  # rows per block: keeps the payloads and temporaries in cache
_SIDE_BY_SIDE_MAX = 1 << 26  # bytes


@dataclass(frozen=True, eq=False)
class Payloads:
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


def _fast_then_protobuf(
    p: Payloads, fast: Callable[..., tuple[np.ndarray, ...]], cls: type[M]
) -> tuple[tuple[np.ndarray, ...], list[M], np.ndarray]:
    """``fast``'s columns over every block (``ok`` first), and the rows it could not decode
    parsed by protobuf: (columns, messages, the rows among those that parsed)."""
    columns = pbwire.joined([fast(*block) for block in p.blocks()])
    msgs, rows = p.parse(cls, np.flatnonzero(~columns[0]))
    return columns, msgs, rows


def _wrench(topic: str, receive_ns: np.ndarray, p: Payloads) -> tuple[Wrench, int]:
    (ok, stamp, seq, values), msgs, rows = _fast_then_protobuf(p, pbwire.wrench_fast, ForceTorque)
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


def _poses(topic: str, receive_ns: np.ndarray, p: Payloads) -> tuple[Poses, int]:
    (ok, stamp, translation, rotation), msgs, rows = _fast_then_protobuf(
        p, pbwire.poses_fast, FrameTransform)
    if len(rows):
        # A stamp beyond int64 ns (a damaged seconds field) is no stamp: the row does not
        # decode, as the fast path leaves such rows to this one.
        stamps = [m.timestamp.seconds * 1_000_000_000 + m.timestamp.nanos for m in msgs]
        fits = [_INT64_MIN <= v <= _INT64_MAX for v in stamps]
        if not all(fits):
            msgs = [m for m, f in zip(msgs, fits, strict=True) if f]
            stamps = [v for v, f in zip(stamps, fits, strict=True) if f]
            rows = rows[np.asarray(fits, dtype=bool)]
        n = len(msgs)
        stamp[rows] = np.fromiter(stamps, np.int64, n)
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
    topic: str, receive_ns: np.ndarray, p: Payloads, meta: dict[str, str]
) -> tuple[Tactile, int]:
    names = tuple(str(x) for x in _json_list(meta.get("patch_names")))
    areas = _json_list(meta.get("patch_area_mm2"))
    (ok, stamp, seq, lengths, at), msgs, rows = _fast_then_protobuf(
        p, pbwire.tactile_fast, TactileFrame)
    at += p.off
    fast_ok = ok.copy()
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
    topic: str, receive_ns: np.ndarray, p: Payloads, meta: dict[str, str]
) -> tuple[Skeleton, int]:
    names = tuple(str(x) for x in _json_list(meta.get("joint_names")))
    ok, stamp, seq, body_id, count, joints = pbwire.skeleton_fast(*next(p.blocks(len(p))))
    msgs, rows = p.parse(SkeletonFrame, np.flatnonzero(~ok))
    n_joints = max([len(names), *count[ok].tolist(), *(len(m.joints) for m in msgs)])
    position = np.full((len(ok), n_joints, 3), np.nan)
    state = np.zeros((len(ok), n_joints), dtype=np.int8)
    # Joints past n_joints belong only to rows that did not decode (count[ok] bounds it).
    for j, (at, xyz, st) in enumerate(joints[:n_joints]):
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
