"""The imitation model and the residual policy as numpy functions of an ``ImpedanceModel`` message
(model.proto) — the client's reference for what the server's tick evaluates, without PyTorch."""

from __future__ import annotations

import math

import numpy as np
from vilc.client.learning.dataset import FEATURE_NAMES, R_REF
from vilc.protocol import codec, geometry, model_pb2

THESIS_K = 800.0  # [N/m]
#: the RL residual scales the imitation's stiffness by exp(±LOG_RANGE): about 800 N/m, 267 .. 2400
LOG_RANGE = math.log(3.0)
#: residual inputs: the 18 features and the phase; their standardisation (the spreads of the task's
#: states: position and orientation in the cell, velocities, forces up to tens of N, the phase in [0, 1])
OBS_NAMES = (*FEATURE_NAMES, "phase")
OBS_MEAN = np.array([0.5, 0.0, 0.1, 0.0, 0.0, 0.0] + [0.0] * 12 + [0.5])
OBS_STD = np.array([0.05, 0.1, 0.05] + [0.1] * 3 + [0.1] * 3 + [0.5] * 3 + [10.0] * 3 + [1.0] * 3 + [0.3])
OBS_CLIP = 5.0


def _act(name: int, h: np.ndarray) -> np.ndarray:
    if name == model_pb2.ACTIVATION_RELU:
        return np.maximum(h, 0.0)
    if name == model_pb2.ACTIVATION_TANH:
        return np.tanh(h)
    if name == model_pb2.ACTIVATION_SIGMOID:
        return 1.0 / (1.0 + np.exp(-h))
    if name == model_pb2.ACTIVATION_IDENTITY:
        return h
    raise ValueError(f"activation {model_pb2.Activation.Name(name)} is not evaluated here")


def dense(layers, z: np.ndarray) -> np.ndarray:
    """A chain of DenseLayer messages applied to z (..., n_in)."""
    for layer in layers:
        W = np.asarray(layer.weight, float).reshape(layer.out_features, layer.in_features)
        z = _act(layer.activation, z @ W.T + np.asarray(layer.bias, float))
    return z


def imitation_stiffness(model: model_pb2.ImpedanceModel, features: np.ndarray) -> np.ndarray:
    """The model's own stiffness (..., 3) [N/m] for features (..., 18) (without its residual)."""
    z = (np.asarray(features, float) - np.asarray(model.input_mean)) / np.asarray(model.input_std)
    if model.input_clip > 0:
        z = np.clip(z, -model.input_clip, model.input_clip)
    return model.k_min + (model.k_max - model.k_min) * dense(model.layers, z)


def residual_action(res: model_pb2.ResidualPolicy, obs: np.ndarray) -> np.ndarray:
    """The residual's clipped action (..., 3), or (..., 6) with a pose offset, for observations (..., 19)."""
    z = (np.asarray(obs, float) - np.asarray(res.input_mean)) / np.asarray(res.input_std)
    if res.input_clip > 0:
        z = np.clip(z, -res.input_clip, res.input_clip)
    return np.clip(dense(res.layers, z), -res.action_clip, res.action_clip)


def stiffness(model: model_pb2.ImpedanceModel, obs: np.ndarray) -> np.ndarray:
    """What the server's tick computes (..., 3) [N/m] for observations (..., 19): the model's stiffness,
    scaled by its residual when it has one."""
    obs = np.asarray(obs, float)
    k = imitation_stiffness(model, obs[..., :18])
    if model.HasField("residual"):
        k = k * np.exp(model.residual.log_range * residual_action(model.residual, obs)[..., :3])
    return k


def action_offset(offset_m, a: np.ndarray, offset_max=None) -> np.ndarray:
    """The pose offset (..., 3) [m] of actions ``a`` (..., 3 + offset axes): their entries after the first
    three, scaled by ``offset_m`` (3,) on the axes where it is not zero, in order, and at most
    ``offset_max`` (3,) [m] where that is given (model.proto's ``offset_max``); zero on the others."""
    offset_m = np.asarray(offset_m, float)
    a = np.asarray(a, float)
    axes = np.flatnonzero(offset_m > 0)
    out = np.zeros((*a.shape[:-1], 3))
    out[..., axes] = offset_m[axes] * a[..., 3:]
    return out if offset_max is None else np.minimum(out, np.asarray(offset_max, float))


def pose_offset(model: model_pb2.ImpedanceModel, obs: np.ndarray) -> np.ndarray:
    """The pose offset (..., 3) [m] the server's tick adds to the desired position for observations
    (..., 19): zero without a residual or without its ``offset_range``."""
    obs = np.asarray(obs, float)
    if not (model.HasField("residual") and len(model.residual.offset_range)):
        return np.zeros((*obs.shape[:-1], 3))
    out = np.asarray(model.residual.offset_range) * residual_action(model.residual, obs)[..., 3:]
    return np.minimum(out, np.asarray(model.residual.offset_max)) if len(model.residual.offset_max) else out


def constant_model(k: float = THESIS_K, k_max: float = 1500.0, name: str = "constant") -> model_pb2.ImpedanceModel:
    """A model that gives ``k`` everywhere (the imitation model's answer on the thesis's demonstrations,
    which were executed at a constant 800 N/m) — for tests and for runs without demonstrations."""
    p = k / k_max
    bias = float(np.log(p / (1 - p)))
    msg = model_pb2.ImpedanceModel(
        name=name, input_names=list(FEATURE_NAMES), input_mean=[0.0] * 18, input_std=[1.0] * 18,
        orientation_reference=geometry.matrix_to_quat(R_REF).tolist(),
        layers=[model_pb2.DenseLayer(in_features=18, out_features=3, weight=[0.0] * 54, bias=[bias] * 3,
                                     activation=model_pb2.ACTIVATION_SIGMOID)], k_min=0.0, k_max=k_max)
    msg.content_hash = codec.model_hash(msg)
    return msg


def with_residual(model: model_pb2.ImpedanceModel, residual: model_pb2.ResidualPolicy,
                  name: str = "") -> model_pb2.ImpedanceModel:
    """A copy of ``model`` carrying ``residual``, re-hashed."""
    out = model_pb2.ImpedanceModel()
    out.CopyFrom(model)
    out.residual.CopyFrom(residual)
    out.name = name or f"{model.name}+rl"
    out.content_hash = codec.model_hash(out)
    return out
