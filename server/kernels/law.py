"""Kernel of the Cartesian impedance law (:class:`vilc.server.skills.control.cartesian_law.CartesianLaw`),
with and without inertia shaping: the clipped pose error, the wrench, the null-space posture and the
joint torques in one call. (The geometrically consistent stiffness stays numpy: a rarely used option.)"""

from __future__ import annotations

import math

import numpy as np

from vilc.server.kernels.linalg import matTvec, matvec, quaternion_of
from vilc.server.kernels.registry import kernel, warmer

#: bits of the flags argument
INERTIA_SHAPING, ACCELERATION_FEEDFORWARD, CORIOLIS = 1, 2, 4


@kernel
def orientation_error(R_e, R_d, R, eps):
    """eta of the difference quaternion q_e^-1 ⊗ q_d (2.7), eta >= 0, returned; its vector part in the EE
    frame into ``eps`` (3,) (or (4,): the quaternion's x, y, z, w as scratch). ``R``: (3, 3) scratch."""
    for i in range(3):
        for j in range(3):
            R[i, j] = R_e[0, i] * R_d[0, j] + R_e[1, i] * R_d[1, j] + R_e[2, i] * R_d[2, j]
    trace = R[0, 0] + R[1, 1] + R[2, 2]
    if trace > -0.9:  # rotation well below pi: the direct formula is well conditioned
        eta = 0.5 * math.sqrt(1.0 + trace)
        s = 0.25 / eta
        eps[0] = (R[2, 1] - R[1, 2]) * s
        eps[1] = (R[0, 2] - R[2, 0]) * s
        eps[2] = (R[1, 0] - R[0, 1]) * s
        return eta
    quaternion_of(R, eps)
    w = eps[3]
    if w < 0.0:
        for i in range(3):
            eps[i] = -eps[i]
        w = -w
    return w


@kernel
def torque(position, rotation, twist, p_d, R_d, v_d, a_d, K, D, K_M_inv, F_ext, Lambda, Minv_Jt, dJ_dq, J,
           coriolis, q, dq, q_null, K_null, D_null, limits, flags, R, e4, dx, dv, h, a, tn, wrench, coriolis_wrench,
           tau):
    """The law of cartesian_law.py's docstring. Inputs: the model's EE ``position`` (3,), ``rotation`` (3, 3),
    ``twist`` (6,), Lambda (6, 6), Minv_Jt (n, 6), dJ_dq (6,), J (6, n), coriolis (n,); the desired pose,
    twist and acceleration; the bounded K, D (6, 6); K_M^-1 (6, 6) and the wrench F_ext (6,) for inertia
    shaping; the null-space posture; ``limits`` = (max position error [m], its square, max |eps|, its
    square); ``flags``: INERTIA_SHAPING | ACCELERATION_FEEDFORWARD | CORIOLIS. Outputs: dx, dv (6,), the
    commanded wrench (6,), the Coriolis term's task-space image (6,), tau (n,). R (3, 3), e4 (6,), a (6,), tn (n,), h (6,): scratch.
    Returns True when the pose error was clipped."""
    n = q.shape[0]
    for i in range(3):
        dx[i] = p_d[i] - position[i]
    eta = orientation_error(rotation, R_d, R, e4)
    clipped = False
    n2 = dx[0] * dx[0] + dx[1] * dx[1] + dx[2] * dx[2]
    if n2 > limits[1]:
        f = limits[0] / math.sqrt(n2)
        for i in range(3):
            dx[i] *= f
        clipped = True
    if 1.0 - eta * eta > limits[3]:  # |eps|^2 = 1 - eta^2 (a unit quaternion)
        f = limits[2] / math.sqrt(e4[0] * e4[0] + e4[1] * e4[1] + e4[2] * e4[2])
        for i in range(3):
            e4[i] = e4[i] * f
        clipped = True
    for i in range(3):
        dx[3 + i] = rotation[i, 0] * e4[0] + rotation[i, 1] * e4[1] + rotation[i, 2] * e4[2]
    for i in range(6):
        dv[i] = v_d[i] - twist[i]
    matvec(K, dx, h)
    matvec(D, dv, a)
    for i in range(6):
        h[i] += a[i]
    if flags & INERTIA_SHAPING:
        # alpha = a_d + K_M^-1 (K_D dv + K_P dx - h_e);  h_c = Lambda alpha + h_e
        for i in range(6):
            h[i] -= F_ext[i]
        matvec(K_M_inv, h, a)
        if flags & ACCELERATION_FEEDFORWARD:
            for i in range(6):
                a[i] += a_d[i]
        matvec(Lambda, a, h)
        for i in range(6):
            h[i] += F_ext[i]
    elif flags & ACCELERATION_FEEDFORWARD:
        matvec(Lambda, a_d, a)
        for i in range(6):
            h[i] += a[i]
    for i in range(6):
        wrench[i] = h[i]
    # null-space posture tau_n, projected: N tau_n = tau_n - J^T Lambda (J M^-1) tau_n
    for i in range(n):
        tn[i] = (q_null[i] - q[i]) * K_null[i] - D_null[i] * dq[i]
    matTvec(Minv_Jt, tn, a)  # J M^-1 tau_n
    if flags & CORIOLIS:
        for i in range(6):
            a[i] += dJ_dq[i]
        # reported: the task-space image of the Coriolis compensation, Jbar^T C dq - Lambda J̇ q̇
        matTvec(Minv_Jt, coriolis, e4)
        for i in range(6):
            e4[i] = e4[i] - dJ_dq[i]
        matvec(Lambda, e4, coriolis_wrench)
    else:
        for i in range(6):
            coriolis_wrench[i] = 0.0
    matvec(Lambda, a, e4)
    for i in range(6):
        h[i] -= e4[i]
    matTvec(J, h, tau)
    for i in range(n):
        tau[i] += tn[i]
    if flags & CORIOLIS:
        for i in range(n):
            tau[i] += coriolis[i]
    return clipped


@warmer
def _warm() -> None:
    n = 7
    z6, z3, zn = np.zeros(6), np.zeros(3), np.zeros(n)
    E = np.eye(6)
    O_T_EE = np.eye(4)  # the model's position and rotation are views into its O_T_EE
    orientation_error(O_T_EE[:3, :3], np.eye(3), np.zeros((3, 3)), np.zeros(6))
    torque(O_T_EE[:3, 3], O_T_EE[:3, :3], z6, z3, np.eye(3), z6, z6, E, E, E, z6, E, np.zeros((n, 6)), z6, np.zeros((6, n)), zn, zn,
           zn, zn, zn, zn, np.array([0.1, 0.01, 0.2, 0.04]), CORIOLIS, np.zeros((3, 3)), np.zeros(6), np.zeros(6),
           np.zeros(6), np.zeros(6), np.zeros(6), np.zeros(n), np.zeros(6), np.zeros(6), np.zeros(n))
