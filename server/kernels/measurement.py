"""Kernel of the simulator's measurement (:meth:`vilc.server.backends.mujoco.MujocoBackend._measure`): the
arm's joints, link-side torques and end-effector pose from MuJoCo's arrays, with the seeded sensor noise."""

from __future__ import annotations

import numpy as np

from vilc.server.kernels.registry import kernel, warmer

#: which measurement a noise row is for
TAU_J, Q, DQ = 0, 1, 2


@kernel
def measure(q_src, dq_src, force, gravcomp, noise, which, xmat, xpos, q, dq, tau_J, O_T_EE):
    """q, dq (n,) copied; tau_J = force + gravcomp (what the motor delivers, gravity compensation included);
    noise row i (k, n) added to the measurement ``which[i]`` (TAU_J, Q or DQ), in that order; the EE pose
    into O_T_EE (4, 4) from MuJoCo's xmat (3, 3) and xpos (3,)."""
    n = q.shape[0]
    for i in range(n):
        q[i] = q_src[i]
        dq[i] = dq_src[i]
        tau_J[i] = force[i] + gravcomp[i]
    for k in range(which.shape[0]):
        a = tau_J if which[k] == TAU_J else q if which[k] == Q else dq
        for i in range(n):
            a[i] += noise[k, i]
    for i in range(3):
        for j in range(3):
            O_T_EE[i, j] = xmat[i, j]
        O_T_EE[i, 3] = xpos[i]


@warmer
def _warm() -> None:
    z = np.zeros(7)
    for k in (0, 1, 2, 3):  # the noise block's row: (k, n), a view of a (block, k, n) array
        noise = np.zeros((4, k, 7))[0]
        measure(z, z, z, z, noise, np.zeros(k, dtype=np.int64), np.eye(3), np.zeros(3), np.zeros(7), np.zeros(7),
                np.zeros(7), np.eye(4))
