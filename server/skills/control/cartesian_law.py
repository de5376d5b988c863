"""The Cartesian impedance law shared by the Cartesian controllers (SPEC §2, thesis 2.11–2.18).

Without inertia shaping (2.14), the closed loop is (2.15) ``Lambda dv + K_D v + K_P x = h_e``::

    h_c = Lambda dv_d + K_D (v_d - v) + K_P dx

With inertia shaping (2.11)–(2.12), the closed loop is (2.13) ``K_M dv + K_D v + K_P x = h_e``::

    alpha = dv_d + K_M^-1 (K_D (v_d - v) + K_P dx - h_e),   h_c = Lambda alpha + h_e

``h_e`` is the estimated wrench the end effector exerts (``O_F_ext_hat_K``): shaping the inertia
needs a good estimate of it, and the thesis found this controller unstable on the real arm.

Joint torques (4.1), gravity left to the backend, redundancy resolved with the dynamically
consistent null-space projector ``N = I - J^T Jbar^T``, ``Jbar = M^-1 J^T Lambda``::

    tau = J^T (h_c - Lambda Jdot dq) + C(q, dq) dq + N (K_n (q_n - q) - D_n dq)

where ``C dq - J^T Lambda Jdot dq`` is the joint-space form of the task-space Coriolis term
``Gamma v_e`` of (2.10). The pose error is ``dx = [p_d - p; R_e eps]`` with ``eps`` the vector part
of the difference quaternion ``q_e^-1 ⊗ q_d`` (2.7), taken the short way. With
``geometric_stiffness``, ``K_P dx`` is replaced by the wrench ``h_Delta`` of (2.16)–(2.18), with
the stiffness blocks expressed in the end-effector frame. Note the factor between the two: the plain
law's rotational stiffness acts on ``eps = sin(theta/2) axis`` (as in the thesis and in Franka's own
example controller), so a small rotation ``theta`` is resisted by ``k theta / 2``; the geometric law's
``2 E^T eps`` gives ``k theta``.

The pose error is clipped before either law sees it: its translation to ``max_error[0]`` [m] and its
rotation to ``max_error[1]`` [rad] (SERL's ``serl_franka_controllers`` clip their error the same way,
per axis, with ``translational_clip_*`` / ``rotational_clip_*``), so a target far from the arm —
a jump, a typo — pulls with at most ``K`` times the bound, not with the torque clamp. Within the
bounds the law is unchanged. A clipped tick sets ``Command.pose_error_clipped`` (counted).
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from vilc.server import kernels
from vilc.server.model import RobotModel
from vilc.server.skills.base import Command, Desired, Impedance, TickContext


def skew(v: np.ndarray) -> np.ndarray:
    """S(v) of (2.1): S(u) w = u × w."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def orientation_error(R_e: np.ndarray, R_d: np.ndarray) -> tuple[float, np.ndarray]:
    """(eta, eps) of the difference quaternion q_e^-1 ⊗ q_d (2.7), eps in the EE frame, eta >= 0."""
    R = R_e.T @ R_d
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R.tolist()  # scalar maths: once per tick, no ufuncs
    trace = r00 + r11 + r22
    if trace > -0.9:  # rotation well below pi: the direct formula is well conditioned
        eta = 0.5 * math.sqrt(1.0 + trace)
        s = 0.25 / eta
        return eta, np.array([(r21 - r12) * s, (r02 - r20) * s, (r10 - r01) * s])
    x, y, z, w = pin.Quaternion(R).coeffs()
    if w < 0.0:
        x, y, z, w = -x, -y, -z, -w
    return w, np.array([x, y, z])


class CartesianLaw:
    def __init__(self, *, inertia_shaping: bool = False, K_M: np.ndarray | None = None, geometric: bool = False,
                 coriolis: bool = True, acceleration_feedforward: bool = False, q_null: np.ndarray | None = None,
                 K_null: np.ndarray | None = None, D_null: np.ndarray | None = None,
                 max_error: tuple[float, float] = (0.1, 0.5)) -> None:
        self.inertia_shaping = inertia_shaping
        self.max_error = (float(max_error[0]), float(max_error[1]))
        self._max_eps = math.sin(min(self.max_error[1], math.pi) / 2.0)  # |eps| = sin(theta / 2)
        self._max_eps2 = self._max_eps ** 2
        self._max_p2 = self.max_error[0] ** 2
        self._R_d = np.eye(3)  # the (clipped) desired rotation the geometric law uses
        # the desired inertia's inverse, shape (6, 6); without a K_M, shaping keeps the arm's own (identity)
        self.K_M_inv = np.eye(6) if K_M is None else np.linalg.inv(np.asarray(K_M, float))
        self.geometric = geometric
        self.coriolis = coriolis
        self.acceleration_feedforward = acceleration_feedforward
        self.q_null = None if q_null is None else np.asarray(q_null, float).copy()
        self.K_null = np.zeros(7) if K_null is None else np.asarray(K_null, float)
        self.D_null = 2.0 * np.sqrt(self.K_null) if D_null is None else np.asarray(D_null, float)
        self.dx = np.zeros(6)
        self.dv = np.zeros(6)
        self._h = np.zeros(6)
        self._tmp6 = np.zeros(6)
        self._tn = np.zeros(7)
        # the compiled law (vilc.server.kernels.law); the geometric stiffness stays numpy
        self._fast = kernels.compiled() and not geometric
        if self._fast:
            from vilc.server.kernels import law as klaw

            self._torque = klaw.torque
            self._flags = ((klaw.INERTIA_SHAPING if inertia_shaping else 0)
                           | (klaw.ACCELERATION_FEEDFORWARD if acceleration_feedforward else 0)
                           | (klaw.CORIOLIS if coriolis else 0))
            self._limits = np.array([self.max_error[0], self._max_p2, self._max_eps, self._max_eps2])
            self._K_M_inv = np.ascontiguousarray(self.K_M_inv)
            self._R = np.zeros((3, 3))
            self._e6 = np.zeros(6)
            self._a = np.zeros(6)

    def start(self, ctx: TickContext) -> None:
        if self.q_null is None:
            self.q_null = ctx.state.q.copy()

    def pose_error(self, model: RobotModel, desired: Desired) -> bool:
        """``dx`` = [p_d - p; R_e eps], clipped to ``max_error``; True when it was clipped."""
        dp = self.dx[:3]
        np.subtract(desired.position, model.position, out=dp)
        eta, eps = orientation_error(model.rotation, desired.rotation)
        clipped = False
        n2 = float(dp @ dp)
        if n2 > self._max_p2:
            dp *= self.max_error[0] / math.sqrt(n2)
            clipped = True
        if 1.0 - eta * eta > self._max_eps2:  # |eps|^2 = 1 - eta^2 (a unit quaternion): no vector maths
            n_eps = math.sqrt(float(eps @ eps))
            if self.geometric:  # the geometric law takes rotations: turn toward R_d by max_error[1] only
                axis = eps / n_eps
                self._R_d[:] = model.rotation @ pin.exp3(axis * self.max_error[1])
            eps = eps * (self._max_eps / n_eps)
            clipped = True
        elif self.geometric:
            self._R_d[:] = desired.rotation
        np.dot(model.rotation, eps, out=self.dx[3:])
        return clipped

    def _geometric_wrench(self, model: RobotModel, desired: Desired, K: np.ndarray, out: np.ndarray) -> None:
        """h_Delta of (2.17)–(2.18); K's 3x3 diagonal blocks are K_Pt and K_Po in the EE frame."""
        R_e, R_d = model.rotation, self._R_d
        dp = self.dx[:3]
        K_t, K_o = K[:3, :3], K[3:, 3:]
        K1 = 0.5 * (R_d @ K_t @ R_d.T) + 0.5 * (R_e @ K_t @ R_e.T)
        K2 = 0.5 * skew(dp) @ R_d @ K_t @ R_d.T
        eta, eps = orientation_error(R_e, R_d)
        E = eta * np.eye(3) - skew(eps)
        out[:3] = K1 @ dp
        out[3:] = K2 @ dp + R_e @ (2.0 * E.T @ K_o @ eps)

    def torque(self, ctx: TickContext, desired: Desired, imp: Impedance, out: Command) -> None:
        model, state = ctx.model, ctx.state
        model.dynamics()
        if self._fast:
            out.pose_error_clipped = self._torque(
                model.position, model.rotation, model.twist, desired.position, desired.rotation, desired.twist,
                desired.accel, imp.K, imp.D, self._K_M_inv, state.O_F_ext_hat_K, model.Lambda, model.Minv_Jt,
                model.dJ_dq, model.J, model.coriolis, state.q, state.dq, self.q_null, self.K_null, self.D_null,
                self._limits, self._flags, self._R, self._e6, self.dx, self.dv, self._h, self._a, self._tn,
                out.wrench, out.coriolis_wrench, out.tau)
            return
        out.pose_error_clipped = self.pose_error(model, desired)
        np.subtract(desired.twist, model.twist, out=self.dv)
        h = self._h
        if self.geometric:
            self._geometric_wrench(model, desired, imp.K, h)
        else:
            np.dot(imp.K, self.dx, out=h)
        h += imp.D @ self.dv
        if self.inertia_shaping:
            # alpha = a_d + K_M^-1 (K_D dv + K_P dx - h_e);  h_c = Lambda alpha + h_e
            np.subtract(h, state.O_F_ext_hat_K, out=self._tmp6)
            alpha = self.K_M_inv @ self._tmp6
            if self.acceleration_feedforward:
                alpha += desired.accel
            np.dot(model.Lambda, alpha, out=h)
            h += state.O_F_ext_hat_K
        elif self.acceleration_feedforward:
            h += model.Lambda @ desired.accel
        out.wrench[:] = h
        # null-space posture tau_n, projected: N tau_n = tau_n - J^T Lambda (J M^-1) tau_n
        tn = self._tn
        assert self.q_null is not None  # start() set it
        np.subtract(self.q_null, state.q, out=tn)
        tn *= self.K_null
        tn -= self.D_null * state.dq
        a = self._tmp6
        np.dot(model.Minv_Jt.T, tn, out=a)  # J M^-1 tau_n
        if self.coriolis:
            a += model.dJ_dq  # and the task-space Coriolis term Lambda J̇ q̇
            # reported: the task-space image of the Coriolis compensation, Jbar^T C dq - Lambda J̇ q̇
            np.dot(model.Lambda, model.Minv_Jt.T @ model.coriolis - model.dJ_dq, out=out.coriolis_wrench)
        else:
            out.coriolis_wrench[:] = 0.0
        h -= model.Lambda @ a
        np.dot(model.J.T, h, out=out.tau)
        out.tau += tn
        if self.coriolis:
            out.tau += model.coriolis
