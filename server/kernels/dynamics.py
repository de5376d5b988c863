"""Kernels of :class:`vilc.server.model.RobotModel`: the per-tick outputs from pinocchio's Data, and the
operational-space dynamics (Lambda, M^-1 J^T, J̇ q̇)."""

from __future__ import annotations

import numpy as np

from vilc.server.kernels.linalg import cho_solve_vec, cholesky, matmul, matvec
from vilc.server.kernels.registry import kernel, warmer


@kernel
def outputs(data_M, data_C, data_g, J_src, R_src, p_src, dq, M, C, g, coriolis, J, O_T_EE, twist):
    """M (symmetric, from its upper triangle), C, g, J copied from pinocchio's Data; the end-effector pose
    into O_T_EE (4, 4); C dq into ``coriolis`` (n,) and J dq into ``twist`` (6,)."""
    n = M.shape[0]
    for i in range(n):
        for j in range(n):
            M[i, j] = data_M[i, j] if j >= i else data_M[j, i]
            C[i, j] = data_C[i, j]
        g[i] = data_g[i]
    for r in range(6):
        for j in range(n):
            J[r, j] = J_src[r, j]
    for i in range(3):
        for j in range(3):
            O_T_EE[i, j] = R_src[i, j]
        O_T_EE[i, 3] = p_src[i]
    matvec(C, dq, coriolis)
    matvec(J, dq, twist)


@kernel
def operational_inertia(M, J, eps, L_M, Minv_Jt, Lambda_inv, L_6, Lambda, col):
    """Minv_Jt = M^-1 J^T (n, 6); Lambda_inv = J M^-1 J^T + eps I; Lambda = Lambda_inv^-1 (6, 6), both
    through Cholesky factors (L_M (n, n), L_6 (6, 6) scratch). ``col``: (n,) scratch."""
    n = M.shape[0]
    cholesky(M, L_M)
    for c in range(6):
        for i in range(n):
            col[i] = J[c, i]
        cho_solve_vec(L_M, col, col)
        for i in range(n):
            Minv_Jt[i, c] = col[i]
    matmul(J, Minv_Jt, Lambda_inv)
    for a in range(6):
        Lambda_inv[a, a] += eps
    cholesky(Lambda_inv, L_6)
    for c in range(6):
        for i in range(6):
            col[i] = 1.0 if i == c else 0.0
        cho_solve_vec(L_6, col[:6], col[:6])
        for i in range(6):
            Lambda[i, c] = col[i]


@kernel
def operational(M, J, dJ, dq, eps, L_M, Minv_Jt, Lambda_inv, L_6, Lambda, col, dJ_dq):
    """:func:`operational_inertia`, and dJ_dq = J̇ q̇ (6,) from J̇ (6, n)."""
    operational_inertia(M, J, eps, L_M, Minv_Jt, Lambda_inv, L_6, Lambda, col)
    matvec(dJ, dq, dJ_dq)


@warmer
def _warm() -> None:
    n = 7
    M = np.eye(n)
    F = np.asfortranarray(M)  # pinocchio's Data members are column-major
    J = np.ones((6, n))  # getFrameJacobian and its time variation return row-major copies
    O_T_EE = np.eye(4)
    args_out = (np.zeros(n), M.copy(), np.zeros((n, n)), np.zeros(n), np.zeros(n), np.zeros((6, n)), O_T_EE,
                np.zeros(6))
    outputs(F, F, np.zeros(n), J, np.asfortranarray(np.eye(3)), np.zeros(3), *args_out)
    operational_inertia(M, J, 1e-9, np.zeros((n, n)), np.zeros((n, 6)), np.zeros((6, 6)), np.zeros((6, 6)),
                        np.zeros((6, 6)), np.zeros(n))
    operational(M, J, J, np.zeros(n), 1e-9, np.zeros((n, n)), np.zeros((n, 6)), np.zeros((6, 6)), np.zeros((6, 6)),
                np.zeros((6, 6)), np.zeros(n), np.zeros(6))
