from vilc.protocol import common_pb2 as _common_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class StreamTarget(_message.Message):
    __slots__ = ("protocol_version", "skill_id", "sender", "seq", "sent_time", "pose", "twist", "q", "dq", "stiffness", "damping", "tau", "pose_offset")
    PROTOCOL_VERSION_FIELD_NUMBER: _ClassVar[int]
    SKILL_ID_FIELD_NUMBER: _ClassVar[int]
    SENDER_FIELD_NUMBER: _ClassVar[int]
    SEQ_FIELD_NUMBER: _ClassVar[int]
    SENT_TIME_FIELD_NUMBER: _ClassVar[int]
    POSE_FIELD_NUMBER: _ClassVar[int]
    TWIST_FIELD_NUMBER: _ClassVar[int]
    Q_FIELD_NUMBER: _ClassVar[int]
    DQ_FIELD_NUMBER: _ClassVar[int]
    STIFFNESS_FIELD_NUMBER: _ClassVar[int]
    DAMPING_FIELD_NUMBER: _ClassVar[int]
    TAU_FIELD_NUMBER: _ClassVar[int]
    POSE_OFFSET_FIELD_NUMBER: _ClassVar[int]
    protocol_version: int
    skill_id: int
    sender: int
    seq: int
    sent_time: float
    pose: _common_pb2.Pose
    twist: _containers.RepeatedScalarFieldContainer[float]
    q: _containers.RepeatedScalarFieldContainer[float]
    dq: _containers.RepeatedScalarFieldContainer[float]
    stiffness: _containers.RepeatedScalarFieldContainer[float]
    damping: _containers.RepeatedScalarFieldContainer[float]
    tau: _containers.RepeatedScalarFieldContainer[float]
    pose_offset: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, protocol_version: _Optional[int] = ..., skill_id: _Optional[int] = ..., sender: _Optional[int] = ..., seq: _Optional[int] = ..., sent_time: _Optional[float] = ..., pose: _Optional[_Union[_common_pb2.Pose, _Mapping]] = ..., twist: _Optional[_Iterable[float]] = ..., q: _Optional[_Iterable[float]] = ..., dq: _Optional[_Iterable[float]] = ..., stiffness: _Optional[_Iterable[float]] = ..., damping: _Optional[_Iterable[float]] = ..., tau: _Optional[_Iterable[float]] = ..., pose_offset: _Optional[_Iterable[float]] = ...) -> None: ...
