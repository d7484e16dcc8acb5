from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class SessionEvent(_message.Message):
    __slots__ = ("stamp_ns", "seq", "kind", "rig", "setup", "trial", "session_id", "seed", "anchor_unix_ns", "speed", "operator", "device", "published", "note")
    class Kind(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
        __slots__ = ()
        UNKNOWN: _ClassVar[SessionEvent.Kind]
        START: _ClassVar[SessionEvent.Kind]
        STOP: _ClassVar[SessionEvent.Kind]
        LABEL: _ClassVar[SessionEvent.Kind]
        TAP_PROTOCOL: _ClassVar[SessionEvent.Kind]
        DEVICE_DONE: _ClassVar[SessionEvent.Kind]
    UNKNOWN: SessionEvent.Kind
    START: SessionEvent.Kind
    STOP: SessionEvent.Kind
    LABEL: SessionEvent.Kind
    TAP_PROTOCOL: SessionEvent.Kind
    DEVICE_DONE: SessionEvent.Kind
    class PublishedEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: int
        def __init__(self, key: _Optional[str] = ..., value: _Optional[int] = ...) -> None: ...
    STAMP_NS_FIELD_NUMBER: _ClassVar[int]
    SEQ_FIELD_NUMBER: _ClassVar[int]
    KIND_FIELD_NUMBER: _ClassVar[int]
    RIG_FIELD_NUMBER: _ClassVar[int]
    SETUP_FIELD_NUMBER: _ClassVar[int]
    TRIAL_FIELD_NUMBER: _ClassVar[int]
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    ANCHOR_UNIX_NS_FIELD_NUMBER: _ClassVar[int]
    SPEED_FIELD_NUMBER: _ClassVar[int]
    OPERATOR_FIELD_NUMBER: _ClassVar[int]
    DEVICE_FIELD_NUMBER: _ClassVar[int]
    PUBLISHED_FIELD_NUMBER: _ClassVar[int]
    NOTE_FIELD_NUMBER: _ClassVar[int]
    stamp_ns: int
    seq: int
    kind: SessionEvent.Kind
    rig: str
    setup: str
    trial: int
    session_id: str
    seed: int
    anchor_unix_ns: int
    speed: float
    operator: str
    device: str
    published: _containers.ScalarMap[str, int]
    note: str
    def __init__(self, stamp_ns: _Optional[int] = ..., seq: _Optional[int] = ..., kind: _Optional[_Union[SessionEvent.Kind, str]] = ..., rig: _Optional[str] = ..., setup: _Optional[str] = ..., trial: _Optional[int] = ..., session_id: _Optional[str] = ..., seed: _Optional[int] = ..., anchor_unix_ns: _Optional[int] = ..., speed: _Optional[float] = ..., operator: _Optional[str] = ..., device: _Optional[str] = ..., published: _Optional[_Mapping[str, int]] = ..., note: _Optional[str] = ...) -> None: ...
