"""Wire schemas of pbdlab: generated protobuf modules and the codec helpers around them.

Every sensor stream is protobuf. A zenoh sample declares its type in its encoding
(``application/protobuf;pbdlab.ForceTorque``) and carries a 16-byte attachment with the
stream's sequence number and the device stamp, so a recorder can file it without decoding.
"""

from __future__ import annotations

import struct
from typing import Any

from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from google.protobuf.descriptor import FileDescriptor
from google.protobuf.descriptor_pb2 import FileDescriptorSet
from google.protobuf.message import Message

from schemas.aligned_pb2 import ObjectState, Segment, Series
from schemas.force_torque_pb2 import ForceTorque
from schemas.joint_angles_pb2 import JointAngles
from schemas.robot_pb2 import RobotCommand, RobotState
from schemas.session_pb2 import SessionEvent
from schemas.skeleton_pb2 import SkeletonFrame
from schemas.tactile_pb2 import TactileFrame

PROTOBUF_ENCODING = "application/protobuf"

MESSAGE_TYPES: dict[str, type[Message]] = {
    cls.DESCRIPTOR.full_name: cls
    for cls in (
        ForceTorque,
        TactileFrame,
        SkeletonFrame,
        JointAngles,
        SessionEvent,
        RobotCommand,
        RobotState,
        FrameTransform,
        ObjectState,
        Segment,
        Series,
    )
}

_ATTACHMENT = struct.Struct("<Qq")
ATTACHMENT_SIZE = _ATTACHMENT.size


def encoding_for(cls: type[Message]) -> str:
    """The zenoh encoding string that declares ``cls`` as a sample's schema."""
    return f"{PROTOBUF_ENCODING};{cls.DESCRIPTOR.full_name}"


def parse_encoding(encoding: str) -> tuple[str, str]:
    """Split ``application/protobuf;pbdlab.ForceTorque`` into (media type, schema name)."""
    media, _, schema = encoding.partition(";")
    return media, schema


def message_type(schema_name: str) -> type[Message] | None:
    """The generated class for a full protobuf type name, or None when it is not ours."""
    return MESSAGE_TYPES.get(schema_name)


def file_descriptor_set(cls: type[Message]) -> bytes:
    """Serialized FileDescriptorSet of ``cls`` and its imports, as MCAP embeds it."""
    fds = FileDescriptorSet()
    seen: set[str] = set()

    def add(fd: FileDescriptor) -> None:
        for dep in fd.dependencies:
            if dep.name not in seen:
                seen.add(dep.name)
                add(dep)
        fd.CopyToProto(fds.file.add())

    add(cls.DESCRIPTOR.file)
    return fds.SerializeToString()


def pack_attachment(seq: int, stamp_ns: int) -> bytes:
    """The 16-byte sample attachment: sequence number (u64) and device stamp (i64, ns)."""
    return _ATTACHMENT.pack(seq, stamp_ns)


def unpack_attachment(data: bytes) -> tuple[int, int]:
    """(seq, stamp_ns) from an attachment made by :func:`pack_attachment`.

    Raises ValueError when the attachment has the wrong size.
    """
    if len(data) != ATTACHMENT_SIZE:
        raise ValueError(f"expected a {ATTACHMENT_SIZE}-byte attachment, found {len(data)} bytes")
    seq, stamp = _ATTACHMENT.unpack(data)
    return seq, stamp


def stamp_to_timestamp(stamp_ns: int, out: Any) -> None:
    """Write nanoseconds into a google.protobuf.Timestamp-like ``out`` in place."""
    out.seconds, out.nanos = divmod(stamp_ns, 1_000_000_000)


__all__ = [
    "ATTACHMENT_SIZE",
    "MESSAGE_TYPES",
    "PROTOBUF_ENCODING",
    "ForceTorque",
    "FrameTransform",
    "JointAngles",
    "ObjectState",
    "RobotCommand",
    "RobotState",
    "Segment",
    "Series",
    "SessionEvent",
    "SkeletonFrame",
    "TactileFrame",
    "encoding_for",
    "file_descriptor_set",
    "message_type",
    "pack_attachment",
    "parse_encoding",
    "stamp_to_timestamp",
    "unpack_attachment",
]
