"""Ends the skill once the generator is finished and the arm has arrived: joints, or pose,
within tolerances and nearly at rest."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from vilc.protocol import common_pb2
from vilc.server.skills.base import Command, Desired, Ending, TerminationHandler, TickContext


class FinalJoints(TerminationHandler):
    def __init__(self, q: np.ndarray | None, position_tolerance: float, velocity_tolerance: float) -> None:
        self.q = None if q is None else np.asarray(q, float).copy()
        self.tol = float(position_tolerance)
        self.vtol = float(velocity_tolerance)

    def check(self, ctx: TickContext, desired: Desired, command: Command) -> Ending | None:
        if not desired.finished:
            return None
        goal = self.q if self.q is not None else desired.goal_q
        if goal is None:
            return None
        err = float(np.max(np.abs(ctx.state.q - goal)))
        vel = float(np.max(np.abs(ctx.state.dq)))
        if err <= self.tol and vel <= self.vtol:
            return Ending(common_pb2.TERMINATION_FINAL_JOINTS,
                          f"joints within {self.tol:g} rad of the goal (max error {err:.2e} rad)")
        return None


class FinalPose(TerminationHandler):
    def __init__(self, position: np.ndarray | None, rotation: np.ndarray | None, position_tolerance: float,
                 rotation_tolerance: float, velocity_tolerance: float) -> None:
        self.position = None if position is None else np.asarray(position, float).copy()
        self.rotation = None if rotation is None else np.asarray(rotation, float).copy()
        self.tol = float(position_tolerance)
        self.rtol = float(rotation_tolerance)
        self.vtol = float(velocity_tolerance)

    def check(self, ctx: TickContext, desired: Desired, command: Command) -> Ending | None:
        if not desired.finished:
            return None
        p = self.position if self.position is not None else desired.goal_position
        R = self.rotation if self.rotation is not None else desired.goal_rotation
        if p is None or R is None:
            return None
        model = ctx.model
        err = float(np.linalg.norm(model.position - p))
        rot = float(np.linalg.norm(pin.log3(R.T @ model.rotation)))
        vel = float(np.linalg.norm(model.twist[:3]))
        if err <= self.tol and rot <= self.rtol and vel <= self.vtol:
            return Ending(common_pb2.TERMINATION_FINAL_POSE,
                          f"pose within {self.tol:g} m / {self.rtol:g} rad of the goal (error {err:.2e} m, {rot:.2e} rad)")
        return None
