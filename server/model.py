"""The robot model (pinocchio): kinematics and dynamics, computed once per tick and shared by every part.

:meth:`RobotModel.update` fills preallocated arrays — ``M``, ``M_inv``, ``J``, ``Lambda``, ``C``
(the Coriolis matrix), ``coriolis`` (C(q, dq) dq), ``gravity`` (g(q)), ``dJ_dq`` (J̇ q̇), the
end-effector pose and twist — so that the trajectory generator, controller and termination handler
of a skill read the same numbers without recomputing them. Frames: ``J`` and the twist are expressed
in the base frame at the end-effector point (pinocchio's LOCAL_WORLD_ALIGNED), linear part first.

The computation is memoised on the joint values: the simulator's momentum observer evaluates the same
nominal model at the same measured (q, dq) in ``backend.read()`` just before the engine's
``update``, which then costs nothing (:meth:`RobotModel.compute`).
"""

from __future__ import annotations

import eigenpy
import numpy as np
import pinocchio as pin

from vilc.server import kernels
from vilc.server.description import RobotDescription

# Regularisation of J M^-1 J^T before inverting it for Lambda: keeps Lambda finite at singularities.
LAMBDA_EPS = 1e-9


def build_pinocchio(desc: RobotDescription, finger_width: float = 0.08) -> pin.Model:
    """The arm's 7-DoF model: the URDF with the finger joints locked at ``finger_width`` (total) [m]."""
    full = pin.buildModelFromUrdf(str(desc.urdf))
    q_lock = pin.neutral(full)
    locked = []
    for name in desc.finger_joints:
        jid = full.getJointId(name)
        if jid >= full.njoints:
            continue
        locked.append(jid)
        q_lock[full.joints[jid].idx_q] = finger_width / 2
    model = pin.buildReducedModel(full, locked, q_lock)
    if model.nq != desc.dof:
        raise AssertionError(f"reduced model has {model.nq} DoF, expected {desc.dof}")
    return model


class RobotModel:
    """Per-tick kinematics and dynamics of one arm. Not thread-safe: one per loop."""

    def __init__(self, desc: RobotDescription, finger_width: float = 0.08) -> None:
        self.desc = desc
        self.model = build_pinocchio(desc, finger_width)
        self.data = self.model.createData()
        self.ee_id = self.model.getFrameId(desc.ee_frame)
        self.link_ids = [self.model.getFrameId(f) for f in desc.link_frames]
        n = self.model.nv
        self.n = n
        #: outputs of update(), overwritten every tick
        self.q = np.zeros(n)
        self.dq = np.zeros(n)
        self.M = np.zeros((n, n))
        self.Minv_Jt = np.zeros((n, 6))
        self.M_llt: eigenpy.LLT | None = None  # the reference path's factorisation of M (the kernels keep their own)
        self.J = np.zeros((6, n))
        self.Lambda = np.zeros((6, 6))
        self.Lambda_inv = np.zeros((6, 6))
        self._Lambda_inv_diag = self.Lambda_inv.reshape(36)[::7]  # a writable view (flat[::7] is 4x slower)
        # Lambda, Lambda_inv, Minv_Jt and dJ_dq are valid after dynamics() in the same tick
        self.C = np.zeros((n, n))  # Coriolis matrix C(q, dq) (URDF model only; the momentum observer's C^T dq)
        self.coriolis = np.zeros(n)  # C(q, dq) dq [Nm]
        self.gravity = np.zeros(n)  # g(q) [Nm]
        self.dJ_dq = np.zeros(6)  # J̇(q, dq) dq [m/s^2, rad/s^2]
        self.O_T_EE = np.eye(4)
        self.position = self.O_T_EE[:3, 3]  # views into O_T_EE
        self.rotation = self.O_T_EE[:3, :3]
        self.twist = np.zeros(6)  # (v, w) [m/s, rad/s]
        self._zero = np.zeros(n)
        self._eye6 = np.eye(6)
        self._eye_n = np.eye(n)
        self._strict_lower = np.tril(np.ones((n, n), dtype=bool), -1)
        self._links_seq = -1
        self._links = np.zeros((len(self.link_ids), 3))
        self.seq = -1
        self._dyn_seq = -1
        # eigenpy maps pinocchio's Data members without copying, and the views stay valid as long as
        # the Data lives: reading them here saves a wrapper per access per tick
        data = self.data
        self._data_M, self._data_C, self._data_g = data.M, data.C, data.g
        ee = data.oMf[self.ee_id]
        self._ee_rotation, self._ee_translation = ee.rotation, ee.translation
        #: (q, dq) bytes of the last compute(); None: the outputs are not the URDF model's at any (q, dq)
        self._key: tuple[bytes, bytes] | None = None
        #: the compiled kernels (vilc.server.kernels) or the numpy reference below them
        self._fast = kernels.compiled()
        if self._fast:
            from vilc.server.kernels import dynamics as kdyn

            self._k = kdyn
            self._L_M = np.zeros((n, n))  # Cholesky factors, scratch
            self._L_6 = np.zeros((6, 6))
            self._col = np.zeros(n)

    def update(self, q: np.ndarray, dq: np.ndarray, seq: int = 0) -> None:
        """Recompute for joint positions ``q`` [rad] and velocities ``dq`` [rad/s], shape (7,), for tick ``seq``.

        Kinematics, J, M, C, C dq and g are computed here (:meth:`compute`, skipped when ``q`` and ``dq``
        are bitwise those of the last computation); M^-1, Lambda and J̇ q̇ on first use in the tick
        (:meth:`dynamics`), once.
        """
        self.compute(q, dq)
        self.seq = seq
        self._dyn_seq = -1
        self._links_seq = -1

    def compute(self, q: np.ndarray, dq: np.ndarray) -> None:
        """The per-tick quantities at (``q``, ``dq``), unless they are those of the last call (a pure function
        of its inputs, so the memo changes no number). Used by :meth:`update` and the momentum observer."""
        key = (q.tobytes(), dq.tobytes())
        if key == self._key:
            return
        model, data = self.model, self.data
        self.q[:] = q
        self.dq[:] = dq
        # one forward pass gives the kinematics, the joint Jacobians, their time variation (for J̇ q̇) and C
        pin.computeCoriolisMatrix(model, data, self.q, self.dq)
        pin.crba(model, data, self.q)  # M, upper triangle
        pin.computeGeneralizedGravity(model, data, self.q)
        pin.updateFramePlacements(model, data)
        if self._fast:
            self._k.outputs(self._data_M, self._data_C, self._data_g,
                            pin.getFrameJacobian(model, data, self.ee_id, pin.LOCAL_WORLD_ALIGNED),
                            self._ee_rotation, self._ee_translation, self.dq, self.M, self.C, self.gravity,
                            self.coriolis, self.J, self.O_T_EE, self.twist)
            self._dyn_seq = -1
            self._links_seq = -1
            self._key = key
            return
        self.J[:] = pin.getFrameJacobian(model, data, self.ee_id, pin.LOCAL_WORLD_ALIGNED)
        self.rotation[:] = self._ee_rotation
        self.position[:] = self._ee_translation
        np.dot(self.J, self.dq, out=self.twist)
        M = self.M
        M[:] = self._data_M
        np.copyto(M, self._data_M.T, where=self._strict_lower)
        self.gravity[:] = self._data_g
        self.C[:] = self._data_C
        np.dot(self.C, self.dq, out=self.coriolis)
        self._dyn_seq = -1
        self._links_seq = -1
        self._key = key

    def dynamics(self) -> None:
        """Lambda = (J M^-1 J^T)^-1, M^-1 J^T and J̇ q̇ for this tick (computed once, on first call)."""
        if self._dyn_seq == self.seq:
            return
        if self._fast:
            dJ = pin.getFrameJacobianTimeVariation(self.model, self.data, self.ee_id, pin.LOCAL_WORLD_ALIGNED)
            self._k.operational(self.M, self.J, dJ, self.dq, LAMBDA_EPS, self._L_M, self.Minv_Jt, self.Lambda_inv,
                                self._L_6, self.Lambda, self._col, self.dJ_dq)
            self._dyn_seq = self.seq
            return
        self.M_llt = llt = eigenpy.LLT(self.M)
        self.Minv_Jt[:] = llt.solve(self.J.T)  # M^-1 J^T, shape (7, 6)
        np.dot(self.J, self.Minv_Jt, out=self.Lambda_inv)
        self._Lambda_inv_diag += LAMBDA_EPS
        self.Lambda[:] = eigenpy.LLT(self.Lambda_inv).solve(self._eye6)
        # the joint Jacobians' time variation is in data since compute()'s Coriolis pass
        dJ = pin.getFrameJacobianTimeVariation(self.model, self.data, self.ee_id, pin.LOCAL_WORLD_ALIGNED)
        np.dot(dJ, self.dq, out=self.dJ_dq)
        self._dyn_seq = self.seq

    @property
    def dynamics_ready(self) -> bool:
        """Whether :meth:`dynamics` ran this tick."""
        return self._dyn_seq == self.seq

    @property
    def M_inv(self) -> np.ndarray:
        """M^-1 (7, 7) of this tick (a new array; the tick's own code uses ``Minv_Jt``)."""
        self.dynamics()
        M_inv: np.ndarray = eigenpy.LLT(self.M).solve(self._eye_n)
        return M_inv

    @property
    def quaternion(self) -> np.ndarray:
        """End-effector orientation as a unit quaternion (w, x, y, z)."""
        x, y, z, w = pin.Quaternion(self.rotation).coeffs()
        return np.array([w, x, y, z])

    def link_positions(self) -> np.ndarray:
        """Origins of the description's link frames in the base frame [m], shape (n_links, 3)."""
        if self._links_seq != self.seq:
            for i, fid in enumerate(self.link_ids):
                self._links[i] = self.data.oMf[fid].translation
            self._links_seq = self.seq
        return self._links

    # ---- helpers used outside the tick (validation, tests, tools)

    def forward(self, q: np.ndarray) -> np.ndarray:
        """End-effector pose for joints ``q``, 4x4, without touching the per-tick outputs."""
        data = self.model.createData()
        pin.framesForwardKinematics(self.model, data, np.asarray(q, dtype=float))
        T: np.ndarray = data.oMf[self.ee_id].homogeneous.copy()
        return T

    def gravity_at(self, q: np.ndarray) -> np.ndarray:
        """The gravity torques g(q) [Nm], shape (7,), at joints ``q`` [rad] (7,) (fresh data: any thread)."""
        data = self.model.createData()
        g: np.ndarray = pin.computeGeneralizedGravity(self.model, data, np.asarray(q, dtype=float)).copy()
        return g
