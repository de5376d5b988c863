"""Joint impedance with Coriolis compensation (gravity is the backend's):

    tau = K_q (q_d - q) + D_q (dq_d - dq) + C(q, dq) dq  [+ M(q) ddq_d]

Damping defaults to critical per joint, ``d_i = 2 sqrt(k_i m_ii)`` with the joint-space mass's
diagonal, recomputed every tick as the posture changes.
"""

from __future__ import annotations

import numpy as np

from vilc.server import kernels
from vilc.server.skills.base import Command, Desired, FeedbackController, Impedance, Space, TickContext


class JointImpedance(FeedbackController):
    spaces = frozenset({Space.JOINT})

    def __init__(self, stiffness: np.ndarray, damping: np.ndarray | None = None, coriolis: bool = True,
                 acceleration_feedforward: bool = False) -> None:
        self.K = np.asarray(stiffness, float).copy()
        self.D = None if damping is None else np.asarray(damping, float).copy()
        self.coriolis = coriolis
        self.acceleration_feedforward = acceleration_feedforward
        self._e = np.zeros(self.K.size)
        self._fast = kernels.compiled()
        if self._fast:
            from vilc.server.kernels import joint as kjoint

            self._k = kjoint
            self._D = self.K if self.D is None else self.D  # a placeholder the kernel does not read
            self._flags = (1 if coriolis else 0) | (2 if acceleration_feedforward else 0)

    def hold(self, imp: Impedance) -> FeedbackController:
        """Hold with the same gains, without acceleration feed-forward."""
        return JointImpedance(self.K, self.D, coriolis=self.coriolis)

    def impedance(self, ctx: TickContext, desired: Desired, out: Impedance) -> None:
        if self._fast:
            self._k.impedance(self.K, self._D, self.D is None, ctx.model.M, out.K_q, out.D_q, out.K, out.D)
            return
        out.K_q[:] = self.K
        if self.D is not None:
            out.D_q[:] = self.D
        else:
            np.multiply(self.K, ctx.model.M.diagonal(), out=out.D_q)
            np.sqrt(out.D_q, out=out.D_q)
            out.D_q *= 2.0
        out.K[:] = 0.0
        out.D[:] = 0.0

    def torque(self, ctx: TickContext, desired: Desired, imp: Impedance, out: Command) -> None:
        if self._fast:
            s = ctx.state
            self._k.torque(desired.q, desired.dq, desired.ddq, s.q, s.dq, imp.K_q, imp.D_q, ctx.model.coriolis,
                           ctx.model.M, self._flags, out.tau, out.wrench, out.coriolis_wrench)
            return
        e = self._e
        s = ctx.state
        np.subtract(desired.q, s.q, out=e)
        np.multiply(imp.K_q, e, out=out.tau)
        np.subtract(desired.dq, s.dq, out=e)
        e *= imp.D_q
        out.tau += e
        if self.coriolis:
            out.tau += ctx.model.coriolis
        if self.acceleration_feedforward:
            out.tau += ctx.model.M @ desired.ddq
        out.wrench[:] = 0.0
        out.coriolis_wrench[:] = 0.0
