"""Kernel of the safety layer's torque filter (:meth:`vilc.server.safety.Safety.filter_torque`)."""

from __future__ import annotations

import numpy as np

from vilc.server.kernels.linalg import nclip, nmax, nmin, nsign
from vilc.server.kernels.registry import kernel, warmer

#: bits of filter_torque's result: which counters the tick increments
JOINT_POSITION, JOINT_VELOCITY, TORQUE_CLAMP, TORQUE_RATE = 1, 2, 4, 8


@kernel
def filter_torque(tau, q, dq, q_lo, q_hi, k_pos, dq_soft, d_vel, tau_max, tau_prev, dtau):
    """Soft joint-position limits (a spring of ``k_pos`` [Nm/rad] inside [q_lo, q_hi]), soft velocity
    limits (damping ``d_vel`` beyond ``dq_soft``), the clamp to ±tau_max and the rate limit ±dtau per tick
    against ``tau_prev``, in place on ``tau`` (n,); ``tau_prev`` becomes ``tau``. Returns the counters hit
    (bits JOINT_POSITION | JOINT_VELOCITY | TORQUE_CLAMP | TORQUE_RATE)."""
    n = tau.shape[0]
    hit = 0
    out = False
    for i in range(n):
        if q[i] < q_lo[i] or q[i] > q_hi[i]:
            out = True
    if out:
        hit |= JOINT_POSITION
        for i in range(n):
            tau[i] += k_pos * nmax(q_lo[i] - q[i], 0.0)
        for i in range(n):
            tau[i] += k_pos * nmin(q_hi[i] - q[i], 0.0)
    fast = False
    for i in range(n):
        if abs(dq[i]) > dq_soft[i]:
            fast = True
    if fast:
        hit |= JOINT_VELOCITY
        for i in range(n):
            tau[i] -= d_vel * nsign(dq[i]) * nmax(abs(dq[i]) - dq_soft[i], 0.0)
    over = False
    for i in range(n):
        if abs(tau[i]) > tau_max[i]:
            over = True
    if over:
        hit |= TORQUE_CLAMP
        for i in range(n):
            tau[i] = nclip(tau[i], -tau_max[i], tau_max[i])
    fast = False
    for i in range(n):
        if abs(tau[i] - tau_prev[i]) > dtau:
            fast = True
    if fast:
        hit |= TORQUE_RATE
        for i in range(n):
            tau[i] = tau_prev[i] + nclip(tau[i] - tau_prev[i], -dtau, dtau)
    for i in range(n):
        tau_prev[i] = tau[i]
    return hit


@warmer
def _warm() -> None:
    z = np.zeros(7)
    filter_torque(z.copy(), z, z, z - 1, z + 1, 200.0, z + 1, 5.0, z + 1, z.copy(), 1.0)
