from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class SkeletonFrame(_message.Message):
    __slots__ = ("stamp_ns", "seq", "body_id", "joints")
    class TrackingState(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
        __slots__ = ()
        NOT_TRACKED: _ClassVar[SkeletonFrame.TrackingState]
        INFERRED: _ClassVar[SkeletonFrame.TrackingState]
        TRACKED: _ClassVar[SkeletonFrame.TrackingState]
    NOT_TRACKED: SkeletonFrame.TrackingState
    INFERRED: SkeletonFrame.TrackingState
    TRACKED: SkeletonFrame.TrackingState
    class Joint(_message.Message):
        __slots__ = ("x", "y", "z", "state")
        X_FIELD_NUMBER: _ClassVar[int]
        Y_FIELD_NUMBER: _ClassVar[int]
        Z_FIELD_NUMBER: _ClassVar[int]
        STATE_FIELD_NUMBER: _ClassVar[int]
        x: float
        y: float
        z: float
        state: SkeletonFrame.TrackingState
        def __init__(self, x: _Optional[float] = ..., y: _Optional[float] = ..., z: _Optional[float] = ..., state: _Optional[_Union[SkeletonFrame.TrackingState, str]] = ...) -> None: ...
    STAMP_NS_FIELD_NUMBER: _ClassVar[int]
    SEQ_FIELD_NUMBER: _ClassVar[int]
    BODY_ID_FIELD_NUMBER: _ClassVar[int]
    JOINTS_FIELD_NUMBER: _ClassVar[int]
    stamp_ns: int
    seq: int
    body_id: int
    joints: _containers.RepeatedCompositeFieldContainer[SkeletonFrame.Joint]
    def __init__(self, stamp_ns: _Optional[int] = ..., seq: _Optional[int] = ..., body_id: _Optional[int] = ..., joints: _Optional[_Iterable[_Union[SkeletonFrame.Joint, _Mapping]]] = ...) -> None: ...
