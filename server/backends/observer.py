"""External torque and wrench estimation from joint torques, as the Panda does it (no wrist sensor).

A generalised-momentum observer (De Luca & Mattone, 2003) with the robot's *nominal* model:

    r(t) = K_O ( p(t) - p(0) - ∫ (tau_m + C(q, dq)^T dq - g(q) + r) ds ),   p = M(q) dq

converges to the torque the environment exerts on the arm with bandwidth K_O, without joint
accelerations. libfranka reports the opposite sign (the torque the arm exerts), and the wrench at
the end effector through the Jacobian's damped pseudo-inverse; so does this estimator.
"""

from __future__ import annotations

import eigenpy
import numpy as np

from vilc.server import kernels
from vilc.server.description import RobotDescription
from vilc.server.model import RobotModel

WRENCH_DAMPING = 1e-4  # lambda^2 of the damped least squares for the wrench


class MomentumObserver:
    """``model``: the nominal model to evaluate — the server's own :class:`RobotModel`, so that the
    engine's ``update`` at the same measured (q, dq) finds M, C, g and J computed (else one of its own)."""

    def __init__(self, desc: RobotDescription, gain: float, dt: float, finger_width: float = 0.08,
                 model: RobotModel | None = None) -> None:
        self.model = model if model is not None else RobotModel(desc, finger_width)
        self.finger_width = finger_width
        self.gain = gain
        self.dt = dt
        n = self.model.n
        self.r = np.zeros(n)  # torque of the environment on the arm [Nm]
        self._integral = np.zeros(n)
        self._p0 = np.zeros(n)
        self._started = False
        self.tau_ext_hat = np.zeros(n)  # libfranka's sign: -r
        self.O_F_ext_hat_K = np.zeros(6)  # wrench the end effector exerts, base frame
        self._p = np.zeros(n)
        self._tmp = np.zeros(n)
        self._Jtau = np.zeros(6)
        self._JJt = np.zeros((6, 6))
        self._JJt_diag = self._JJt.reshape(36)[::7]  # a writable view of the diagonal
        self._fast = kernels.compiled()
        if self._fast:
            from vilc.server.kernels import observer as kobs

            self._step = kobs.step
            self._L6 = np.zeros((6, 6))
            self._work = np.zeros((2, n))

    def reset(self) -> None:
        """Forget the estimate: the next update starts integrating from the momentum then (a teleport, a reset)."""
        self.r[:] = 0.0
        self._integral[:] = 0.0
        self._started = False

    def update(self, q: np.ndarray, dq: np.ndarray, tau_m: np.ndarray) -> None:
        """One step with the measured joints and the total motor torque (gravity included) [Nm]."""
        m = self.model
        m.compute(q, dq)
        if self._fast:
            self._step(m.M, m.C, m.gravity, m.J, dq, tau_m, self.gain, self.dt, WRENCH_DAMPING, self._started, self.r,
                       self._integral, self._p0, self.tau_ext_hat, self.O_F_ext_hat_K, self._work, self._JJt,
                       self._L6, self._Jtau)
            self._started = True
            return
        p = self._p
        np.dot(m.M, dq, out=p)
        if not self._started:
            self._p0[:] = p
            self._integral[:] = 0.0
            self._started = True
        tmp = self._tmp  # (tau_m + C^T dq - g + r) dt
        np.dot(m.C.T, dq, out=tmp)
        np.add(tau_m, tmp, out=tmp)
        tmp -= m.gravity
        tmp += self.r
        tmp *= self.dt
        self._integral += tmp
        np.subtract(p, self._p0, out=tmp)
        tmp -= self._integral
        np.multiply(self.gain, tmp, out=self.r)
        np.negative(self.r, out=self.tau_ext_hat)
        # tau_ext = J^T F  →  F = (J J^T + λ² I)^-1 J tau_ext
        J = m.J
        JJt = self._JJt
        np.dot(J, J.T, out=JJt)
        self._JJt_diag += WRENCH_DAMPING
        np.dot(J, self.tau_ext_hat, out=self._Jtau)
        self.O_F_ext_hat_K[:] = eigenpy.LDLT(JJt).solve(self._Jtau)
