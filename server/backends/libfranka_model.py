"""The robot model of a real arm, from libfranka's own ``Model`` (the identified dynamics).

:class:`LibfrankaModel` is a :class:`~vilc.server.model.RobotModel` (the same attributes and
methods, so the engine, controllers and terminations use it unchanged) whose per-tick numbers come
from the robot instead of the URDF:

* ``M``, ``coriolis`` (C(q, dq) dq), ``gravity`` and ``J`` (the zero Jacobian of the end effector:
  base frame, at the end-effector point, linear part first — pinocchio's LOCAL_WORLD_ALIGNED) are
  libfranka's ``Model.mass / coriolis / gravity / zero_jacobian`` evaluated on the robot state of
  this tick, which includes the end effector and load configured on the robot (Desk, ``set_load``);
* ``O_T_EE`` is the pose the robot measured (``RobotState.O_T_EE``), so it matches ``J``'s frame
  whatever end effector is configured;
* ``dJ_dq`` (J̇ q̇) is a **finite difference** of the Jacobian between consecutive ticks,
  (J_k - J_{k-1}) / (t_k - t_{k-1}) · q̇_k with the robot's own time stamps; it is zero on the first
  tick and after a gap (a skipped tick, a reconnection), because libfranka's Python API offers no
  Jacobian derivative;
* ``Lambda``, ``Lambda_inv`` and ``Minv_Jt`` are computed from those as in RobotModel.

libfranka's Python ``Model`` evaluates only at a measured robot state and only for the end effector
(pylibfranka does not bind ``Model.pose`` or other frames), so what needs other frames or other
joint values uses the description's URDF through pinocchio, as RobotModel does: ``link_positions()``
(the link origins of this tick's q), ``forward(q)`` (the flange pose from the URDF times the robot's
``F_T_EE``, i.e. libfranka's definition of O_T_EE) and ``gravity_at(q)`` (the URDF's masses).

When there is no robot state (not connected yet, connection lost) or ``update`` is given joints
other than the backend's state of this tick, the whole update falls back to the URDF model
(:attr:`from_robot` tells which one the tick used).
"""

from __future__ import annotations

from typing import Any, Protocol

import eigenpy
import numpy as np
import pinocchio as pin

from vilc.server.description import RobotDescription
from vilc.server.model import LAMBDA_EPS, RobotModel

#: the largest robot-time step [s] over which J is differentiated (beyond it J̇ q̇ is taken as zero)
MAX_FD_STEP_S = 0.0055


class FrankaDynamics(Protocol):
    """libfranka's Model on a robot state; each returns a flat column-major list."""

    def mass(self, raw: Any) -> list[float]:
        """The mass matrix M [kg m²], 49 values, column-major (7, 7)."""

    def coriolis(self, raw: Any) -> list[float]:
        """The Coriolis torques C(q, dq) dq [Nm], 7 values."""

    def gravity(self, raw: Any) -> list[float]:
        """The gravity torques g(q) [Nm], 7 values."""

    def zero_jacobian(self, raw: Any) -> list[float]:
        """The end effector's Jacobian in the base frame, 42 values, column-major (6, 7)."""


class DynamicsSource(Protocol):
    """What the model reads each tick (the libfranka backend)."""

    state: Any  # the backend's RobotState (vilc), filled from raw_state
    raw_state: Any  # libfranka's RobotState of this tick, or None
    dynamics: FrankaDynamics | None


class LibfrankaModel(RobotModel):
    """Per-tick kinematics and dynamics of a real arm from libfranka's Model. Not thread-safe: one per loop."""

    def __init__(self, desc: RobotDescription, source: DynamicsSource, finger_width: float = 0.08) -> None:
        super().__init__(desc, finger_width)
        self.source = source
        self.flange_id = self.model.getFrameId(desc.flange_frame)
        data = self.model.createData()
        pin.framesForwardKinematics(self.model, data, pin.neutral(self.model))
        #: flange → end effector; the URDF's until the robot reports its own (RobotState.F_T_EE)
        self.F_T_EE = (data.oMf[self.flange_id].inverse() * data.oMf[self.ee_id]).homogeneous.copy()
        self.from_robot = False
        self._m49 = np.zeros(49)
        self._j42 = np.zeros(42)
        self._t16 = np.zeros(16)
        self._J_prev = np.zeros((6, self.n))
        self._dJ = np.zeros((6, self.n))
        self._t_prev = 0.0
        self._fd_seq = -2  # seq of the tick J_prev belongs to

    def update(self, q: np.ndarray, dq: np.ndarray, seq: int = 0) -> None:
        """Recompute for this tick: ``q``, ``dq`` must be the backend's state of the tick (see the module doc)."""
        src = self.source
        raw, dyn = src.raw_state, src.dynamics
        state = src.state
        if raw is None or dyn is None or not ((q is state.q or np.array_equal(q, state.q))
                                              and (dq is state.dq or np.array_equal(dq, state.dq))):
            super().update(q, dq, seq)
            self.from_robot = False
            self._fd_seq = -2
            self.dJ_dq[:] = 0.0
            return
        self.from_robot = True
        self._key = None  # the outputs below are the robot's, not the URDF model's at (q, dq)
        self.q[:] = q
        self.dq[:] = dq
        self.seq = seq
        n = self.n
        self._m49[:] = dyn.mass(raw)
        self.M[:] = self._m49.reshape(n, n).T  # column-major
        self._j42[:] = dyn.zero_jacobian(raw)
        self.J[:] = self._j42.reshape(n, 6).T
        self.coriolis[:] = dyn.coriolis(raw)
        self.gravity[:] = dyn.gravity(raw)
        self._t16[:] = raw.O_T_EE
        self.O_T_EE[:] = self._t16.reshape(4, 4).T
        self._t16[:] = raw.F_T_EE
        self.F_T_EE[:] = self._t16.reshape(4, 4).T
        np.dot(self.J, self.dq, out=self.twist)
        pin.framesForwardKinematics(self.model, self.data, self.q)  # link_positions()
        self._links_seq = -1
        self._differentiate_J(raw.time.to_sec(), seq)
        self._dyn_seq = -1

    def _differentiate_J(self, t: float, seq: int) -> None:
        if seq == self._fd_seq:  # the same tick again (engine reset): keep this tick's J̇ q̇
            return
        step = t - self._t_prev
        if seq == self._fd_seq + 1 and 0.0 < step <= MAX_FD_STEP_S:
            np.subtract(self.J, self._J_prev, out=self._dJ)
            self._dJ /= step
            np.dot(self._dJ, self.dq, out=self.dJ_dq)
        else:
            self.dJ_dq[:] = 0.0
        self._J_prev[:] = self.J
        self._t_prev = t
        self._fd_seq = seq

    def dynamics(self) -> None:
        """Lambda = (J M^-1 J^T)^-1 and M^-1 J^T for this tick (computed once, on first call); J̇ q̇ is from update()."""
        if not self.from_robot:
            super().dynamics()
            return
        if self._dyn_seq == self.seq:
            return
        if self._fast:  # J̇ q̇ is the finite difference's, from update()
            self._k.operational_inertia(self.M, self.J, LAMBDA_EPS, self._L_M, self.Minv_Jt, self.Lambda_inv, self._L_6,
                                        self.Lambda, self._col)
            self._dyn_seq = self.seq
            return
        self.M_llt = llt = eigenpy.LLT(self.M)
        self.Minv_Jt[:] = llt.solve(self.J.T)
        np.dot(self.J, self.Minv_Jt, out=self.Lambda_inv)
        self.Lambda_inv.flat[::7] += LAMBDA_EPS
        self.Lambda[:] = eigenpy.LLT(self.Lambda_inv).solve(self._eye6)
        self._dyn_seq = self.seq

    def forward(self, q: np.ndarray) -> np.ndarray:
        """End-effector pose for joints ``q``: the URDF's flange pose times the robot's F_T_EE, 4x4."""
        data = self.model.createData()
        pin.framesForwardKinematics(self.model, data, np.asarray(q, dtype=float))
        T: np.ndarray = data.oMf[self.flange_id].homogeneous @ self.F_T_EE
        return T
