from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable
from typing import ClassVar as _ClassVar, Optional as _Optional

DESCRIPTOR: _descriptor.FileDescriptor

class TactileFrame(_message.Message):
    __slots__ = ("stamp_ns", "seq", "pressure_kpa")
    STAMP_NS_FIELD_NUMBER: _ClassVar[int]
    SEQ_FIELD_NUMBER: _ClassVar[int]
    PRESSURE_KPA_FIELD_NUMBER: _ClassVar[int]
    stamp_ns: int
    seq: int
    pressure_kpa: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, stamp_ns: _Optional[int] = ..., seq: _Optional[int] = ..., pressure_kpa: _Optional[_Iterable[float]] = ...) -> None: ...
