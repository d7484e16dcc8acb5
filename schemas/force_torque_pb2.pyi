from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from typing import ClassVar as _ClassVar, Optional as _Optional

DESCRIPTOR: _descriptor.FileDescriptor

class ForceTorque(_message.Message):
    __slots__ = ("stamp_ns", "seq", "force_x", "force_y", "force_z", "torque_x", "torque_y", "torque_z")
    STAMP_NS_FIELD_NUMBER: _ClassVar[int]
    SEQ_FIELD_NUMBER: _ClassVar[int]
    FORCE_X_FIELD_NUMBER: _ClassVar[int]
    FORCE_Y_FIELD_NUMBER: _ClassVar[int]
    FORCE_Z_FIELD_NUMBER: _ClassVar[int]
    TORQUE_X_FIELD_NUMBER: _ClassVar[int]
    TORQUE_Y_FIELD_NUMBER: _ClassVar[int]
    TORQUE_Z_FIELD_NUMBER: _ClassVar[int]
    stamp_ns: int
    seq: int
    force_x: float
    force_y: float
    force_z: float
    torque_x: float
    torque_y: float
    torque_z: float
    def __init__(self, stamp_ns: _Optional[int] = ..., seq: _Optional[int] = ..., force_x: _Optional[float] = ..., force_y: _Optional[float] = ..., force_z: _Optional[float] = ..., torque_x: _Optional[float] = ..., torque_y: _Optional[float] = ..., torque_z: _Optional[float] = ...) -> None: ...
