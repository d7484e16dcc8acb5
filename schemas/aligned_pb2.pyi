from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable
from typing import ClassVar as _ClassVar, Optional as _Optional

DESCRIPTOR: _descriptor.FileDescriptor

class ObjectState(_message.Message):
    __slots__ = ("t_ns", "cap_angle_rad", "torque_nm", "grip_force_n", "hand_x_m", "hand_y_m", "hand_z_m", "contact")
    T_NS_FIELD_NUMBER: _ClassVar[int]
    CAP_ANGLE_RAD_FIELD_NUMBER: _ClassVar[int]
    TORQUE_NM_FIELD_NUMBER: _ClassVar[int]
    GRIP_FORCE_N_FIELD_NUMBER: _ClassVar[int]
    HAND_X_M_FIELD_NUMBER: _ClassVar[int]
    HAND_Y_M_FIELD_NUMBER: _ClassVar[int]
    HAND_Z_M_FIELD_NUMBER: _ClassVar[int]
    CONTACT_FIELD_NUMBER: _ClassVar[int]
    t_ns: int
    cap_angle_rad: float
    torque_nm: float
    grip_force_n: float
    hand_x_m: float
    hand_y_m: float
    hand_z_m: float
    contact: bool
    def __init__(self, t_ns: _Optional[int] = ..., cap_angle_rad: _Optional[float] = ..., torque_nm: _Optional[float] = ..., grip_force_n: _Optional[float] = ..., hand_x_m: _Optional[float] = ..., hand_y_m: _Optional[float] = ..., hand_z_m: _Optional[float] = ..., contact: _Optional[bool] = ...) -> None: ...

class Segment(_message.Message):
    __slots__ = ("label", "setup", "trial", "cycle", "phase", "start_ns", "end_ns")
    LABEL_FIELD_NUMBER: _ClassVar[int]
    SETUP_FIELD_NUMBER: _ClassVar[int]
    TRIAL_FIELD_NUMBER: _ClassVar[int]
    CYCLE_FIELD_NUMBER: _ClassVar[int]
    PHASE_FIELD_NUMBER: _ClassVar[int]
    START_NS_FIELD_NUMBER: _ClassVar[int]
    END_NS_FIELD_NUMBER: _ClassVar[int]
    label: str
    setup: str
    trial: int
    cycle: int
    phase: str
    start_ns: int
    end_ns: int
    def __init__(self, label: _Optional[str] = ..., setup: _Optional[str] = ..., trial: _Optional[int] = ..., cycle: _Optional[int] = ..., phase: _Optional[str] = ..., start_ns: _Optional[int] = ..., end_ns: _Optional[int] = ...) -> None: ...

class Series(_message.Message):
    __slots__ = ("t_ns", "values")
    T_NS_FIELD_NUMBER: _ClassVar[int]
    VALUES_FIELD_NUMBER: _ClassVar[int]
    t_ns: int
    values: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, t_ns: _Optional[int] = ..., values: _Optional[_Iterable[float]] = ...) -> None: ...
