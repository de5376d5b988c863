"""A trained :class:`~vilc.client.learning.models.StiffnessNet` as an ``ImpedanceModel`` message:
layers, activations, input normalisation and clipping, output scaling, and a content hash the server
checks. The server runs it in numpy, without PyTorch (``learned_impedance`` controller)."""

from __future__ import annotations

import numpy as np
from torch import nn

from vilc.client.learning.dataset import FEATURE_NAMES, R_REF
from vilc.client.learning.models import StiffnessNet
from vilc.protocol import codec, geometry, model_pb2


def to_proto(net: StiffnessNet, name: str = "", r_ref: np.ndarray = R_REF) -> model_pb2.ImpedanceModel:
    """The ImpedanceModel message of ``net`` for the server's in-loop evaluation: its layers, the feature
    normalisation, the stiffness range [N/m] and ``r_ref``, the orientation reference, rotation (3, 3)."""
    layers = []
    modules = list(net.mlp)
    for i, mod in enumerate(modules):
        if not isinstance(mod, nn.Linear):
            continue
        nxt = modules[i + 1] if i + 1 < len(modules) else None
        act = model_pb2.ACTIVATION_RELU if isinstance(nxt, nn.ReLU) else model_pb2.ACTIVATION_IDENTITY
        layers.append(model_pb2.DenseLayer(
            in_features=mod.in_features, out_features=mod.out_features,
            weight=mod.weight.detach().double().numpy().ravel().tolist(),
            bias=mod.bias.detach().double().numpy().tolist(), activation=act))
    layers[-1].activation = model_pb2.ACTIVATION_SIGMOID  # forward() applies the sigmoid after the last layer
    msg = model_pb2.ImpedanceModel(
        name=name or "x".join(str(h) for h in net.hidden), input_names=list(FEATURE_NAMES),
        input_mean=net.mean.double().numpy().tolist(), input_std=net.std.double().numpy().tolist(),
        orientation_reference=geometry.matrix_to_quat(r_ref).tolist(), layers=layers,
        k_min=net.k_min, k_max=net.k_max, input_clip=net.z_clip)
    msg.content_hash = codec.model_hash(msg)
    return msg
