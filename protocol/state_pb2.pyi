from vilc.protocol import common_pb2 as _common_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class SafetyCounters(_message.Message):
    __slots__ = ("torque_clamp", "torque_rate", "joint_position", "joint_velocity", "non_finite", "stiffness_bound", "damping_bound", "stiffness_rate", "stream_refused", "stream_superseded", "model_output", "stream_stale", "stream_jump", "stream_lead", "pose_error")
    TORQUE_CLAMP_FIELD_NUMBER: _ClassVar[int]
    TORQUE_RATE_FIELD_NUMBER: _ClassVar[int]
    JOINT_POSITION_FIELD_NUMBER: _ClassVar[int]
    JOINT_VELOCITY_FIELD_NUMBER: _ClassVar[int]
    NON_FINITE_FIELD_NUMBER: _ClassVar[int]
    STIFFNESS_BOUND_FIELD_NUMBER: _ClassVar[int]
    DAMPING_BOUND_FIELD_NUMBER: _ClassVar[int]
    STIFFNESS_RATE_FIELD_NUMBER: _ClassVar[int]
    STREAM_REFUSED_FIELD_NUMBER: _ClassVar[int]
    STREAM_SUPERSEDED_FIELD_NUMBER: _ClassVar[int]
    MODEL_OUTPUT_FIELD_NUMBER: _ClassVar[int]
    STREAM_STALE_FIELD_NUMBER: _ClassVar[int]
    STREAM_JUMP_FIELD_NUMBER: _ClassVar[int]
    STREAM_LEAD_FIELD_NUMBER: _ClassVar[int]
    POSE_ERROR_FIELD_NUMBER: _ClassVar[int]
    torque_clamp: int
    torque_rate: int
    joint_position: int
    joint_velocity: int
    non_finite: int
    stiffness_bound: int
    damping_bound: int
    stiffness_rate: int
    stream_refused: int
    stream_superseded: int
    model_output: int
    stream_stale: int
    stream_jump: int
    stream_lead: int
    pose_error: int
    def __init__(self, torque_clamp: _Optional[int] = ..., torque_rate: _Optional[int] = ..., joint_position: _Optional[int] = ..., joint_velocity: _Optional[int] = ..., non_finite: _Optional[int] = ..., stiffness_bound: _Optional[int] = ..., damping_bound: _Optional[int] = ..., stiffness_rate: _Optional[int] = ..., stream_refused: _Optional[int] = ..., stream_superseded: _Optional[int] = ..., model_output: _Optional[int] = ..., stream_stale: _Optional[int] = ..., stream_jump: _Optional[int] = ..., stream_lead: _Optional[int] = ..., pose_error: _Optional[int] = ...) -> None: ...

class State(_message.Message):
    __slots__ = ("protocol_version", "seq", "time", "wall_time", "q", "dq", "tau_J", "tau_ext_hat", "O_T_EE", "O_F_ext_hat_K", "O_dP_EE", "tau_c", "O_F_c", "O_T_EE_d", "q_d", "K", "D", "K_q", "D_q", "skill_id", "skill_state", "compute_ns", "period_ns", "backend_ns", "deadline_misses", "stream_seq", "stream_sent_time", "safety", "gripper_width", "publish_ns", "O_F_coriolis", "model_ns", "Lambda_diag")
    PROTOCOL_VERSION_FIELD_NUMBER: _ClassVar[int]
    SEQ_FIELD_NUMBER: _ClassVar[int]
    TIME_FIELD_NUMBER: _ClassVar[int]
    WALL_TIME_FIELD_NUMBER: _ClassVar[int]
    Q_FIELD_NUMBER: _ClassVar[int]
    DQ_FIELD_NUMBER: _ClassVar[int]
    TAU_J_FIELD_NUMBER: _ClassVar[int]
    TAU_EXT_HAT_FIELD_NUMBER: _ClassVar[int]
    O_T_EE_FIELD_NUMBER: _ClassVar[int]
    O_F_EXT_HAT_K_FIELD_NUMBER: _ClassVar[int]
    O_DP_EE_FIELD_NUMBER: _ClassVar[int]
    TAU_C_FIELD_NUMBER: _ClassVar[int]
    O_F_C_FIELD_NUMBER: _ClassVar[int]
    O_T_EE_D_FIELD_NUMBER: _ClassVar[int]
    Q_D_FIELD_NUMBER: _ClassVar[int]
    K_FIELD_NUMBER: _ClassVar[int]
    D_FIELD_NUMBER: _ClassVar[int]
    K_Q_FIELD_NUMBER: _ClassVar[int]
    D_Q_FIELD_NUMBER: _ClassVar[int]
    SKILL_ID_FIELD_NUMBER: _ClassVar[int]
    SKILL_STATE_FIELD_NUMBER: _ClassVar[int]
    COMPUTE_NS_FIELD_NUMBER: _ClassVar[int]
    PERIOD_NS_FIELD_NUMBER: _ClassVar[int]
    BACKEND_NS_FIELD_NUMBER: _ClassVar[int]
    DEADLINE_MISSES_FIELD_NUMBER: _ClassVar[int]
    STREAM_SEQ_FIELD_NUMBER: _ClassVar[int]
    STREAM_SENT_TIME_FIELD_NUMBER: _ClassVar[int]
    SAFETY_FIELD_NUMBER: _ClassVar[int]
    GRIPPER_WIDTH_FIELD_NUMBER: _ClassVar[int]
    PUBLISH_NS_FIELD_NUMBER: _ClassVar[int]
    O_F_CORIOLIS_FIELD_NUMBER: _ClassVar[int]
    MODEL_NS_FIELD_NUMBER: _ClassVar[int]
    LAMBDA_DIAG_FIELD_NUMBER: _ClassVar[int]
    protocol_version: int
    seq: int
    time: float
    wall_time: float
    q: _containers.RepeatedScalarFieldContainer[float]
    dq: _containers.RepeatedScalarFieldContainer[float]
    tau_J: _containers.RepeatedScalarFieldContainer[float]
    tau_ext_hat: _containers.RepeatedScalarFieldContainer[float]
    O_T_EE: _containers.RepeatedScalarFieldContainer[float]
    O_F_ext_hat_K: _containers.RepeatedScalarFieldContainer[float]
    O_dP_EE: _containers.RepeatedScalarFieldContainer[float]
    tau_c: _containers.RepeatedScalarFieldContainer[float]
    O_F_c: _containers.RepeatedScalarFieldContainer[float]
    O_T_EE_d: _containers.RepeatedScalarFieldContainer[float]
    q_d: _containers.RepeatedScalarFieldContainer[float]
    K: _containers.RepeatedScalarFieldContainer[float]
    D: _containers.RepeatedScalarFieldContainer[float]
    K_q: _containers.RepeatedScalarFieldContainer[float]
    D_q: _containers.RepeatedScalarFieldContainer[float]
    skill_id: int
    skill_state: _common_pb2.SkillState
    compute_ns: int
    period_ns: int
    backend_ns: int
    deadline_misses: int
    stream_seq: int
    stream_sent_time: float
    safety: SafetyCounters
    gripper_width: float
    publish_ns: int
    O_F_coriolis: _containers.RepeatedScalarFieldContainer[float]
    model_ns: int
    Lambda_diag: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, protocol_version: _Optional[int] = ..., seq: _Optional[int] = ..., time: _Optional[float] = ..., wall_time: _Optional[float] = ..., q: _Optional[_Iterable[float]] = ..., dq: _Optional[_Iterable[float]] = ..., tau_J: _Optional[_Iterable[float]] = ..., tau_ext_hat: _Optional[_Iterable[float]] = ..., O_T_EE: _Optional[_Iterable[float]] = ..., O_F_ext_hat_K: _Optional[_Iterable[float]] = ..., O_dP_EE: _Optional[_Iterable[float]] = ..., tau_c: _Optional[_Iterable[float]] = ..., O_F_c: _Optional[_Iterable[float]] = ..., O_T_EE_d: _Optional[_Iterable[float]] = ..., q_d: _Optional[_Iterable[float]] = ..., K: _Optional[_Iterable[float]] = ..., D: _Optional[_Iterable[float]] = ..., K_q: _Optional[_Iterable[float]] = ..., D_q: _Optional[_Iterable[float]] = ..., skill_id: _Optional[int] = ..., skill_state: _Optional[_Union[_common_pb2.SkillState, str]] = ..., compute_ns: _Optional[int] = ..., period_ns: _Optional[int] = ..., backend_ns: _Optional[int] = ..., deadline_misses: _Optional[int] = ..., stream_seq: _Optional[int] = ..., stream_sent_time: _Optional[float] = ..., safety: _Optional[_Union[SafetyCounters, _Mapping]] = ..., gripper_width: _Optional[float] = ..., publish_ns: _Optional[int] = ..., O_F_coriolis: _Optional[_Iterable[float]] = ..., model_ns: _Optional[int] = ..., Lambda_diag: _Optional[_Iterable[float]] = ...) -> None: ...

class StateBatch(_message.Message):
    __slots__ = ("protocol_version", "states")
    PROTOCOL_VERSION_FIELD_NUMBER: _ClassVar[int]
    STATES_FIELD_NUMBER: _ClassVar[int]
    protocol_version: int
    states: _containers.RepeatedCompositeFieldContainer[State]
    def __init__(self, protocol_version: _Optional[int] = ..., states: _Optional[_Iterable[_Union[State, _Mapping]]] = ...) -> None: ...

class HistoryRequest(_message.Message):
    __slots__ = ("protocol_version", "seconds", "since_seq", "until_seq")
    PROTOCOL_VERSION_FIELD_NUMBER: _ClassVar[int]
    SECONDS_FIELD_NUMBER: _ClassVar[int]
    SINCE_SEQ_FIELD_NUMBER: _ClassVar[int]
    UNTIL_SEQ_FIELD_NUMBER: _ClassVar[int]
    protocol_version: int
    seconds: float
    since_seq: int
    until_seq: int
    def __init__(self, protocol_version: _Optional[int] = ..., seconds: _Optional[float] = ..., since_seq: _Optional[int] = ..., until_seq: _Optional[int] = ...) -> None: ...
