from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class Recover(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class GripperHoming(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class GripperMove(_message.Message):
    __slots__ = ("width", "speed")
    WIDTH_FIELD_NUMBER: _ClassVar[int]
    SPEED_FIELD_NUMBER: _ClassVar[int]
    width: float
    speed: float
    def __init__(self, width: _Optional[float] = ..., speed: _Optional[float] = ...) -> None: ...

class GripperGrasp(_message.Message):
    __slots__ = ("width", "speed", "force", "epsilon_inner", "epsilon_outer")
    WIDTH_FIELD_NUMBER: _ClassVar[int]
    SPEED_FIELD_NUMBER: _ClassVar[int]
    FORCE_FIELD_NUMBER: _ClassVar[int]
    EPSILON_INNER_FIELD_NUMBER: _ClassVar[int]
    EPSILON_OUTER_FIELD_NUMBER: _ClassVar[int]
    width: float
    speed: float
    force: float
    epsilon_inner: float
    epsilon_outer: float
    def __init__(self, width: _Optional[float] = ..., speed: _Optional[float] = ..., force: _Optional[float] = ..., epsilon_inner: _Optional[float] = ..., epsilon_outer: _Optional[float] = ...) -> None: ...

class RobotRequest(_message.Message):
    __slots__ = ("protocol_version", "recover", "gripper_homing", "gripper_move", "gripper_grasp")
    PROTOCOL_VERSION_FIELD_NUMBER: _ClassVar[int]
    RECOVER_FIELD_NUMBER: _ClassVar[int]
    GRIPPER_HOMING_FIELD_NUMBER: _ClassVar[int]
    GRIPPER_MOVE_FIELD_NUMBER: _ClassVar[int]
    GRIPPER_GRASP_FIELD_NUMBER: _ClassVar[int]
    protocol_version: int
    recover: Recover
    gripper_homing: GripperHoming
    gripper_move: GripperMove
    gripper_grasp: GripperGrasp
    def __init__(self, protocol_version: _Optional[int] = ..., recover: _Optional[_Union[Recover, _Mapping]] = ..., gripper_homing: _Optional[_Union[GripperHoming, _Mapping]] = ..., gripper_move: _Optional[_Union[GripperMove, _Mapping]] = ..., gripper_grasp: _Optional[_Union[GripperGrasp, _Mapping]] = ...) -> None: ...

class RobotReply(_message.Message):
    __slots__ = ("protocol_version", "gripper_width")
    PROTOCOL_VERSION_FIELD_NUMBER: _ClassVar[int]
    GRIPPER_WIDTH_FIELD_NUMBER: _ClassVar[int]
    protocol_version: int
    gripper_width: float
    def __init__(self, protocol_version: _Optional[int] = ..., gripper_width: _Optional[float] = ...) -> None: ...
