from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable
from typing import ClassVar as _ClassVar, Optional as _Optional

DESCRIPTOR: _descriptor.FileDescriptor

class Protocol(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    PROTOCOL_UNSPECIFIED: _ClassVar[Protocol]
    PROTOCOL_VERSION: _ClassVar[Protocol]

class SkillState(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    SKILL_STATE_UNSPECIFIED: _ClassVar[SkillState]
    SKILL_IDLE: _ClassVar[SkillState]
    SKILL_RUNNING: _ClassVar[SkillState]
    SKILL_DONE: _ClassVar[SkillState]
    SKILL_FAILED: _ClassVar[SkillState]
    SKILL_STOPPED: _ClassVar[SkillState]
    SKILL_PREEMPTED: _ClassVar[SkillState]

class TerminationReason(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    TERMINATION_REASON_UNSPECIFIED: _ClassVar[TerminationReason]
    TERMINATION_TIME: _ClassVar[TerminationReason]
    TERMINATION_FINAL_JOINTS: _ClassVar[TerminationReason]
    TERMINATION_FINAL_POSE: _ClassVar[TerminationReason]
    TERMINATION_CONTACT_WRENCH: _ClassVar[TerminationReason]
    TERMINATION_CONTACT_TORQUE: _ClassVar[TerminationReason]
    TERMINATION_STREAM_TIMEOUT: _ClassVar[TerminationReason]
    TERMINATION_VIRTUAL_WALL: _ClassVar[TerminationReason]
    TERMINATION_STOP_REQUESTED: _ClassVar[TerminationReason]
    TERMINATION_PREEMPTED: _ClassVar[TerminationReason]
    TERMINATION_NON_FINITE: _ClassVar[TerminationReason]
    TERMINATION_JOINT_LIMIT: _ClassVar[TerminationReason]
    TERMINATION_ROBOT_ERROR: _ClassVar[TerminationReason]
    TERMINATION_TRAJECTORY_END: _ClassVar[TerminationReason]
PROTOCOL_UNSPECIFIED: Protocol
PROTOCOL_VERSION: Protocol
SKILL_STATE_UNSPECIFIED: SkillState
SKILL_IDLE: SkillState
SKILL_RUNNING: SkillState
SKILL_DONE: SkillState
SKILL_FAILED: SkillState
SKILL_STOPPED: SkillState
SKILL_PREEMPTED: SkillState
TERMINATION_REASON_UNSPECIFIED: TerminationReason
TERMINATION_TIME: TerminationReason
TERMINATION_FINAL_JOINTS: TerminationReason
TERMINATION_FINAL_POSE: TerminationReason
TERMINATION_CONTACT_WRENCH: TerminationReason
TERMINATION_CONTACT_TORQUE: TerminationReason
TERMINATION_STREAM_TIMEOUT: TerminationReason
TERMINATION_VIRTUAL_WALL: TerminationReason
TERMINATION_STOP_REQUESTED: TerminationReason
TERMINATION_PREEMPTED: TerminationReason
TERMINATION_NON_FINITE: TerminationReason
TERMINATION_JOINT_LIMIT: TerminationReason
TERMINATION_ROBOT_ERROR: TerminationReason
TERMINATION_TRAJECTORY_END: TerminationReason

class Pose(_message.Message):
    __slots__ = ("position", "quaternion")
    POSITION_FIELD_NUMBER: _ClassVar[int]
    QUATERNION_FIELD_NUMBER: _ClassVar[int]
    position: _containers.RepeatedScalarFieldContainer[float]
    quaternion: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, position: _Optional[_Iterable[float]] = ..., quaternion: _Optional[_Iterable[float]] = ...) -> None: ...

class ServerInfo(_message.Message):
    __slots__ = ("protocol_version", "robot", "backend", "clock", "version", "git_revision", "config_json", "tick_s")
    PROTOCOL_VERSION_FIELD_NUMBER: _ClassVar[int]
    ROBOT_FIELD_NUMBER: _ClassVar[int]
    BACKEND_FIELD_NUMBER: _ClassVar[int]
    CLOCK_FIELD_NUMBER: _ClassVar[int]
    VERSION_FIELD_NUMBER: _ClassVar[int]
    GIT_REVISION_FIELD_NUMBER: _ClassVar[int]
    CONFIG_JSON_FIELD_NUMBER: _ClassVar[int]
    TICK_S_FIELD_NUMBER: _ClassVar[int]
    protocol_version: int
    robot: str
    backend: str
    clock: str
    version: str
    git_revision: str
    config_json: str
    tick_s: float
    def __init__(self, protocol_version: _Optional[int] = ..., robot: _Optional[str] = ..., backend: _Optional[str] = ..., clock: _Optional[str] = ..., version: _Optional[str] = ..., git_revision: _Optional[str] = ..., config_json: _Optional[str] = ..., tick_s: _Optional[float] = ...) -> None: ...

class Refusal(_message.Message):
    __slots__ = ("protocol_version", "field", "reason")
    PROTOCOL_VERSION_FIELD_NUMBER: _ClassVar[int]
    FIELD_FIELD_NUMBER: _ClassVar[int]
    REASON_FIELD_NUMBER: _ClassVar[int]
    protocol_version: int
    field: str
    reason: str
    def __init__(self, protocol_version: _Optional[int] = ..., field: _Optional[str] = ..., reason: _Optional[str] = ...) -> None: ...
