from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class Activation(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    ACTIVATION_UNSPECIFIED: _ClassVar[Activation]
    ACTIVATION_IDENTITY: _ClassVar[Activation]
    ACTIVATION_RELU: _ClassVar[Activation]
    ACTIVATION_TANH: _ClassVar[Activation]
    ACTIVATION_SIGMOID: _ClassVar[Activation]
    ACTIVATION_ELU: _ClassVar[Activation]
    ACTIVATION_SOFTPLUS: _ClassVar[Activation]
ACTIVATION_UNSPECIFIED: Activation
ACTIVATION_IDENTITY: Activation
ACTIVATION_RELU: Activation
ACTIVATION_TANH: Activation
ACTIVATION_SIGMOID: Activation
ACTIVATION_ELU: Activation
ACTIVATION_SOFTPLUS: Activation

class DenseLayer(_message.Message):
    __slots__ = ("in_features", "out_features", "weight", "bias", "activation")
    IN_FEATURES_FIELD_NUMBER: _ClassVar[int]
    OUT_FEATURES_FIELD_NUMBER: _ClassVar[int]
    WEIGHT_FIELD_NUMBER: _ClassVar[int]
    BIAS_FIELD_NUMBER: _ClassVar[int]
    ACTIVATION_FIELD_NUMBER: _ClassVar[int]
    in_features: int
    out_features: int
    weight: _containers.RepeatedScalarFieldContainer[float]
    bias: _containers.RepeatedScalarFieldContainer[float]
    activation: Activation
    def __init__(self, in_features: _Optional[int] = ..., out_features: _Optional[int] = ..., weight: _Optional[_Iterable[float]] = ..., bias: _Optional[_Iterable[float]] = ..., activation: _Optional[_Union[Activation, str]] = ...) -> None: ...

class ImpedanceModel(_message.Message):
    __slots__ = ("protocol_version", "name", "input_names", "input_mean", "input_std", "orientation_reference", "layers", "k_min", "k_max", "content_hash", "input_clip", "residual")
    PROTOCOL_VERSION_FIELD_NUMBER: _ClassVar[int]
    NAME_FIELD_NUMBER: _ClassVar[int]
    INPUT_NAMES_FIELD_NUMBER: _ClassVar[int]
    INPUT_MEAN_FIELD_NUMBER: _ClassVar[int]
    INPUT_STD_FIELD_NUMBER: _ClassVar[int]
    ORIENTATION_REFERENCE_FIELD_NUMBER: _ClassVar[int]
    LAYERS_FIELD_NUMBER: _ClassVar[int]
    K_MIN_FIELD_NUMBER: _ClassVar[int]
    K_MAX_FIELD_NUMBER: _ClassVar[int]
    CONTENT_HASH_FIELD_NUMBER: _ClassVar[int]
    INPUT_CLIP_FIELD_NUMBER: _ClassVar[int]
    RESIDUAL_FIELD_NUMBER: _ClassVar[int]
    protocol_version: int
    name: str
    input_names: _containers.RepeatedScalarFieldContainer[str]
    input_mean: _containers.RepeatedScalarFieldContainer[float]
    input_std: _containers.RepeatedScalarFieldContainer[float]
    orientation_reference: _containers.RepeatedScalarFieldContainer[float]
    layers: _containers.RepeatedCompositeFieldContainer[DenseLayer]
    k_min: float
    k_max: float
    content_hash: str
    input_clip: float
    residual: ResidualPolicy
    def __init__(self, protocol_version: _Optional[int] = ..., name: _Optional[str] = ..., input_names: _Optional[_Iterable[str]] = ..., input_mean: _Optional[_Iterable[float]] = ..., input_std: _Optional[_Iterable[float]] = ..., orientation_reference: _Optional[_Iterable[float]] = ..., layers: _Optional[_Iterable[_Union[DenseLayer, _Mapping]]] = ..., k_min: _Optional[float] = ..., k_max: _Optional[float] = ..., content_hash: _Optional[str] = ..., input_clip: _Optional[float] = ..., residual: _Optional[_Union[ResidualPolicy, _Mapping]] = ...) -> None: ...

class ResidualPolicy(_message.Message):
    __slots__ = ("input_mean", "input_std", "input_clip", "layers", "action_clip", "log_range", "phase_duration_s", "offset_range", "offset_max")
    INPUT_MEAN_FIELD_NUMBER: _ClassVar[int]
    INPUT_STD_FIELD_NUMBER: _ClassVar[int]
    INPUT_CLIP_FIELD_NUMBER: _ClassVar[int]
    LAYERS_FIELD_NUMBER: _ClassVar[int]
    ACTION_CLIP_FIELD_NUMBER: _ClassVar[int]
    LOG_RANGE_FIELD_NUMBER: _ClassVar[int]
    PHASE_DURATION_S_FIELD_NUMBER: _ClassVar[int]
    OFFSET_RANGE_FIELD_NUMBER: _ClassVar[int]
    OFFSET_MAX_FIELD_NUMBER: _ClassVar[int]
    input_mean: _containers.RepeatedScalarFieldContainer[float]
    input_std: _containers.RepeatedScalarFieldContainer[float]
    input_clip: float
    layers: _containers.RepeatedCompositeFieldContainer[DenseLayer]
    action_clip: float
    log_range: float
    phase_duration_s: float
    offset_range: _containers.RepeatedScalarFieldContainer[float]
    offset_max: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, input_mean: _Optional[_Iterable[float]] = ..., input_std: _Optional[_Iterable[float]] = ..., input_clip: _Optional[float] = ..., layers: _Optional[_Iterable[_Union[DenseLayer, _Mapping]]] = ..., action_clip: _Optional[float] = ..., log_range: _Optional[float] = ..., phase_duration_s: _Optional[float] = ..., offset_range: _Optional[_Iterable[float]] = ..., offset_max: _Optional[_Iterable[float]] = ...) -> None: ...
