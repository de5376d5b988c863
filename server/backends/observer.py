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
import pinocchio as pin

from vilc.server.description import RobotDescription
from vilc.server.model import build_pinocchio

WRENCH_DAMPING = 1e-4  # lambda^2 of the damped least squares for the wrench


class MomentumObserver:
    def __init__(self, desc: RobotDescription, gain: float, dt: float, finger_width: float = 0.08) -> None:
        self.model = build_pinocchio(desc, finger_width)
        self.data = self.model.createData()
        self.ee = self.model.getFrameId(desc.ee_frame)
        self.gain = gain
        self.dt = dt
        n = self.model.nv
        self.r = np.zeros(n)  # torque of the environment on the arm [Nm]
        self._integral = np.zeros(n)
        self._p0 = np.zeros(n)
        self._started = False
        self.tau_ext_hat = np.zeros(n)  # libfranka's sign: -r
        self.O_F_ext_hat_K = np.zeros(6)  # wrench the end effector exerts, base frame
        self._M = np.zeros((n, n))
        self._strict_lower = np.tril(np.ones((n, n), dtype=bool), -1)

    def reset(self) -> None:
        self.r[:] = 0.0
        self._integral[:] = 0.0
        self._started = False

    def update(self, q: np.ndarray, dq: np.ndarray, tau_m: np.ndarray) -> None:
        """One step with the measured joints and the total motor torque (gravity included) [Nm]."""
        model, data = self.model, self.data
        pin.crba(model, data, q)
        M = self._M
        M[:] = data.M
        np.copyto(M, data.M.T, where=self._strict_lower)
        p = M @ dq
        if not self._started:
            self._p0[:] = p
            self._integral[:] = 0.0
            self._started = True
        C = pin.computeCoriolisMatrix(model, data, q, dq)
        g = pin.computeGeneralizedGravity(model, data, q)
        self._integral += (tau_m + C.T @ dq - g + self.r) * self.dt
        np.multiply(self.gain, p - self._p0 - self._integral, out=self.r)
        np.negative(self.r, out=self.tau_ext_hat)
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        J = pin.getFrameJacobian(model, data, self.ee, pin.LOCAL_WORLD_ALIGNED)
        # tau_ext = J^T F  →  F = (J J^T + λ² I)^-1 J tau_ext
        JJt = J @ J.T
        JJt.flat[::7] += WRENCH_DAMPING
        self.O_F_ext_hat_K[:] = eigenpy.LDLT(JJt).solve(J @ self.tau_ext_hat)
