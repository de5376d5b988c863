"""Kernel of :class:`vilc.server.backends.observer.MomentumObserver`: one step of the generalised-momentum
observer and the end-effector wrench through J's damped least squares."""

from __future__ import annotations

import numpy as np

from vilc.server.kernels.linalg import cho_solve_vec, cholesky, matmul, matTvec, matvec
from vilc.server.kernels.registry import kernel, warmer


@kernel
def step(M, C, g, J, dq, tau_m, gain, dt, damping, started, r, integral, p0, tau_ext_hat, F, work, JJt, L6, Jtau):
    """r = K_O (p - p0 - ∫ (tau_m + C^T dq - g + r) dt) with p = M dq (p0 = p on the first step, when
    ``started`` is False); tau_ext_hat = -r; F = (J J^T + damping I)^-1 J tau_ext_hat. (n,) vectors;
    work (2, n), JJt, L6 (6, 6), Jtau (6,) are scratch. The same order of operations as the reference.
    (Not 20 arguments: numba 0.68's dispatcher keeps 200 bytes per call of a function with exactly 20.)"""
    n = M.shape[0]
    p = work[0]
    tmp = work[1]
    matvec(M, dq, p)
    if not started:
        for i in range(n):
            p0[i] = p[i]
            integral[i] = 0.0
    matTvec(C, dq, tmp)
    for i in range(n):
        integral[i] += (((tau_m[i] + tmp[i]) - g[i]) + r[i]) * dt
        r[i] = gain * ((p[i] - p0[i]) - integral[i])
        tau_ext_hat[i] = -r[i]
    matmul(J, J.T, JJt)
    for a in range(6):
        JJt[a, a] += damping
    matvec(J, tau_ext_hat, Jtau)
    cholesky(JJt, L6)
    cho_solve_vec(L6, Jtau, F)


@warmer
def _warm() -> None:
    n = 7
    v = [np.zeros(n) for _ in range(7)]
    step(np.eye(n), np.zeros((n, n)), v[0], np.ones((6, n)), v[1], v[2], 150.0, 1e-3, 1e-4, False, v[3], v[4],
         v[5], v[6], np.zeros(6), np.zeros((2, n)), np.zeros((6, 6)), np.zeros((6, 6)), np.zeros(6))
