"""Kernels of joint impedance (:class:`vilc.server.skills.control.joint_impedance.JointImpedance`)."""

from __future__ import annotations

import math

import numpy as np

from vilc.server.kernels.registry import kernel, warmer


@kernel
def impedance(K, D, derive, M, K_q, D_q, K6, D6):
    """K_q = K; D_q = D, or 2 sqrt(k_i m_ii) with ``derive``; the Cartesian K6, D6 (6, 6) zero."""
    for i in range(K.shape[0]):
        K_q[i] = K[i]
        D_q[i] = math.sqrt(K[i] * M[i, i]) * 2.0 if derive else D[i]
    for i in range(6):
        for j in range(6):
            K6[i, j] = 0.0
            D6[i, j] = 0.0


@kernel
def torque(q_d, dq_d, ddq_d, q, dq, K_q, D_q, coriolis, M, flags, tau, wrench, coriolis_wrench):
    """tau = K_q (q_d - q) + D_q (dq_d - dq) [+ C dq: flags & 1] [+ M ddq_d: flags & 2]."""
    n = q.shape[0]
    for i in range(n):
        tau[i] = K_q[i] * (q_d[i] - q[i]) + (dq_d[i] - dq[i]) * D_q[i]
    if flags & 1:
        for i in range(n):
            tau[i] += coriolis[i]
    if flags & 2:
        for i in range(n):
            s = 0.0
            for j in range(n):
                s += M[i, j] * ddq_d[j]
            tau[i] += s
    for i in range(6):
        wrench[i] = 0.0
        coriolis_wrench[i] = 0.0


@warmer
def _warm() -> None:
    z7 = np.zeros(7)
    impedance(z7, z7, True, np.eye(7), np.zeros(7), np.zeros(7), np.zeros((6, 6)), np.zeros((6, 6)))
    torque(z7, z7, z7, z7, z7, z7, z7, z7, np.eye(7), 1, np.zeros(7), np.zeros(6), np.zeros(6))
