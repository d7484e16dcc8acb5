"""Protobuf wire format, vectorised: decode blocks of sensor payloads with numpy.

Each fast decoder reads a block of payloads given as (start, end) byte offsets into one buffer
and returns, per row, ``ok`` and the field values. A row is ok only when its bytes parse
completely as the one layout the decoder knows (every field present, in field order, as
protobuf serialises it); the values then are exactly what protobuf would decode. Other rows
(proto3 leaves out zero-valued fields, a field may repeat, a payload may be garbage) go to
protobuf's ``FromString`` in :mod:`recorder.decode`. Reads stay inside the buffer: offsets
are clipped, and an offset past a row's end only happens for rows that then fail the check on
where they end. Written by hand for speed (figures in docs/recorder.md).
"""

from __future__ import annotations

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from recorder.mcap_scan import byte_view

__all__ = ["floats", "joined", "poses_fast", "skeleton_fast", "tactile_fast", "wrench_fast"]

_STOP_BITS = np.uint64(0x8080808080808080)
_SECONDS_SAFE = (2**63 - 2**31) // 1_000_000_000  # |s| · 1e9 + nanos < 2**63 below this

# ForceTorque after stamp_ns and seq: force_x..torque_z (fields 3..8), tag byte + 8 bytes each.
_WRENCH_TAIL = 6 * 9
_WRENCH_TAG_AT = 9 * np.arange(6)
_WRENCH_TAGS = np.array([0x19, 0x21, 0x29, 0x31, 0x39, 0x41], dtype=np.uint8)

# FrameTransform after its timestamp and frame ids: translation (4) {x y z}, rotation (5)
# {x y z w}, length-delimited submessages of tagged doubles.
_POSE_TAIL = 2 + 27 + 2 + 36
_POSE_TAG_AT = np.array([0, 1, 2, 11, 20, 29, 30, 31, 40, 49, 58])
_POSE_TAGS = np.array([0x22, 27, 0x09, 0x11, 0x19, 0x2A, 36, 0x09, 0x11, 0x19, 0x21],
                      dtype=np.uint8)

# SkeletonFrame.Joint as field 4: tag, length 29 {x y z, state as one byte} or 27 {x y z}.
_JOINT = 2 + 29
_JOINT_TAG_AT = np.array([0, 2, 11, 20])
_JOINT_TAGS = np.array([0x22, 0x09, 0x11, 0x19], dtype=np.uint8)


def joined(parts: list[tuple[np.ndarray, ...]]) -> tuple[np.ndarray, ...]:
    """Each column of the per-block results, concatenated (there is at least one block)."""
    return tuple(np.concatenate(col) for col in zip(*parts, strict=True))


def _byte(u8: np.ndarray, pos: np.ndarray) -> np.ndarray:
    return u8[np.minimum(pos, len(u8) - 1)]


def _rows(u8: np.ndarray, pos: np.ndarray, size: int) -> np.ndarray:
    """(n, size) uint8: the ``size`` bytes at each offset (clipped into the buffer)."""
    if len(u8) < size:
        return np.zeros((len(pos), size), dtype=np.uint8)
    return sliding_window_view(u8, size)[np.clip(pos, 0, len(u8) - size)]


def _doubles(rows: np.ndarray, at: int, count: int) -> np.ndarray:
    """(n, count) float64: tagged doubles starting at byte ``at`` of each row, 9 bytes apart."""
    if not len(rows):
        return np.zeros((0, count))
    view = np.ndarray((len(rows), count), "<f8", buffer=rows, offset=at,
                      strides=(rows.shape[1], 9))
    return view.astype(np.float64)


def _varint(u8: np.ndarray, pos: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Base-128 varints at ``pos``: (low 64 bits of the value, offset after it, ok = at most
    10 bytes)."""
    pos = np.minimum(pos, len(u8) - 10)
    x = byte_view(u8, "<u8")[pos]
    stops = ~x & _STOP_BITS
    lowest = stops & (~stops + np.uint64(1))  # 0 when all of the first 8 bytes continue
    mask = (lowest << np.uint64(1)) - np.uint64(1)
    value = _seven_bit_groups(x & mask)
    n = np.bitwise_count(mask).astype(np.int64) >> 3
    ok = np.ones(len(pos), dtype=bool)
    long = np.flatnonzero(lowest == 0)
    if len(long):
        b8, b9 = (u8[pos[long] + k].astype(np.uint64) for k in (8, 9))
        ten = b8 >= 0x80
        value[long] |= ((b8 & np.uint64(0x7F)) << np.uint64(56)) | np.where(
            ten, b9 << np.uint64(63), np.uint64(0))
        n[long] += 1 + ten
        ok[long] = ~ten | (b9 < 0x80)  # of a 10th byte only bit 0 counts, as for protobuf
    return value, pos + n, ok


def _seven_bit_groups(x: np.ndarray) -> np.ndarray:
    """The low 7 bits of each of the 8 bytes of ``x``, packed into 56 bits."""
    x = (x & np.uint64(0x007F007F007F007F)) | ((x & np.uint64(0x7F007F007F007F00)) >> 1)
    x = (x & np.uint64(0x00003FFF00003FFF)) | ((x & np.uint64(0x3FFF00003FFF0000)) >> 2)
    return (x & np.uint64(0x000000000FFFFFFF)) | ((x & np.uint64(0x0FFFFFFF00000000)) >> 4)


def _stamp_seq(u8: np.ndarray, start: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``int64 stamp_ns = 1; uint64 seq = 2`` at ``start``: (ok, stamp, seq, offset after)."""
    ok = _byte(u8, start) == 0x08
    stamp, pos, ok_stamp = _varint(u8, start + 1)
    ok &= ok_stamp & (_byte(u8, pos) == 0x10)
    seq, pos, ok_seq = _varint(u8, pos + 1)
    return ok & ok_seq, stamp.view(np.int64), seq, pos


def wrench_fast(u8: np.ndarray, start: np.ndarray, end: np.ndarray
                 ) -> tuple[np.ndarray, ...]:
    ok, stamp, seq, pos = _stamp_seq(u8, start)
    rows = _rows(u8, pos, _WRENCH_TAIL)
    ok &= (pos == end - _WRENCH_TAIL) & (rows[:, _WRENCH_TAG_AT] == _WRENCH_TAGS).all(axis=1)
    return ok, stamp, seq, _doubles(rows, 1, 6)


def poses_fast(u8: np.ndarray, start: np.ndarray, end: np.ndarray
                ) -> tuple[np.ndarray, ...]:
    # timestamp (1) {int64 seconds = 1; int32 nanos = 2}, one length byte
    ts_len = _byte(u8, start + 1).astype(np.int64)
    ok = (_byte(u8, start) == 0x0A) & (ts_len < 0x80) & (_byte(u8, start + 2) == 0x08)
    seconds, pos, ok_s = _varint(u8, start + 3)
    ok &= ok_s & (_byte(u8, pos) == 0x10)
    nanos, pos, ok_n = _varint(u8, pos + 1)
    ok &= ok_n & (nanos < 2**31) & (pos == start + 2 + ts_len)
    # seconds × 1e9 + nanos must fit int64 ns; rows near the edge go to protobuf's path,
    # which checks them exactly.
    ok &= (seconds.view(np.int64) >= -_SECONDS_SAFE) & (seconds.view(np.int64) <= _SECONDS_SAFE)
    tail = end - _POSE_TAIL
    ok &= _same_frame_ids(u8, pos, tail, ok)
    rows = _rows(u8, tail, _POSE_TAIL)
    ok &= (rows[:, _POSE_TAG_AT] == _POSE_TAGS).all(axis=1)
    stamp = seconds.view(np.int64) * 1_000_000_000 + nanos.astype(np.int64)
    return ok, stamp, _doubles(rows, 3, 3), _doubles(rows, 32, 4)


def _same_frame_ids(u8: np.ndarray, start: np.ndarray, end: np.ndarray, ok: np.ndarray
                    ) -> np.ndarray:
    """Rows whose bytes between timestamp and translation equal the first ok row's, when
    those are only parent/child frame ids (fields 2, 3) that protobuf accepts."""
    rows = np.flatnonzero(ok & (end >= start))
    if not len(rows):
        return ok & (end >= start)
    ids = u8[int(start[rows[0]]) : int(end[rows[0]])].tobytes()
    if not _only_frame_ids(ids):
        return np.zeros_like(ok)
    same = ok & (end - start == len(ids))
    # Compare 8 bytes at a time, the last word overlapping the one before.
    words = byte_view(np.frombuffer(ids.ljust(8, b"\0"), np.uint8), "<u8")
    at = np.unique(np.minimum(np.arange(0, len(ids), 8), max(len(ids) - 8, 0)))
    mask = np.uint64(2 ** (8 * min(len(ids), 8)) - 1)
    for k in at.tolist():
        same &= (byte_view(u8, "<u8")[np.minimum(start + k, len(u8) - 8)] & mask) == words[k]
    return same


def _only_frame_ids(data: bytes) -> bool:
    """True when ``data`` is a run of FrameTransform fields 2/3 (strings) and nothing else."""
    pos = 0
    while pos < len(data):
        if data[pos] not in (0x12, 0x1A) or pos + 1 >= len(data) or data[pos + 1] >= 0x80:
            return False
        stop = pos + 2 + data[pos + 1]
        try:
            data[pos + 2 : stop].decode("utf-8")
        except UnicodeDecodeError:
            return False
        pos = stop
    return pos == len(data)


def tactile_fast(u8: np.ndarray, start: np.ndarray, end: np.ndarray
                  ) -> tuple[np.ndarray, ...]:
    """ok, stamp, seq, patch count and where the packed floats start in the payload."""
    ok, stamp, seq, pos = _stamp_seq(u8, start)
    ok &= _byte(u8, pos) == 0x1A  # repeated float pressure_kpa = 3, packed
    size, pos, ok_size = _varint(u8, pos + 1)
    size = size.astype(np.int64)
    ok &= ok_size & (pos + size == end) & (size % 4 == 0)
    return ok, stamp, seq, size // 4, pos - start


def floats(u8: np.ndarray, pos: np.ndarray, n: int) -> np.ndarray:
    """(rows, n) little-endian float32 values starting at ``pos``."""
    return _rows(u8, pos, 4 * n).view("<f4").astype(np.float32, copy=False)


_Joints = list[tuple[np.ndarray, np.ndarray, np.ndarray]]


def skeleton_fast(
    u8: np.ndarray, start: np.ndarray, end: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, _Joints]:
    """ok, stamp, seq, body id, joint count, and per joint index j the rows that have a joint
    j with its (x, y, z) and state."""
    ok, stamp, seq, pos = _stamp_seq(u8, start)
    ok &= _byte(u8, pos) == 0x18  # uint32 body_id = 3
    body, pos, ok_body = _varint(u8, pos + 1)
    ok &= ok_body & (body < 2**32)
    count = np.zeros(len(start), dtype=np.int64)
    joints: _Joints = []
    active = np.flatnonzero(ok & (pos < end))
    while len(active):
        p = pos[active]
        rows = _rows(u8, p, _JOINT)
        size = rows[:, 1].astype(np.int64)
        with_state = (size == 29) & (rows[:, 29] == 0x20) & (rows[:, 30] < 0x80)
        good = ((rows[:, _JOINT_TAG_AT] == _JOINT_TAGS).all(axis=1)
                & (with_state | (size == 27)) & (p + 2 + size <= end[active]))
        ok[active[~good]] = False
        active, rows, with_state = active[good], rows[good], with_state[good]
        pos[active] += 2 + size[good]
        joints.append((active, _doubles(rows, 3, 3), np.where(with_state, rows[:, 30], 0)))
        count[active] += 1
        active = active[pos[active] < end[active]]
    ok &= pos == end
    return ok, stamp, seq, body.astype(np.uint32), count, joints
