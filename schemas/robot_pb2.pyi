from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable
from typing import ClassVar as _ClassVar, Optional as _Optional

DESCRIPTOR: _descriptor.FileDescriptor

class RobotCommand(_message.Message):
    __slots__ = ("stamp_ns", "seq", "position_rad", "torque_nm", "grip_force_n", "wrist_torque_nm", "mode")
    STAMP_NS_FIELD_NUMBER: _ClassVar[int]
    SEQ_FIELD_NUMBER: _ClassVar[int]
    POSITION_RAD_FIELD_NUMBER: _ClassVar[int]
    TORQUE_NM_FIELD_NUMBER: _ClassVar[int]
    GRIP_FORCE_N_FIELD_NUMBER: _ClassVar[int]
    WRIST_TORQUE_NM_FIELD_NUMBER: _ClassVar[int]
    MODE_FIELD_NUMBER: _ClassVar[int]
    stamp_ns: int
    seq: int
    position_rad: _containers.RepeatedScalarFieldContainer[float]
    torque_nm: _containers.RepeatedScalarFieldContainer[float]
    grip_force_n: float
    wrist_torque_nm: float
    mode: str
    def __init__(self, stamp_ns: _Optional[int] = ..., seq: _Optional[int] = ..., position_rad: _Optional[_Iterable[float]] = ..., torque_nm: _Optional[_Iterable[float]] = ..., grip_force_n: _Optional[float] = ..., wrist_torque_nm: _Optional[float] = ..., mode: _Optional[str] = ...) -> None: ...

class RobotState(_message.Message):
    __slots__ = ("stamp_ns", "seq", "position_rad", "velocity_rad_s", "effort_nm", "fingertip_force_n", "wrist_angle_rad", "mode")
    STAMP_NS_FIELD_NUMBER: _ClassVar[int]
    SEQ_FIELD_NUMBER: _ClassVar[int]
    POSITION_RAD_FIELD_NUMBER: _ClassVar[int]
    VELOCITY_RAD_S_FIELD_NUMBER: _ClassVar[int]
    EFFORT_NM_FIELD_NUMBER: _ClassVar[int]
    FINGERTIP_FORCE_N_FIELD_NUMBER: _ClassVar[int]
    WRIST_ANGLE_RAD_FIELD_NUMBER: _ClassVar[int]
    MODE_FIELD_NUMBER: _ClassVar[int]
    stamp_ns: int
    seq: int
    position_rad: _containers.RepeatedScalarFieldContainer[float]
    velocity_rad_s: _containers.RepeatedScalarFieldContainer[float]
    effort_nm: _containers.RepeatedScalarFieldContainer[float]
    fingertip_force_n: _containers.RepeatedScalarFieldContainer[float]
    wrist_angle_rad: float
    mode: str
    def __init__(self, stamp_ns: _Optional[int] = ..., seq: _Optional[int] = ..., position_rad: _Optional[_Iterable[float]] = ..., velocity_rad_s: _Optional[_Iterable[float]] = ..., effort_nm: _Optional[_Iterable[float]] = ..., fingertip_force_n: _Optional[_Iterable[float]] = ..., wrist_angle_rad: _Optional[float] = ..., mode: _Optional[str] = ...) -> None: ...
