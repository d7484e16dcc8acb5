"""Device samples (arrays from a simulator or a driver) -> protobuf payloads per stream.

A payload is built once per sample and serialised ahead of publishing, so the publish loop
only paces and puts. Every payload travels with a 16-byte attachment (seq, stamp_ns).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from google.protobuf.message import Message

import schemas


@dataclass
class PreparedStream:
    """One stream ready to publish: key suffix, type, and per-sample times and bytes."""

    device: str
    stream: str  # last key chunk: wrench, cap, hand, glove, skeleton
    cls: type[Message]
    t_s: np.ndarray  # (n,) world time of each sample, s
    seq: np.ndarray  # (n,) uint64
    stamp_ns: np.ndarray  # (n,) int64, device clock
    payloads: list[bytes]

    def key(self, rig: str) -> str:
        return f"pbd/{rig}/{self.device}/{self.stream}"

    def __len__(self) -> int:
        return len(self.payloads)


def _ft(seq: int, stamp: int, i: int, v: dict[str, np.ndarray]) -> Message:
    w = v["wrench"][i]
    return schemas.ForceTorque(
        stamp_ns=stamp, seq=seq, force_x=w[0], force_y=w[1], force_z=w[2],
        torque_x=w[3], torque_y=w[4], torque_z=w[5],
    )


def _frame(child: str) -> Callable[[int, int, int, dict[str, np.ndarray]], Message]:
    def build(seq: int, stamp: int, i: int, v: dict[str, np.ndarray]) -> Message:
        msg = schemas.FrameTransform(parent_frame_id="mocap_world", child_frame_id=child)
        schemas.stamp_to_timestamp(stamp, msg.timestamp)
        p, q = v[f"{child}_translation"][i], v[f"{child}_rotation"][i]
        msg.translation.x, msg.translation.y, msg.translation.z = p
        msg.rotation.x, msg.rotation.y, msg.rotation.z, msg.rotation.w = q
        return msg

    return build


def _tactile(seq: int, stamp: int, i: int, v: dict[str, np.ndarray]) -> Message:
    return schemas.TactileFrame(stamp_ns=stamp, seq=seq, pressure_kpa=v["pressure_kpa"][i])


def _skeleton(seq: int, stamp: int, i: int, v: dict[str, np.ndarray]) -> Message:
    msg = schemas.SkeletonFrame(stamp_ns=stamp, seq=seq, body_id=1)
    pos, states = v["positions"][i], v["states"][i]
    for (x, y, z), st in zip(pos.tolist(), states.tolist(), strict=True):
        msg.joints.add(x=x, y=y, z=z, state=st)
    return msg


# device -> [(stream, message class, builder)]
STREAMS: dict[str, list[tuple[str, type[Message], Callable[..., Message]]]] = {
    "ft": [("wrench", schemas.ForceTorque, _ft)],
    "mocap": [
        ("cap", schemas.FrameTransform, _frame("cap")),
        ("hand", schemas.FrameTransform, _frame("hand")),
    ],
    "tactile": [("glove", schemas.TactileFrame, _tactile)],
    "kinect": [("skeleton", schemas.SkeletonFrame, _skeleton)],
}


def prepare(
    device: str,
    t_s: np.ndarray,
    seq: np.ndarray,
    clock_ns: np.ndarray,
    values: dict[str, np.ndarray],
    anchor_unix_ns: int,
) -> list[PreparedStream]:
    """Serialise every sample of one device; stamps are ``anchor_unix_ns + clock_ns``."""
    if device not in STREAMS:
        raise ValueError(f"unknown device {device!r}; expected one of {sorted(STREAMS)}")
    stamps = np.asarray(clock_ns, dtype=np.int64) + np.int64(anchor_unix_ns)
    seqs = np.asarray(seq, dtype=np.uint64)
    out = []
    for stream, cls, build in STREAMS[device]:
        payloads = [
            build(s, st, i, values).SerializeToString()
            for i, (s, st) in enumerate(zip(seqs.tolist(), stamps.tolist(), strict=True))
        ]
        out.append(PreparedStream(device, stream, cls, np.asarray(t_s), seqs, stamps, payloads))
    return out
