from vilc.protocol import common_pb2 as _common_pb2
from vilc.protocol import state_pb2 as _state_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class SimReset(_message.Message):
    __slots__ = ("q", "keep_objects", "seed")
    Q_FIELD_NUMBER: _ClassVar[int]
    KEEP_OBJECTS_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    q: _containers.RepeatedScalarFieldContainer[float]
    keep_objects: bool
    seed: int
    def __init__(self, q: _Optional[_Iterable[float]] = ..., keep_objects: _Optional[bool] = ..., seed: _Optional[int] = ...) -> None: ...

class ApplyWrench(_message.Message):
    __slots__ = ("wrench", "frame", "duration")
    WRENCH_FIELD_NUMBER: _ClassVar[int]
    FRAME_FIELD_NUMBER: _ClassVar[int]
    DURATION_FIELD_NUMBER: _ClassVar[int]
    wrench: _containers.RepeatedScalarFieldContainer[float]
    frame: str
    duration: float
    def __init__(self, wrench: _Optional[_Iterable[float]] = ..., frame: _Optional[str] = ..., duration: _Optional[float] = ...) -> None: ...

class ClearWrench(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class BodyPose(_message.Message):
    __slots__ = ("body",)
    BODY_FIELD_NUMBER: _ClassVar[int]
    body: str
    def __init__(self, body: _Optional[str] = ...) -> None: ...

class SetBodyPose(_message.Message):
    __slots__ = ("body", "pose")
    BODY_FIELD_NUMBER: _ClassVar[int]
    POSE_FIELD_NUMBER: _ClassVar[int]
    body: str
    pose: _common_pb2.Pose
    def __init__(self, body: _Optional[str] = ..., pose: _Optional[_Union[_common_pb2.Pose, _Mapping]] = ...) -> None: ...

class StreamSync(_message.Message):
    __slots__ = ("sender", "seq")
    SENDER_FIELD_NUMBER: _ClassVar[int]
    SEQ_FIELD_NUMBER: _ClassVar[int]
    sender: int
    seq: int
    def __init__(self, sender: _Optional[int] = ..., seq: _Optional[int] = ...) -> None: ...

class Step(_message.Message):
    __slots__ = ("ticks", "sync", "apply_wrench")
    TICKS_FIELD_NUMBER: _ClassVar[int]
    SYNC_FIELD_NUMBER: _ClassVar[int]
    APPLY_WRENCH_FIELD_NUMBER: _ClassVar[int]
    ticks: int
    sync: _containers.RepeatedCompositeFieldContainer[StreamSync]
    apply_wrench: ApplyWrench
    def __init__(self, ticks: _Optional[int] = ..., sync: _Optional[_Iterable[_Union[StreamSync, _Mapping]]] = ..., apply_wrench: _Optional[_Union[ApplyWrench, _Mapping]] = ...) -> None: ...

class Release(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class Render(_message.Message):
    __slots__ = ("width", "height", "camera")
    WIDTH_FIELD_NUMBER: _ClassVar[int]
    HEIGHT_FIELD_NUMBER: _ClassVar[int]
    CAMERA_FIELD_NUMBER: _ClassVar[int]
    width: int
    height: int
    camera: str
    def __init__(self, width: _Optional[int] = ..., height: _Optional[int] = ..., camera: _Optional[str] = ...) -> None: ...

class SimRequest(_message.Message):
    __slots__ = ("protocol_version", "reset", "apply_wrench", "clear_wrench", "body_pose", "set_body_pose", "step", "release", "render")
    PROTOCOL_VERSION_FIELD_NUMBER: _ClassVar[int]
    RESET_FIELD_NUMBER: _ClassVar[int]
    APPLY_WRENCH_FIELD_NUMBER: _ClassVar[int]
    CLEAR_WRENCH_FIELD_NUMBER: _ClassVar[int]
    BODY_POSE_FIELD_NUMBER: _ClassVar[int]
    SET_BODY_POSE_FIELD_NUMBER: _ClassVar[int]
    STEP_FIELD_NUMBER: _ClassVar[int]
    RELEASE_FIELD_NUMBER: _ClassVar[int]
    RENDER_FIELD_NUMBER: _ClassVar[int]
    protocol_version: int
    reset: SimReset
    apply_wrench: ApplyWrench
    clear_wrench: ClearWrench
    body_pose: BodyPose
    set_body_pose: SetBodyPose
    step: Step
    release: Release
    render: Render
    def __init__(self, protocol_version: _Optional[int] = ..., reset: _Optional[_Union[SimReset, _Mapping]] = ..., apply_wrench: _Optional[_Union[ApplyWrench, _Mapping]] = ..., clear_wrench: _Optional[_Union[ClearWrench, _Mapping]] = ..., body_pose: _Optional[_Union[BodyPose, _Mapping]] = ..., set_body_pose: _Optional[_Union[SetBodyPose, _Mapping]] = ..., step: _Optional[_Union[Step, _Mapping]] = ..., release: _Optional[_Union[Release, _Mapping]] = ..., render: _Optional[_Union[Render, _Mapping]] = ...) -> None: ...

class SimReply(_message.Message):
    __slots__ = ("protocol_version", "state", "pose", "png")
    PROTOCOL_VERSION_FIELD_NUMBER: _ClassVar[int]
    STATE_FIELD_NUMBER: _ClassVar[int]
    POSE_FIELD_NUMBER: _ClassVar[int]
    PNG_FIELD_NUMBER: _ClassVar[int]
    protocol_version: int
    state: _state_pb2.State
    pose: _common_pb2.Pose
    png: bytes
    def __init__(self, protocol_version: _Optional[int] = ..., state: _Optional[_Union[_state_pb2.State, _Mapping]] = ..., pose: _Optional[_Union[_common_pb2.Pose, _Mapping]] = ..., png: _Optional[bytes] = ...) -> None: ...
