"""A learned residual on the learned stiffness (``ResidualPolicy`` in model.proto): the policy that RL
trained on top of the imitation model, evaluated in the tick after it.

``a = clip(layers(z), -action_clip, action_clip)`` for the 18 features and the phase (the skill's time
over ``phase_duration_s``, at most 1), the last layer the identity or tanh (a policy that squashes its
actions), ``k = k_model * exp(log_range * a[:3])``; with ``offset_range`` (VICES's pose offset) the
network gives three more outputs, and ``offset_range * a[3:]`` [m], at most ``offset_max`` where that
is set, is added to the desired position. Checked once, when the skill is built; evaluated in one
compiled kernel (:func:`vilc.server.kernels.mlp.residual`), or in numpy on the reference path, float64,
on preallocated buffers.
"""

from __future__ import annotations

import numpy as np
from vilc.protocol import limits, model_pb2
from vilc.server import kernels
from vilc.server.errors import Refusal
from vilc.server.skills import validate as v
from vilc.server.skills.control.learned import check_layers

N_INPUTS = 19  # the 18 features and the phase
_ACT = {model_pb2.ACTIVATION_IDENTITY: "identity", model_pb2.ACTIVATION_RELU: "relu",
        model_pb2.ACTIVATION_TANH: "tanh"}


class Residual:
    """A checked dense network 19 → 3 (or 6, with a pose offset) and its scaling; ``scale(k, features,
    t)`` rescales k in place and leaves the pose offset in ``offset`` (None without one)."""

    def __init__(self, m: model_pb2.ResidualPolicy) -> None:
        f = "model.residual"
        self.mean = v.vector(f"{f}.input_mean", m.input_mean, N_INPUTS)
        std = v.vector(f"{f}.input_std", m.input_std, N_INPUTS)
        bad = np.flatnonzero(~(std > 0))
        if bad.size:
            raise Refusal(f"{f}.input_std[{bad[0]}]", f"{std[bad[0]]} is not a positive spread")
        self.inv_std = 1.0 / std
        self.clip = v.non_negative(f"{f}.input_clip", m.input_clip)
        for name in ("action_clip", "log_range", "phase_duration_s"):
            value = v.finite_number(f"{f}.{name}", getattr(m, name))
            if not value > 0:
                raise Refusal(f"{f}.{name}", f"{value} must be positive")
        if m.log_range > np.log(limits.MAX_IMPEDANCE):
            raise Refusal(f"{f}.log_range", f"{m.log_range} would scale the stiffness by more than "
                                            f"{limits.MAX_IMPEDANCE:g}")
        self.action_clip, self.log_range, self.phase_s = m.action_clip, m.log_range, m.phase_duration_s
        if not 1 <= len(m.layers) <= limits.MAX_MODEL_LAYERS:
            raise Refusal(f"{f}.layers", f"has {len(m.layers)} layers; allowed 1..{limits.MAX_MODEL_LAYERS}")
        self.W, self.b, self.act = check_layers(f"{f}.layers", m.layers, N_INPUTS, _ACT)
        self.offset_range = None
        if len(m.offset_range):
            self.offset_range = v.vector(f"{f}.offset_range", m.offset_range, 3, lower=0.0,
                                         upper=limits.MAX_POSE_OFFSET_M / m.action_clip)
        self.offset_max = np.full(3, np.inf)
        if len(m.offset_max):
            if self.offset_range is None:
                raise Refusal(f"{f}.offset_max", "bounds an offset the residual does not give: set offset_range too")
            self.offset_max = v.vector(f"{f}.offset_max", m.offset_max, 3, upper=limits.MAX_POSE_OFFSET_M)
            low = -self.offset_range * m.action_clip
            bad = np.flatnonzero(self.offset_max < low)
            if bad.size:
                i = bad[0]
                raise Refusal(f"{f}.offset_max[{i}]", f"{self.offset_max[i]} is below the offset's whole range "
                                                      f"(down to {low[i]:g} m): the offset would be a constant")
        width = self.W[-1].shape[0]
        want = 3 if self.offset_range is None else 6
        if width != want:
            what = "3 log-factors (x, y, z)" if want == 3 else "3 log-factors and, with offset_range, 3 offsets"
            raise Refusal(f"{f}.layers[{len(m.layers) - 1}].out_features", f"is {width}; the residual gives {what}")
        if self.act[-1] not in ("identity", "tanh"):
            raise Refusal(f"{f}.layers[{len(m.layers) - 1}].activation", "the last layer must be the identity or "
                                                                        "tanh (its output is clipped and scaled)")
        self._x = np.zeros(N_INPUTS)
        self._h = [np.zeros(W.shape[0]) for W in self.W]
        self._shift = -self.mean * self.inv_std
        self.a = self._h[-1]
        self._log_factors = self.a[:3]
        self.offset = None if self.offset_range is None else np.zeros(3)
        self._fast = kernels.compiled()
        if self._fast:  # the whole residual in one kernel call
            from vilc.server.kernels import mlp as kmlp

            self._kernel = kmlp.residual
            self._packed = kmlp.pack([np.hstack([W, b[:, None]]) for W, b in zip(self.W, self.b)], self.act)
            self._offset_range = np.zeros(3) if self.offset_range is None else self.offset_range
            self._offset = np.zeros(3) if self.offset is None else self.offset

    def action(self, features: np.ndarray, t: float) -> np.ndarray:
        """The clipped action (3,) or (6,) for features (18,) at skill time ``t`` [s] (a reused buffer)."""
        x = self._x
        x[:18] = features
        x[18] = min(t / self.phase_s, 1.0)
        x *= self.inv_std
        x += self._shift
        if self.clip > 0:
            np.clip(x, -self.clip, self.clip, out=x)
        for W, b, act, h in zip(self.W, self.b, self.act, self._h):
            np.dot(W, x, out=h)
            h += b
            if act == "tanh":
                np.tanh(h, out=h)
            elif act == "relu":
                np.maximum(h, 0.0, out=h)
            x = h
        np.clip(x, -self.action_clip, self.action_clip, out=x)
        return x

    def scale(self, k: np.ndarray, features: np.ndarray, t: float) -> np.ndarray:
        """k (3,) [N/m] times exp(log_range * a[:3]), in place; the pose offset [m] into ``offset``."""
        if self._fast:
            flat, table, work = self._packed
            self._kernel(features, min(t / self.phase_s, 1.0), self.inv_std, self._shift, self.clip, flat, table, work,
                         self.action_clip, self.log_range, k, self._offset_range, self.offset_max, self._offset)
            return k
        a = self.action(features, t)
        if self.offset is not None and self.offset_range is not None:
            np.multiply(self.offset_range, a[3:], out=self.offset)
            np.minimum(self.offset, self.offset_max, out=self.offset)
        a = self._log_factors
        a *= self.log_range
        np.exp(a, out=a)
        k *= a
        return k
