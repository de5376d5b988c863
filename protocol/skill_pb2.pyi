from vilc.protocol import common_pb2 as _common_pb2
from vilc.protocol import model_pb2 as _model_pb2
from vilc.protocol import lease_pb2 as _lease_pb2
from google.protobuf import any_pb2 as _any_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class PoseFrame(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    POSE_FRAME_BASE: _ClassVar[PoseFrame]
    POSE_FRAME_EE: _ClassVar[PoseFrame]
POSE_FRAME_BASE: PoseFrame
POSE_FRAME_EE: PoseFrame

class MinJerkJoints(_message.Message):
    __slots__ = ("q_goal", "duration")
    Q_GOAL_FIELD_NUMBER: _ClassVar[int]
    DURATION_FIELD_NUMBER: _ClassVar[int]
    q_goal: _containers.RepeatedScalarFieldContainer[float]
    duration: float
    def __init__(self, q_goal: _Optional[_Iterable[float]] = ..., duration: _Optional[float] = ...) -> None: ...

class MinJerkPose(_message.Message):
    __slots__ = ("goal", "duration")
    GOAL_FIELD_NUMBER: _ClassVar[int]
    DURATION_FIELD_NUMBER: _ClassVar[int]
    goal: _common_pb2.Pose
    duration: float
    def __init__(self, goal: _Optional[_Union[_common_pb2.Pose, _Mapping]] = ..., duration: _Optional[float] = ...) -> None: ...

class LinearPose(_message.Message):
    __slots__ = ("goal", "duration")
    GOAL_FIELD_NUMBER: _ClassVar[int]
    DURATION_FIELD_NUMBER: _ClassVar[int]
    goal: _common_pb2.Pose
    duration: float
    def __init__(self, goal: _Optional[_Union[_common_pb2.Pose, _Mapping]] = ..., duration: _Optional[float] = ...) -> None: ...

class RelativePose(_message.Message):
    __slots__ = ("delta", "duration", "frame", "linear")
    DELTA_FIELD_NUMBER: _ClassVar[int]
    DURATION_FIELD_NUMBER: _ClassVar[int]
    FRAME_FIELD_NUMBER: _ClassVar[int]
    LINEAR_FIELD_NUMBER: _ClassVar[int]
    delta: _common_pb2.Pose
    duration: float
    frame: PoseFrame
    linear: bool
    def __init__(self, delta: _Optional[_Union[_common_pb2.Pose, _Mapping]] = ..., duration: _Optional[float] = ..., frame: _Optional[_Union[PoseFrame, str]] = ..., linear: _Optional[bool] = ...) -> None: ...

class PoseStream(_message.Message):
    __slots__ = ("velocity_feedforward",)
    VELOCITY_FEEDFORWARD_FIELD_NUMBER: _ClassVar[int]
    velocity_feedforward: bool
    def __init__(self, velocity_feedforward: _Optional[bool] = ...) -> None: ...

class JointStream(_message.Message):
    __slots__ = ("velocity_feedforward",)
    VELOCITY_FEEDFORWARD_FIELD_NUMBER: _ClassVar[int]
    velocity_feedforward: bool
    def __init__(self, velocity_feedforward: _Optional[bool] = ...) -> None: ...

class PosePlayback(_message.Message):
    __slots__ = ("rate_hz", "positions", "quaternions", "goal_offset", "extend_s", "stiffness", "velocity_feedforward")
    RATE_HZ_FIELD_NUMBER: _ClassVar[int]
    POSITIONS_FIELD_NUMBER: _ClassVar[int]
    QUATERNIONS_FIELD_NUMBER: _ClassVar[int]
    GOAL_OFFSET_FIELD_NUMBER: _ClassVar[int]
    EXTEND_S_FIELD_NUMBER: _ClassVar[int]
    STIFFNESS_FIELD_NUMBER: _ClassVar[int]
    VELOCITY_FEEDFORWARD_FIELD_NUMBER: _ClassVar[int]
    rate_hz: float
    positions: _containers.RepeatedScalarFieldContainer[float]
    quaternions: _containers.RepeatedScalarFieldContainer[float]
    goal_offset: _containers.RepeatedScalarFieldContainer[float]
    extend_s: float
    stiffness: _containers.RepeatedScalarFieldContainer[float]
    velocity_feedforward: bool
    def __init__(self, rate_hz: _Optional[float] = ..., positions: _Optional[_Iterable[float]] = ..., quaternions: _Optional[_Iterable[float]] = ..., goal_offset: _Optional[_Iterable[float]] = ..., extend_s: _Optional[float] = ..., stiffness: _Optional[_Iterable[float]] = ..., velocity_feedforward: _Optional[bool] = ...) -> None: ...

class Hold(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class JointImpedance(_message.Message):
    __slots__ = ("stiffness", "damping", "no_coriolis", "acceleration_feedforward")
    STIFFNESS_FIELD_NUMBER: _ClassVar[int]
    DAMPING_FIELD_NUMBER: _ClassVar[int]
    NO_CORIOLIS_FIELD_NUMBER: _ClassVar[int]
    ACCELERATION_FEEDFORWARD_FIELD_NUMBER: _ClassVar[int]
    stiffness: _containers.RepeatedScalarFieldContainer[float]
    damping: _containers.RepeatedScalarFieldContainer[float]
    no_coriolis: bool
    acceleration_feedforward: bool
    def __init__(self, stiffness: _Optional[_Iterable[float]] = ..., damping: _Optional[_Iterable[float]] = ..., no_coriolis: _Optional[bool] = ..., acceleration_feedforward: _Optional[bool] = ...) -> None: ...

class NullSpace(_message.Message):
    __slots__ = ("q", "stiffness", "damping")
    Q_FIELD_NUMBER: _ClassVar[int]
    STIFFNESS_FIELD_NUMBER: _ClassVar[int]
    DAMPING_FIELD_NUMBER: _ClassVar[int]
    q: _containers.RepeatedScalarFieldContainer[float]
    stiffness: _containers.RepeatedScalarFieldContainer[float]
    damping: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, q: _Optional[_Iterable[float]] = ..., stiffness: _Optional[_Iterable[float]] = ..., damping: _Optional[_Iterable[float]] = ...) -> None: ...

class CartesianImpedance(_message.Message):
    __slots__ = ("stiffness", "damping", "damping_ratio", "inertia_shaping", "inertia", "geometric_stiffness", "variable", "nullspace", "no_coriolis", "acceleration_feedforward")
    STIFFNESS_FIELD_NUMBER: _ClassVar[int]
    DAMPING_FIELD_NUMBER: _ClassVar[int]
    DAMPING_RATIO_FIELD_NUMBER: _ClassVar[int]
    INERTIA_SHAPING_FIELD_NUMBER: _ClassVar[int]
    INERTIA_FIELD_NUMBER: _ClassVar[int]
    GEOMETRIC_STIFFNESS_FIELD_NUMBER: _ClassVar[int]
    VARIABLE_FIELD_NUMBER: _ClassVar[int]
    NULLSPACE_FIELD_NUMBER: _ClassVar[int]
    NO_CORIOLIS_FIELD_NUMBER: _ClassVar[int]
    ACCELERATION_FEEDFORWARD_FIELD_NUMBER: _ClassVar[int]
    stiffness: _containers.RepeatedScalarFieldContainer[float]
    damping: _containers.RepeatedScalarFieldContainer[float]
    damping_ratio: float
    inertia_shaping: bool
    inertia: _containers.RepeatedScalarFieldContainer[float]
    geometric_stiffness: bool
    variable: bool
    nullspace: NullSpace
    no_coriolis: bool
    acceleration_feedforward: bool
    def __init__(self, stiffness: _Optional[_Iterable[float]] = ..., damping: _Optional[_Iterable[float]] = ..., damping_ratio: _Optional[float] = ..., inertia_shaping: _Optional[bool] = ..., inertia: _Optional[_Iterable[float]] = ..., geometric_stiffness: _Optional[bool] = ..., variable: _Optional[bool] = ..., nullspace: _Optional[_Union[NullSpace, _Mapping]] = ..., no_coriolis: _Optional[bool] = ..., acceleration_feedforward: _Optional[bool] = ...) -> None: ...

class GuideMode(_message.Message):
    __slots__ = ("damping",)
    DAMPING_FIELD_NUMBER: _ClassVar[int]
    damping: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, damping: _Optional[_Iterable[float]] = ...) -> None: ...

class TorquePassThrough(_message.Message):
    __slots__ = ("tau",)
    TAU_FIELD_NUMBER: _ClassVar[int]
    tau: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, tau: _Optional[_Iterable[float]] = ...) -> None: ...

class LearnedImpedance(_message.Message):
    __slots__ = ("model", "rotational_stiffness", "damping_ratio", "nullspace", "disable_stability_guard")
    MODEL_FIELD_NUMBER: _ClassVar[int]
    ROTATIONAL_STIFFNESS_FIELD_NUMBER: _ClassVar[int]
    DAMPING_RATIO_FIELD_NUMBER: _ClassVar[int]
    NULLSPACE_FIELD_NUMBER: _ClassVar[int]
    DISABLE_STABILITY_GUARD_FIELD_NUMBER: _ClassVar[int]
    model: _model_pb2.ImpedanceModel
    rotational_stiffness: _containers.RepeatedScalarFieldContainer[float]
    damping_ratio: float
    nullspace: NullSpace
    disable_stability_guard: bool
    def __init__(self, model: _Optional[_Union[_model_pb2.ImpedanceModel, _Mapping]] = ..., rotational_stiffness: _Optional[_Iterable[float]] = ..., damping_ratio: _Optional[float] = ..., nullspace: _Optional[_Union[NullSpace, _Mapping]] = ..., disable_stability_guard: _Optional[bool] = ...) -> None: ...

class TimeLimit(_message.Message):
    __slots__ = ("seconds", "buffer_s")
    SECONDS_FIELD_NUMBER: _ClassVar[int]
    BUFFER_S_FIELD_NUMBER: _ClassVar[int]
    seconds: float
    buffer_s: float
    def __init__(self, seconds: _Optional[float] = ..., buffer_s: _Optional[float] = ...) -> None: ...

class FinalJoints(_message.Message):
    __slots__ = ("q", "position_tolerance", "velocity_tolerance")
    Q_FIELD_NUMBER: _ClassVar[int]
    POSITION_TOLERANCE_FIELD_NUMBER: _ClassVar[int]
    VELOCITY_TOLERANCE_FIELD_NUMBER: _ClassVar[int]
    q: _containers.RepeatedScalarFieldContainer[float]
    position_tolerance: float
    velocity_tolerance: float
    def __init__(self, q: _Optional[_Iterable[float]] = ..., position_tolerance: _Optional[float] = ..., velocity_tolerance: _Optional[float] = ...) -> None: ...

class FinalPose(_message.Message):
    __slots__ = ("pose", "position_tolerance", "rotation_tolerance", "velocity_tolerance")
    POSE_FIELD_NUMBER: _ClassVar[int]
    POSITION_TOLERANCE_FIELD_NUMBER: _ClassVar[int]
    ROTATION_TOLERANCE_FIELD_NUMBER: _ClassVar[int]
    VELOCITY_TOLERANCE_FIELD_NUMBER: _ClassVar[int]
    pose: _common_pb2.Pose
    position_tolerance: float
    rotation_tolerance: float
    velocity_tolerance: float
    def __init__(self, pose: _Optional[_Union[_common_pb2.Pose, _Mapping]] = ..., position_tolerance: _Optional[float] = ..., rotation_tolerance: _Optional[float] = ..., velocity_tolerance: _Optional[float] = ...) -> None: ...

class Contact(_message.Message):
    __slots__ = ("wrench", "torque")
    WRENCH_FIELD_NUMBER: _ClassVar[int]
    TORQUE_FIELD_NUMBER: _ClassVar[int]
    wrench: _containers.RepeatedScalarFieldContainer[float]
    torque: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, wrench: _Optional[_Iterable[float]] = ..., torque: _Optional[_Iterable[float]] = ...) -> None: ...

class StreamTimeout(_message.Message):
    __slots__ = ("timeout_s",)
    TIMEOUT_S_FIELD_NUMBER: _ClassVar[int]
    timeout_s: float
    def __init__(self, timeout_s: _Optional[float] = ...) -> None: ...

class VirtualWalls(_message.Message):
    __slots__ = ("lower", "upper", "include_links", "lookahead_s")
    LOWER_FIELD_NUMBER: _ClassVar[int]
    UPPER_FIELD_NUMBER: _ClassVar[int]
    INCLUDE_LINKS_FIELD_NUMBER: _ClassVar[int]
    LOOKAHEAD_S_FIELD_NUMBER: _ClassVar[int]
    lower: _containers.RepeatedScalarFieldContainer[float]
    upper: _containers.RepeatedScalarFieldContainer[float]
    include_links: bool
    lookahead_s: float
    def __init__(self, lower: _Optional[_Iterable[float]] = ..., upper: _Optional[_Iterable[float]] = ..., include_links: _Optional[bool] = ..., lookahead_s: _Optional[float] = ...) -> None: ...

class TerminationList(_message.Message):
    __slots__ = ("items",)
    ITEMS_FIELD_NUMBER: _ClassVar[int]
    items: _containers.RepeatedCompositeFieldContainer[Termination]
    def __init__(self, items: _Optional[_Iterable[_Union[Termination, _Mapping]]] = ...) -> None: ...

class Termination(_message.Message):
    __slots__ = ("any", "all", "time", "final_joints", "final_pose", "contact", "stream_timeout", "walls", "custom")
    ANY_FIELD_NUMBER: _ClassVar[int]
    ALL_FIELD_NUMBER: _ClassVar[int]
    TIME_FIELD_NUMBER: _ClassVar[int]
    FINAL_JOINTS_FIELD_NUMBER: _ClassVar[int]
    FINAL_POSE_FIELD_NUMBER: _ClassVar[int]
    CONTACT_FIELD_NUMBER: _ClassVar[int]
    STREAM_TIMEOUT_FIELD_NUMBER: _ClassVar[int]
    WALLS_FIELD_NUMBER: _ClassVar[int]
    CUSTOM_FIELD_NUMBER: _ClassVar[int]
    any: TerminationList
    all: TerminationList
    time: TimeLimit
    final_joints: FinalJoints
    final_pose: FinalPose
    contact: Contact
    stream_timeout: StreamTimeout
    walls: VirtualWalls
    custom: _any_pb2.Any
    def __init__(self, any: _Optional[_Union[TerminationList, _Mapping]] = ..., all: _Optional[_Union[TerminationList, _Mapping]] = ..., time: _Optional[_Union[TimeLimit, _Mapping]] = ..., final_joints: _Optional[_Union[FinalJoints, _Mapping]] = ..., final_pose: _Optional[_Union[FinalPose, _Mapping]] = ..., contact: _Optional[_Union[Contact, _Mapping]] = ..., stream_timeout: _Optional[_Union[StreamTimeout, _Mapping]] = ..., walls: _Optional[_Union[VirtualWalls, _Mapping]] = ..., custom: _Optional[_Union[_any_pb2.Any, _Mapping]] = ...) -> None: ...

class SkillRequest(_message.Message):
    __slots__ = ("protocol_version", "name", "min_jerk_joints", "min_jerk_pose", "linear_pose", "relative_pose", "pose_stream", "joint_stream", "pose_playback", "hold", "custom_trajectory", "joint_impedance", "cartesian_impedance", "guide_mode", "torque", "learned_impedance", "custom_controller", "termination")
    PROTOCOL_VERSION_FIELD_NUMBER: _ClassVar[int]
    NAME_FIELD_NUMBER: _ClassVar[int]
    MIN_JERK_JOINTS_FIELD_NUMBER: _ClassVar[int]
    MIN_JERK_POSE_FIELD_NUMBER: _ClassVar[int]
    LINEAR_POSE_FIELD_NUMBER: _ClassVar[int]
    RELATIVE_POSE_FIELD_NUMBER: _ClassVar[int]
    POSE_STREAM_FIELD_NUMBER: _ClassVar[int]
    JOINT_STREAM_FIELD_NUMBER: _ClassVar[int]
    POSE_PLAYBACK_FIELD_NUMBER: _ClassVar[int]
    HOLD_FIELD_NUMBER: _ClassVar[int]
    CUSTOM_TRAJECTORY_FIELD_NUMBER: _ClassVar[int]
    JOINT_IMPEDANCE_FIELD_NUMBER: _ClassVar[int]
    CARTESIAN_IMPEDANCE_FIELD_NUMBER: _ClassVar[int]
    GUIDE_MODE_FIELD_NUMBER: _ClassVar[int]
    TORQUE_FIELD_NUMBER: _ClassVar[int]
    LEARNED_IMPEDANCE_FIELD_NUMBER: _ClassVar[int]
    CUSTOM_CONTROLLER_FIELD_NUMBER: _ClassVar[int]
    TERMINATION_FIELD_NUMBER: _ClassVar[int]
    protocol_version: int
    name: str
    min_jerk_joints: MinJerkJoints
    min_jerk_pose: MinJerkPose
    linear_pose: LinearPose
    relative_pose: RelativePose
    pose_stream: PoseStream
    joint_stream: JointStream
    pose_playback: PosePlayback
    hold: Hold
    custom_trajectory: _any_pb2.Any
    joint_impedance: JointImpedance
    cartesian_impedance: CartesianImpedance
    guide_mode: GuideMode
    torque: TorquePassThrough
    learned_impedance: LearnedImpedance
    custom_controller: _any_pb2.Any
    termination: Termination
    def __init__(self, protocol_version: _Optional[int] = ..., name: _Optional[str] = ..., min_jerk_joints: _Optional[_Union[MinJerkJoints, _Mapping]] = ..., min_jerk_pose: _Optional[_Union[MinJerkPose, _Mapping]] = ..., linear_pose: _Optional[_Union[LinearPose, _Mapping]] = ..., relative_pose: _Optional[_Union[RelativePose, _Mapping]] = ..., pose_stream: _Optional[_Union[PoseStream, _Mapping]] = ..., joint_stream: _Optional[_Union[JointStream, _Mapping]] = ..., pose_playback: _Optional[_Union[PosePlayback, _Mapping]] = ..., hold: _Optional[_Union[Hold, _Mapping]] = ..., custom_trajectory: _Optional[_Union[_any_pb2.Any, _Mapping]] = ..., joint_impedance: _Optional[_Union[JointImpedance, _Mapping]] = ..., cartesian_impedance: _Optional[_Union[CartesianImpedance, _Mapping]] = ..., guide_mode: _Optional[_Union[GuideMode, _Mapping]] = ..., torque: _Optional[_Union[TorquePassThrough, _Mapping]] = ..., learned_impedance: _Optional[_Union[LearnedImpedance, _Mapping]] = ..., custom_controller: _Optional[_Union[_any_pb2.Any, _Mapping]] = ..., termination: _Optional[_Union[Termination, _Mapping]] = ...) -> None: ...

class StopSkill(_message.Message):
    __slots__ = ("skill_id",)
    SKILL_ID_FIELD_NUMBER: _ClassVar[int]
    skill_id: int
    def __init__(self, skill_id: _Optional[int] = ...) -> None: ...

class SkillCommand(_message.Message):
    __slots__ = ("protocol_version", "start", "stop")
    PROTOCOL_VERSION_FIELD_NUMBER: _ClassVar[int]
    START_FIELD_NUMBER: _ClassVar[int]
    STOP_FIELD_NUMBER: _ClassVar[int]
    protocol_version: int
    start: SkillRequest
    stop: StopSkill
    def __init__(self, protocol_version: _Optional[int] = ..., start: _Optional[_Union[SkillRequest, _Mapping]] = ..., stop: _Optional[_Union[StopSkill, _Mapping]] = ...) -> None: ...

class SkillReply(_message.Message):
    __slots__ = ("protocol_version", "skill_id")
    PROTOCOL_VERSION_FIELD_NUMBER: _ClassVar[int]
    SKILL_ID_FIELD_NUMBER: _ClassVar[int]
    protocol_version: int
    skill_id: int
    def __init__(self, protocol_version: _Optional[int] = ..., skill_id: _Optional[int] = ...) -> None: ...

class SkillStatus(_message.Message):
    __slots__ = ("skill_id", "name", "state", "reason", "detail", "start_seq", "end_seq", "time")
    SKILL_ID_FIELD_NUMBER: _ClassVar[int]
    NAME_FIELD_NUMBER: _ClassVar[int]
    STATE_FIELD_NUMBER: _ClassVar[int]
    REASON_FIELD_NUMBER: _ClassVar[int]
    DETAIL_FIELD_NUMBER: _ClassVar[int]
    START_SEQ_FIELD_NUMBER: _ClassVar[int]
    END_SEQ_FIELD_NUMBER: _ClassVar[int]
    TIME_FIELD_NUMBER: _ClassVar[int]
    skill_id: int
    name: str
    state: _common_pb2.SkillState
    reason: _common_pb2.TerminationReason
    detail: str
    start_seq: int
    end_seq: int
    time: float
    def __init__(self, skill_id: _Optional[int] = ..., name: _Optional[str] = ..., state: _Optional[_Union[_common_pb2.SkillState, str]] = ..., reason: _Optional[_Union[_common_pb2.TerminationReason, str]] = ..., detail: _Optional[str] = ..., start_seq: _Optional[int] = ..., end_seq: _Optional[int] = ..., time: _Optional[float] = ...) -> None: ...

class StreamNotice(_message.Message):
    __slots__ = ("skill_id", "sender", "seq", "field", "reason", "refused_total")
    SKILL_ID_FIELD_NUMBER: _ClassVar[int]
    SENDER_FIELD_NUMBER: _ClassVar[int]
    SEQ_FIELD_NUMBER: _ClassVar[int]
    FIELD_FIELD_NUMBER: _ClassVar[int]
    REASON_FIELD_NUMBER: _ClassVar[int]
    REFUSED_TOTAL_FIELD_NUMBER: _ClassVar[int]
    skill_id: int
    sender: int
    seq: int
    field: str
    reason: str
    refused_total: int
    def __init__(self, skill_id: _Optional[int] = ..., sender: _Optional[int] = ..., seq: _Optional[int] = ..., field: _Optional[str] = ..., reason: _Optional[str] = ..., refused_total: _Optional[int] = ...) -> None: ...

class SkillAccepted(_message.Message):
    __slots__ = ("skill_id", "request", "wall_time")
    SKILL_ID_FIELD_NUMBER: _ClassVar[int]
    REQUEST_FIELD_NUMBER: _ClassVar[int]
    WALL_TIME_FIELD_NUMBER: _ClassVar[int]
    skill_id: int
    request: SkillRequest
    wall_time: float
    def __init__(self, skill_id: _Optional[int] = ..., request: _Optional[_Union[SkillRequest, _Mapping]] = ..., wall_time: _Optional[float] = ...) -> None: ...

class StatusUpdate(_message.Message):
    __slots__ = ("protocol_version", "skill", "stream", "server_error", "accepted", "lease")
    PROTOCOL_VERSION_FIELD_NUMBER: _ClassVar[int]
    SKILL_FIELD_NUMBER: _ClassVar[int]
    STREAM_FIELD_NUMBER: _ClassVar[int]
    SERVER_ERROR_FIELD_NUMBER: _ClassVar[int]
    ACCEPTED_FIELD_NUMBER: _ClassVar[int]
    LEASE_FIELD_NUMBER: _ClassVar[int]
    protocol_version: int
    skill: SkillStatus
    stream: StreamNotice
    server_error: str
    accepted: SkillAccepted
    lease: _lease_pb2.LeaseStatus
    def __init__(self, protocol_version: _Optional[int] = ..., skill: _Optional[_Union[SkillStatus, _Mapping]] = ..., stream: _Optional[_Union[StreamNotice, _Mapping]] = ..., server_error: _Optional[str] = ..., accepted: _Optional[_Union[SkillAccepted, _Mapping]] = ..., lease: _Optional[_Union[_lease_pb2.LeaseStatus, _Mapping]] = ...) -> None: ...
