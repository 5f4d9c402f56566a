from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from typing import ClassVar as _ClassVar, Optional as _Optional

DESCRIPTOR: _descriptor.FileDescriptor

class Header(_message.Message):
    __slots__ = ("stamp_ns", "sent_ns", "seq", "source", "host")
    STAMP_NS_FIELD_NUMBER: _ClassVar[int]
    SENT_NS_FIELD_NUMBER: _ClassVar[int]
    SEQ_FIELD_NUMBER: _ClassVar[int]
    SOURCE_FIELD_NUMBER: _ClassVar[int]
    HOST_FIELD_NUMBER: _ClassVar[int]
    stamp_ns: int
    sent_ns: int
    seq: int
    source: str
    host: str
    def __init__(self, stamp_ns: _Optional[int] = ..., sent_ns: _Optional[int] = ..., seq: _Optional[int] = ..., source: _Optional[str] = ..., host: _Optional[str] = ...) -> None: ...
