"""Kernels of the impedance path: the safety layer's stiffness and damping bounds and Theorem 1's guard
(:class:`vilc.server.safety.Safety`), and the damping rules' diagonal cases
(:class:`vilc.server.skills.control.damping.DampingRule`); a full (non-diagonal) matrix's eigenvalue clip and
square root, by Jacobi rotations (the callers still decompose once per new value, a stream message, not
once per tick)."""

from __future__ import annotations

import math

import numpy as np

from vilc.server.kernels.linalg import eigh_jacobi, nclip, nmax, reconstruct
from vilc.server.kernels.registry import kernel, warmer

#: bits of limit_stiffness's result
BOUND, FLOOR, RISE = 1, 2, 4


@kernel
def limit_stiffness(K, diagonal, k_lo, k_hi, floor_on, rise_on, K_prev, zeta, mass, alpha, dt, rise_floor):
    """In place on K (6, 6): the diagonal's bounds [k_lo, k_hi] (a diagonal K; a full one's blocks were
    clipped before), condition 1's floor alpha² m / (4 zeta²) on the translational axes (``floor_on``),
    and the rise-rate limit against K_prev (``rise_on``). K_prev becomes K. Returns BOUND | FLOOR | RISE."""
    hit = 0
    if diagonal:
        out = False
        for i in range(6):
            if K[i, i] < k_lo[i] or K[i, i] > k_hi[i]:
                out = True
        if out:
            hit |= BOUND
            for i in range(6):
                K[i, i] = nclip(K[i, i], k_lo[i], k_hi[i])
    if floor_on:
        low = False
        for i in range(3):
            if K[i, i] < alpha**2 * mass[i] / (4.0 * zeta[i] ** 2):
                low = True
        if low:
            hit |= FLOOR
            for i in range(3):
                f = alpha**2 * mass[i] / (4.0 * zeta[i] ** 2)
                if f > K[i, i]:  # Python's max(k, f): k unless f is larger
                    K[i, i] = f
    if rise_on:
        rising = False
        for i in range(6):
            if not (K[i, i] - K_prev[i, i] <= 0.0):
                rising = True
        if rising:
            over = False
            s = 1.0
            for i in range(6):
                rise = K[i, i] - K_prev[i, i]
                sk = math.sqrt(nmax(K_prev[i, i], rise_floor))
                allowed = 2.0 * alpha * sk**3 / (sk + zeta[i] * alpha * math.sqrt(mass[i])) * dt
                if rise > allowed:
                    over = True
                    if diagonal:
                        K[i, i] = K_prev[i, i] + allowed
                    else:
                        a = allowed / nmax(rise, 1e-12)
                        if not a >= s:  # np.min: NaN wins
                            s = a
            if over:
                hit |= RISE
                if not diagonal:
                    for i in range(6):
                        for j in range(6):
                            K[i, j] = K_prev[i, j] + s * (K[i, j] - K_prev[i, j])
    for i in range(6):
        for j in range(6):
            K_prev[i, j] = K[i, j]
    return hit


@kernel
def limit_damping_diagonal(D, diagonal, d_lo, d_hi):
    """The bounds [d_lo, d_hi] on a diagonal damping's diagonal, in place. Returns 1 if clipped, 0 if not,
    -1 if D is not diagonal (its blocks' eigenvalues must be clipped instead)."""
    if not diagonal:
        for i in range(6):
            for j in range(6):
                if i != j and D[i, j] != 0.0:
                    return -1
    out = False
    for i in range(6):
        if D[i, i] < d_lo[i] or D[i, i] > d_hi[i]:
            out = True
    if not out:
        return 0
    for i in range(6):
        D[i, i] = nclip(D[i, i], d_lo[i], d_hi[i])
    return 1


@kernel
def diagonal_damping(K, D, ratio, zeta, lam):
    """D = diag(2 zeta sqrt(max(k, 0) lambda)) (``ratio``) or diag(2 sqrt(max(k, 0))), k = diag(K)."""
    for i in range(6):
        for j in range(6):
            D[i, j] = 0.0
    for i in range(6):
        k = nmax(K[i, i], 0.0)
        D[i, i] = 2.0 * zeta * math.sqrt(k * lam[i]) if ratio else 2.0 * math.sqrt(k)


@kernel
def clip_eigenvalues(block, lo, hi, out, w, V, B):
    """out = V clip(w, lo, hi) V^T for the symmetric ``block`` = V diag(w) V^T; True if any eigenvalue was
    outside [lo, hi] (``out`` is written only then). w (n,), V, B (n, n): scratch."""
    eigh_jacobi(block, w, V, B)
    hit = False
    for i in range(w.shape[0]):
        if not (w[i] >= lo and w[i] <= hi):
            hit = True
    if hit:
        for i in range(w.shape[0]):
            w[i] = nclip(w[i], lo, hi)
        reconstruct(V, w, out)
    return hit


@kernel
def sqrt_damping(K, D, w, V, B):
    """D = 2 K^(1/2) = V diag(2 sqrt(max(w, 0))) V^T for the symmetric K; w (n,), V, B (n, n): scratch."""
    eigh_jacobi(K, w, V, B)
    for i in range(w.shape[0]):
        w[i] = 2.0 * math.sqrt(nmax(w[i], 0.0))
    reconstruct(V, w, D)


#: the damping rules (DampingRule.kind)
SQRT, RATIO, EXPLICIT = 0, 1, 2


@kernel
def prepare(Lambda, kind, zeta, K, D_explicit, lam, D, mass, zeta_out):
    """DampingRule.prepare: lam = diag(Lambda); per axis the (mass, zeta) of Theorem 1's bound: (1, 1) for
    the sqrt rule, (lambda, zeta) for the ratio rule; for the explicit rule D = D_explicit and zeta =
    d / (2 sqrt(max(k, 1e-9) lambda))."""
    for i in range(6):
        lam[i] = Lambda[i, i]
    if kind == EXPLICIT:
        for i in range(6):
            for j in range(6):
                D[i, j] = D_explicit[i, j]
        for i in range(6):
            mass[i] = lam[i]
            zeta_out[i] = D_explicit[i, i] / (2.0 * math.sqrt(nmax(K[i, i], 1e-9) * lam[i]))
    elif kind == RATIO:
        for i in range(6):
            mass[i] = lam[i]
            zeta_out[i] = zeta
    else:
        for i in range(6):
            mass[i] = 1.0
            zeta_out[i] = 1.0


@kernel
def target_stiffness(K_src, stiffness_d, K, K_q, D_q):
    """CartesianImpedance's K = K_src with the trajectory's own translational stiffness on the diagonal
    (unless it is NaN: none); no joint impedance."""
    for i in range(6):
        for j in range(6):
            K[i, j] = K_src[i, j]
    if not math.isnan(stiffness_d[0]):
        for i in range(3):
            K[i, i] = stiffness_d[i]
    for i in range(K_q.shape[0]):
        K_q[i] = 0.0
        D_q[i] = 0.0


@warmer
def _warm() -> None:
    K = np.eye(6)
    z = np.zeros(6)
    limit_stiffness(K, True, z, z + 1, True, True, np.eye(6), z + 1, z + 1, 20.0, 1e-3, 10.0)
    limit_damping_diagonal(K, True, z, z + 1)
    diagonal_damping(K, np.zeros((6, 6)), True, 1.0, z + 1)
    # a 3x3 block of the impedance's K or D (a strided view); the square root of the whole K
    clip_eigenvalues(K[:3, :3], 0.0, 1.0, np.zeros((3, 3)), np.zeros(3), np.zeros((3, 3)), np.zeros((3, 3)))
    sqrt_damping(K, np.zeros((6, 6)), np.zeros(6), np.zeros((6, 6)), np.zeros((6, 6)))
    prepare(K, EXPLICIT, 1.0, K, np.eye(6), np.zeros(6), np.zeros((6, 6)), np.zeros(6), np.zeros(6))
    target_stiffness(K, np.zeros(3), np.zeros((6, 6)), np.zeros(7), np.zeros(7))
