"""Learned impedance in the loop (VILC): every tick the exported network turns the state into the
translational stiffness, which drives the variable-impedance law of :mod:`.cartesian_law`.

The network (``model.proto``) runs in numpy, float64, on preallocated buffers — no PyTorch on the
server. A model is checked once, when the skill is built: layer shapes chain from 18 inputs to 3
outputs, every number is finite, spreads are positive, the activations are known, the last one is
a sigmoid, its [k_min, k_max] lies inside the safety bounds, and the content hash matches. At run
time an output that is not finite keeps the previous stiffness and is counted (``model_output``);
the safety layer's stability guard (Theorem 1) limits how fast the learned stiffness may rise and
keeps it above the floor its condition 1 sets, unless the skill turns the guard off.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pinocchio as pin

from vilc.protocol import codec, geometry, limits, model_pb2
from vilc.server import kernels
from vilc.server.errors import Refusal
from vilc.server.skills import validate as v
from vilc.server.skills.base import Capabilities, Desired, FeedbackController, Impedance, TickContext
from vilc.server.skills.control.cartesian_impedance import CartesianLawController
from vilc.server.skills.control.cartesian_law import CartesianLaw
from vilc.server.skills.control.damping import DampingRule
from vilc.server.skills.control.offset import OffsetRamp

N_FEATURES = 18
DEFAULT_ROTATIONAL = (30.0, 30.0, 30.0)  # Table 5.1

_ACT = {
    model_pb2.ACTIVATION_IDENTITY: "identity",
    model_pb2.ACTIVATION_RELU: "relu",
    model_pb2.ACTIVATION_TANH: "tanh",
    model_pb2.ACTIVATION_SIGMOID: "sigmoid",
    model_pb2.ACTIVATION_ELU: "elu",
    model_pb2.ACTIVATION_SOFTPLUS: "softplus",
}


def check_layers(field: str, layers, n_in: int, known: dict) -> tuple[list, list, list]:
    """(weights, biases, activation names) of DenseLayer messages that chain from ``n_in`` inputs, each
    checked (shapes, unit limit, finite numbers, an activation of ``known``); refusals name ``field[i]``."""
    Ws, bs, acts = [], [], []
    width = n_in
    for i, layer in enumerate(layers):
        f = f"{field}[{i}]"
        if layer.in_features != width:
            raise Refusal(f"{f}.in_features", f"is {layer.in_features} but the previous layer gives {width}: "
                                              "the layer shapes do not chain")
        n_out = layer.out_features
        if not 1 <= n_out <= limits.MAX_MODEL_UNITS:
            raise Refusal(f"{f}.out_features", f"{n_out} is outside 1..{limits.MAX_MODEL_UNITS} (the limit)")
        if len(layer.weight) != n_out * width:
            raise Refusal(f"{f}.weight", f"has {len(layer.weight)} values; expected {n_out} x {width} = {n_out * width}")
        W = np.asarray(layer.weight, dtype=float).reshape(n_out, width)
        bad = np.flatnonzero(~np.isfinite(W.ravel()))
        if bad.size:
            raise Refusal(f"{f}.weight[{bad[0]}]", f"{W.ravel()[bad[0]]} is not finite")
        b = v.vector(f"{f}.bias", layer.bias, n_out)
        if layer.activation not in known:
            raise Refusal(f"{f}.activation", f"{layer.activation} is not a known activation; valid: "
                                             f"{', '.join(model_pb2.Activation.Name(a) for a in known)}")
        Ws.append(W)
        bs.append(b)
        acts.append(known[layer.activation])
        width = n_out
    return Ws, bs, acts


class MLP:
    """A checked, preallocated dense network: ``__call__`` reuses its buffers (no allocation per call
    beyond numpy's temporaries of the activations)."""

    def __init__(self, model: model_pb2.ImpedanceModel, k_bounds: tuple[float, float] | None = None) -> None:
        if model.content_hash and model.content_hash != codec.model_hash(model):
            raise Refusal("model.content_hash", "does not match the model's content: the model was changed after "
                                                "it was exported; export it again")
        if len(model.layers) == 0:
            raise Refusal("model.layers", "is empty")
        if len(model.layers) > limits.MAX_MODEL_LAYERS:  # it is evaluated inside the 1 ms tick
            raise Refusal("model.layers", f"has {len(model.layers)} layers; the limit is {limits.MAX_MODEL_LAYERS}")
        self.mean = v.vector("model.input_mean", model.input_mean, N_FEATURES)
        self.std = v.vector("model.input_std", model.input_std, N_FEATURES)
        bad = np.flatnonzero(~(self.std > 0))
        if bad.size:
            raise Refusal(f"model.input_std[{bad[0]}]", f"{self.std[bad[0]]} is not a positive spread")
        self.inv_std = 1.0 / self.std
        self.clip = v.non_negative("model.input_clip", model.input_clip)
        q = v.quaternion("model.orientation_reference", model.orientation_reference)
        self.R_ref = geometry.quat_to_matrix(q)
        self._R_ref_T = np.ascontiguousarray(self.R_ref.T)
        self._R_rel = np.zeros((3, 3))
        self.k_min = v.finite_number("model.k_min", model.k_min)
        self.k_max = v.finite_number("model.k_max", model.k_max)
        if not 0 <= self.k_min < self.k_max:
            raise Refusal("model.k_max", f"the output range [{self.k_min}, {self.k_max}] N/m needs 0 <= k_min < k_max")
        if k_bounds is not None and (self.k_min < k_bounds[0] or self.k_max > k_bounds[1]):
            raise Refusal("model.k_max", f"the output range [{self.k_min}, {self.k_max}] N/m is outside the server's "
                                         f"translational stiffness bounds [{k_bounds[0]}, {k_bounds[1]}] N/m")
        self.W, self.b, self.act = check_layers("model.layers", model.layers, N_FEATURES, _ACT)
        width = self.W[-1].shape[0]
        if width != 3:
            raise Refusal(f"model.layers[{len(model.layers) - 1}].out_features", f"is {width}; the model must give 3 "
                                                                                "stiffnesses (k_x, k_y, k_z)")
        if self.act[-1] != "sigmoid":
            raise Refusal(f"model.layers[{len(model.layers) - 1}].activation", "the last layer must be a sigmoid "
                                                                              "(its output is scaled into [k_min, k_max])")
        self.name = v.name("model.name", model.name)
        if len(model.input_names) not in (0, N_FEATURES):
            raise Refusal("model.input_names", f"has {len(model.input_names)} names; expected {N_FEATURES} (or none)")
        for i, text in enumerate(model.input_names):
            v.name(f"model.input_names[{i}]", text)
        # Preallocated chain. Each layer's weights carry the bias as an extra column and each buffer
        # a constant 1 in its last slot, so a layer is one matrix-vector product (plus the ReLU).
        self.Wb = [np.hstack([W, b[:, None]]) for W, b in zip(self.W, self.b)]
        self._z = np.ones(N_FEATURES + 1)
        self._zv = self._z[:N_FEATURES]
        self._h = [np.ones(W.shape[0] + 1) for W in self.W]
        self._steps = [(Wb, act, hb, hb[:-1]) for Wb, act, hb in zip(self.Wb, self.act, self._h)]
        self._last = self._steps.pop()
        # standardisation as one multiply-add, z = f * (1 / std) - mean / std
        self._shift = -self.mean * self.inv_std
        # the last layer negated: the sigmoid's exp(-h) becomes exp(h') without a negation per call
        self._last_negated = -self._last[0]
        self.features = np.zeros(N_FEATURES)
        self.k = np.zeros(3)
        self._scale = self.k_max - self.k_min
        self._fast = kernels.compiled()
        if self._fast:  # the whole chain in one kernel call (vilc.server.kernels.mlp)
            from vilc.server.kernels import mlp as kmlp

            self._k = kmlp
            self._flat, self._table, self._work = kmlp.pack(self.Wb, self.act)
            self._q4 = np.zeros(4)
        # an RL policy's residual on this model's stiffness (vilc rl), evaluated after it
        self.residual = None
        if model.HasField("residual"):
            from vilc.server.skills.control.residual import Residual

            self.residual = Residual(model.residual)

    def __call__(self, features: np.ndarray) -> np.ndarray:
        """Stiffness (3,) [N/m] for features (18,). The returned array is reused by the next call.

        Written for a 1 kHz tick: the cost of a small network is the number of numpy calls, not the
        arithmetic, so every step is one in-place call on a preallocated buffer.
        """
        if self._fast:
            self._k.forward(np.asarray(features, dtype=float), self.inv_std, self._shift, self.clip, self._flat, self._table, self._work,
                            self.k_min, self._scale, self.k)
            return self.k
        z = self._zv
        np.multiply(features, self.inv_std, out=z)
        z += self._shift
        if self.clip > 0:
            np.minimum(z, self.clip, out=z)
            np.maximum(z, -self.clip, out=z)
        x = self._z
        for Wb, act, hb, h in self._steps:
            np.dot(Wb, x, out=h)
            if act == "relu":
                np.maximum(h, 0.0, out=h)
            elif act == "tanh":
                np.tanh(h, out=h)
            elif act == "sigmoid":
                np.negative(h, out=h)
                np.exp(h, out=h)
                h += 1.0
                np.reciprocal(h, out=h)
            elif act == "elu":
                np.copyto(h, np.where(h > 0, h, np.expm1(np.minimum(h, 0.0))))
            elif act == "softplus":
                np.copyto(h, np.logaddexp(0.0, h))
            x = hb
        h = self._last[3]  # the sigmoid, scaled into [k_min, k_max]: k = k_min + s / (1 + exp(-h))
        np.dot(self._last_negated, x, out=h)
        np.exp(h, out=h)
        h += 1.0
        k = self.k
        np.divide(self._scale, h, out=k)
        k += self.k_min
        return k

    def features_of(self, O_T_EE: np.ndarray, twist: np.ndarray, wrench: np.ndarray) -> np.ndarray:
        """The 18 inputs (model.proto), the same definition as vilc.protocol.geometry.impedance_features."""
        f = self.features
        if self._fast:
            self._k.features(O_T_EE, self._R_ref_T, twist, wrench, self._R_rel, self._q4, f)
            return f
        f[:3] = O_T_EE[:3, 3]
        np.dot(self._R_ref_T, O_T_EE[:3, :3], out=self._R_rel)
        f[3:6] = pin.log3(self._R_rel)  # = geometry.rotation_log_one, in C++
        f[6:12] = twist
        f[12:18] = wrench
        return f


class LearnedImpedance(CartesianLawController):
    def __init__(self, mlp: MLP, rotational: np.ndarray, rule: DampingRule, law: CartesianLaw, guard: bool,
                 offset: OffsetRamp | None = None) -> None:
        self.mlp = mlp
        self.rotational = np.asarray(rotational, float)
        self.rule = rule
        self.law = law
        self.guard = guard
        # its stiffness varies while it runs: the stability guard applies unless the skill turned it off
        self.caps = Capabilities(cartesian=True, varying=guard, guarded=guard, model_timing=True)
        self.k = np.full(3, 0.5 * (mlp.k_min + mlp.k_max))
        self.model_ns = 0
        self.non_finite = 0
        has_offset = mlp.residual is not None and mlp.residual.offset is not None
        self.offset = np.zeros(3) if has_offset else None  # [m] the residual's last finite pose offset ...
        self.ramp = (offset or OffsetRamp.default()) if has_offset else None  # ... followed at a bounded speed

    def impedance(self, ctx: TickContext, desired: Desired, out: Impedance) -> None:
        t0 = time.perf_counter_ns()
        s = ctx.state
        features = self.mlp.features_of(s.O_T_EE, ctx.model.twist, s.O_F_ext_hat_K)
        k = self.mlp(features)
        residual = self.mlp.residual
        if residual is not None:
            residual.scale(k, features, ctx.t)
        out.model_fault = not math.isfinite(k[0] + k[1] + k[2])  # NaN or inf anywhere makes the sum so
        if out.model_fault:  # keep the previous stiffness (and offset); the engine counts it (model_output)
            self.non_finite += 1
        else:
            self.k[:] = k
            if self.offset is not None and residual is not None and residual.offset is not None:  # one action
                self.offset[:] = residual.offset
        if self.offset is not None and self.ramp is not None:  # a policy's pose offset (VICES) on the target
            desired.position += self.ramp.follow(self.offset)
        self.model_ns = time.perf_counter_ns() - t0
        out.K[:] = 0.0
        out.K[0, 0], out.K[1, 1], out.K[2, 2] = self.k
        out.K[3, 3], out.K[4, 4], out.K[5, 5] = self.rotational
        out.diagonal = True
        self.rule.prepare(ctx, out)
        out.K_q[:] = 0.0
        out.D_q[:] = 0.0


def build_learned(m, ctx) -> FeedbackController:
    """From a ``LearnedImpedance`` message (skill.proto)."""
    from vilc.server.skills.build import damping_rule, max_pose_error, nullspace_params, offset_ramp

    if not m.HasField("model"):
        raise Refusal("model", "is missing: export a trained model (vilc.client.learning.export) into this field")
    lo, hi = ctx.config.safety.stiffness_translational
    try:
        mlp = MLP(m.model, (lo, hi))
    except Refusal as r:
        raise r if r.field.startswith("model") else r.within("model")
    rot = (v.vector("rotational_stiffness", m.rotational_stiffness, 3, lower=0.0, upper=limits.MAX_IMPEDANCE)
           if len(m.rotational_stiffness) else np.array(DEFAULT_ROTATIONAL))
    rule = damping_rule(None, [], m.damping_ratio if m.HasField("damping_ratio") else None)
    q_null, k_null, d_null = nullspace_params(m.nullspace, ctx)
    law = CartesianLaw(q_null=q_null, K_null=k_null, D_null=d_null, max_error=max_pose_error(ctx))
    return LearnedImpedance(mlp, rot, rule, law, guard=not m.disable_stability_guard, offset=offset_ramp(ctx))
