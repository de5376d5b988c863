"""Kernels of the learned impedance (:class:`vilc.server.skills.control.learned.MLP`): the 18 features
of the state and the dense network's forward pass, every layer in one call; and the RL residual on
its stiffness (:class:`vilc.server.skills.control.residual.Residual`), also in one call.

The network is packed once, when the skill is built: every layer's weights, with the bias as an extra
column, transposed, one after the other in one flat array; per layer (rows, columns + 1, offset,
activation code).
"""

from __future__ import annotations

import math

import numpy as np

from vilc.server.kernels.linalg import log3, matmul3, nmax, nmin
from vilc.server.kernels.registry import inline, kernel, warmer

IDENTITY, RELU, TANH, SIGMOID, ELU, SOFTPLUS = 0, 1, 2, 3, 4, 5
ACTIVATIONS = {"identity": IDENTITY, "relu": RELU, "tanh": TANH, "sigmoid": SIGMOID, "elu": ELU, "softplus": SOFTPLUS}


@kernel
def features(O_T_EE, R_ref_T, twist, wrench, R_rel, q4, f):
    """f (18,) = [p, log(R_ref^T R), twist, wrench] (model.proto); R_rel (3, 3), q4 (4,): scratch."""
    for i in range(3):
        f[i] = O_T_EE[i, 3]
    matmul3(R_ref_T, O_T_EE[:3, :3], R_rel)
    log3(R_rel, q4, f, 3)
    for i in range(6):
        f[6 + i] = twist[i]
        f[12 + i] = wrench[i]


@kernel
def forward(features, inv_std, shift, clip, Wt, layers, work, k_min, scale, k):
    """k (3,) [N/m] = k_min + scale sigmoid(network(clip((features * inv_std) + shift))). ``Wt``: each layer's
    weights with the bias as a last column, transposed (column after column), one layer after the other;
    ``layers``: int64 (L, 4) rows (rows, columns + 1, offset into Wt, activation); ``work``: (2, max width + 1)
    scratch. The last layer is a sigmoid (checked when the model was built); a NaN reaches k.

    Each output sums its products in column order, as a dot product does, but the loop runs over the
    outputs for each input, so the compiler vectorises it (a dot product's sum is a dependency chain):
    as fast as BLAS for the 256-wide layers, and no BLAS call's overhead for the small ones."""
    n0 = features.shape[0]
    x = work[0]
    for i in range(n0):
        x[i] = standardise(features[i], inv_std[i], shift[i], clip)
    h = work[chain(Wt, layers, work, n0)]  # the last layer's sigmoid, scaled: k = k_min + scale / (1 + exp(-h))
    for i in range(3):
        k[i] = scale / (math.exp(-h[i]) + 1.0) + k_min


@kernel
def residual(features, phase, inv_std, shift, clip, Wt, layers, work, action_clip, log_range, k, offset_range,
             offset_max, offset):
    """The RL residual (model.proto's ResidualPolicy) in place: a = clip(network(standardised [features
    (18,), phase]), ±action_clip), the last layer the identity or tanh; k (3,) [N/m] *= exp(log_range
    a[:3]); and with a 6-wide network, offset (3,) [m] = min(offset_range * a[3:], offset_max) (+inf: no
    bound).
    ``Wt``, ``layers``, ``work``: as :func:`forward`'s."""
    n0 = features.shape[0]
    x = work[0]
    for i in range(n0):
        x[i] = standardise(features[i], inv_std[i], shift[i], clip)
    x[n0] = standardise(phase, inv_std[n0], shift[n0], clip)
    a = work[chain(Wt, layers, work, n0 + 1)]
    last = layers.shape[0] - 1
    if layers[last, 3] != IDENTITY:  # the last layer's activation: tanh, for a policy that squashes its actions
        for i in range(layers[last, 0]):
            a[i] = activation(a[i], layers[last, 3])
    for i in range(3):
        k[i] *= math.exp(log_range * nmax(nmin(a[i], action_clip), -action_clip))
    if layers[last, 0] == 6:
        for i in range(3):
            offset[i] = nmin(offset_range[i] * nmax(nmin(a[3 + i], action_clip), -action_clip), offset_max[i])


@inline
def standardise(f, inv_std, shift, clip):
    """One input as the reference computes it: f * (1 / std) + (-mean / std), clipped when clip > 0."""
    z = f * inv_std
    z += shift
    if clip > 0:
        z = nmax(nmin(z, clip), -clip)
    return z


@inline
def chain(Wt, layers, work, width):
    """Every layer on work[0][:width]: the hidden ones' activations applied, the last one's not; the index
    of the work row that holds the output."""
    src = 0
    L = layers.shape[0]
    for layer in range(L):
        rows, cols, off, act = layers[layer, 0], layers[layer, 1], layers[layer, 2], layers[layer, 3]
        x = work[src]
        y = work[1 - src]
        x[width] = 1.0  # the bias column's input
        affine(Wt, off, rows, cols, x, y)
        if layer < L - 1:
            for r in range(rows):
                y[r] = activation(y[r], act)
        width = rows
        src = 1 - src
    return src


@inline
def affine(Wt, off, rows, cols, x, y):
    """y[:rows] = W x[:cols], W (rows, cols) stored transposed at Wt[off:]. Four columns per pass over the
    outputs (a quarter of the loads and stores of y), the sum still in column order: bit for bit the
    one-column loop."""
    for r in range(rows):
        y[r] = 0.0
    c = 0
    while c + 4 <= cols:
        x0, x1, x2, x3 = x[c], x[c + 1], x[c + 2], x[c + 3]
        b = off + c * rows
        w0, w1, w2, w3 = Wt[b:b + rows], Wt[b + rows:b + 2 * rows], Wt[b + 2 * rows:b + 3 * rows], \
            Wt[b + 3 * rows:b + 4 * rows]
        for r in range(rows):
            y[r] = (((y[r] + w0[r] * x0) + w1[r] * x1) + w2[r] * x2) + w3[r] * x3
        c += 4
    while c < cols:
        xc = x[c]
        w = Wt[off + c * rows:off + (c + 1) * rows]
        for r in range(rows):
            y[r] += w[r] * xc
        c += 1


@inline
def activation(s, act):
    """A hidden layer's activation of one value, as the reference's numpy expressions compute it."""
    if act == RELU:
        return nmax(s, 0.0)
    if act == TANH:
        return math.tanh(s)
    if act == SIGMOID:
        return 1.0 / (math.exp(-s) + 1.0)
    if act == ELU:
        return s if s > 0 else math.expm1(nmin(s, 0.0))
    if act == SOFTPLUS:  # np.logaddexp(0, s)
        if s == 0.0:
            return math.log(2.0)
        if s > 0.0:
            return s + math.log1p(math.exp(-s))
        if s < 0.0:
            return 0.0 + math.log1p(math.exp(s))
        return s
    return s


def pack(Wb: list[np.ndarray], activations: list[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(transposed weights, layer table (L, 4) int64, work (2, max width + 1)) for :func:`forward`."""
    flat = np.concatenate([w.T.ravel() for w in Wb])
    table = np.zeros((len(Wb), 4), dtype=np.int64)
    off = 0
    for i, (w, act) in enumerate(zip(Wb, activations)):
        table[i] = (w.shape[0], w.shape[1], off, ACTIVATIONS[act])
        off += w.size
    width = max(max(w.shape[0], w.shape[1]) for w in Wb)
    return flat, table, np.zeros((2, width + 1))


@warmer
def _warm() -> None:
    flat, table, work = pack([np.ones((4, 19)), np.ones((3, 5))], ["relu", "sigmoid"])
    z = np.zeros(18)
    forward(z, z + 1, z, 4.0, flat, table, work, 0.0, 1.0, np.zeros(3))
    O_T_EE = np.eye(4)
    features(O_T_EE, np.eye(3), np.zeros(6), np.zeros(6), np.zeros((3, 3)), np.zeros(4), np.zeros(18))
    flat, table, work = pack([np.ones((4, 20)), np.ones((6, 5))], ["tanh", "identity"])
    z19 = np.zeros(19)
    residual(z, 0.5, z19 + 1, z19, 5.0, flat, table, work, 1.0, 1.0, np.ones(3), np.ones(3), np.full(3, np.inf),
             np.zeros(3))
