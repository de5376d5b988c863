from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class LeaseEvent(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    LEASE_EVENT_UNSPECIFIED: _ClassVar[LeaseEvent]
    LEASE_ACQUIRED: _ClassVar[LeaseEvent]
    LEASE_RELEASED: _ClassVar[LeaseEvent]
    LEASE_LOST: _ClassVar[LeaseEvent]
    LEASE_TAKEN_OVER: _ClassVar[LeaseEvent]
LEASE_EVENT_UNSPECIFIED: LeaseEvent
LEASE_ACQUIRED: LeaseEvent
LEASE_RELEASED: LeaseEvent
LEASE_LOST: LeaseEvent
LEASE_TAKEN_OVER: LeaseEvent

class LeaseHolder(_message.Message):
    __slots__ = ("client_id", "host", "pid", "since")
    CLIENT_ID_FIELD_NUMBER: _ClassVar[int]
    HOST_FIELD_NUMBER: _ClassVar[int]
    PID_FIELD_NUMBER: _ClassVar[int]
    SINCE_FIELD_NUMBER: _ClassVar[int]
    client_id: str
    host: str
    pid: int
    since: float
    def __init__(self, client_id: _Optional[str] = ..., host: _Optional[str] = ..., pid: _Optional[int] = ..., since: _Optional[float] = ...) -> None: ...

class TakeControl(_message.Message):
    __slots__ = ("force",)
    FORCE_FIELD_NUMBER: _ClassVar[int]
    force: bool
    def __init__(self, force: _Optional[bool] = ...) -> None: ...

class ReleaseControl(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class LeaseRequest(_message.Message):
    __slots__ = ("protocol_version", "take", "release")
    PROTOCOL_VERSION_FIELD_NUMBER: _ClassVar[int]
    TAKE_FIELD_NUMBER: _ClassVar[int]
    RELEASE_FIELD_NUMBER: _ClassVar[int]
    protocol_version: int
    take: TakeControl
    release: ReleaseControl
    def __init__(self, protocol_version: _Optional[int] = ..., take: _Optional[_Union[TakeControl, _Mapping]] = ..., release: _Optional[_Union[ReleaseControl, _Mapping]] = ...) -> None: ...

class LeaseReply(_message.Message):
    __slots__ = ("protocol_version", "holder")
    PROTOCOL_VERSION_FIELD_NUMBER: _ClassVar[int]
    HOLDER_FIELD_NUMBER: _ClassVar[int]
    protocol_version: int
    holder: LeaseHolder
    def __init__(self, protocol_version: _Optional[int] = ..., holder: _Optional[_Union[LeaseHolder, _Mapping]] = ...) -> None: ...

class LeaseStatus(_message.Message):
    __slots__ = ("event", "holder", "previous", "detail")
    EVENT_FIELD_NUMBER: _ClassVar[int]
    HOLDER_FIELD_NUMBER: _ClassVar[int]
    PREVIOUS_FIELD_NUMBER: _ClassVar[int]
    DETAIL_FIELD_NUMBER: _ClassVar[int]
    event: LeaseEvent
    holder: LeaseHolder
    previous: LeaseHolder
    detail: str
    def __init__(self, event: _Optional[_Union[LeaseEvent, str]] = ..., holder: _Optional[_Union[LeaseHolder, _Mapping]] = ..., previous: _Optional[_Union[LeaseHolder, _Mapping]] = ..., detail: _Optional[str] = ...) -> None: ...
