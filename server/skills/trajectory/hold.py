"""Hold the joints or the end-effector pose of a given moment (the idle skill's generator)."""

from __future__ import annotations

import numpy as np

from vilc.server import kernels
from vilc.server.skills.base import Desired, Space, TickContext, TrajectoryGenerator


class Hold(TrajectoryGenerator):
    """Hold a fixed target. Without one, hold what the arm measures when the skill starts."""

    def __init__(self, space: Space = Space.CARTESIAN, q: np.ndarray | None = None,
                 position: np.ndarray | None = None, rotation: np.ndarray | None = None) -> None:
        self.space = space
        self.q = None if q is None else np.asarray(q, float).copy()
        self.position = None if position is None else np.asarray(position, float).copy()
        self.rotation = None if rotation is None else np.asarray(rotation, float).copy()
        self._fast = kernels.compiled()
        if self._fast:
            from vilc.server.kernels import trajectory as ktraj

            self._hold = ktraj.hold

    def follow(self, spaces: frozenset[Space]) -> bool:
        """Hold the pose when the controller follows Cartesian targets, else the joints; always True."""
        self.space = Space.JOINT if Space.CARTESIAN not in spaces else Space.CARTESIAN
        return True

    def start(self, ctx: TickContext) -> None:
        if self.q is None:
            self.q = ctx.state.q.copy()
        if self.position is None or self.rotation is None:
            self.position = ctx.model.position.copy()
            self.rotation = ctx.model.rotation.copy()

    def step(self, ctx: TickContext, out: Desired) -> None:
        out.space = self.space
        if self._fast:
            self._hold(self.q, self.position, self.rotation, out.q, out.dq, out.ddq, out.position, out.rotation,
                       out.twist, out.accel)
            out.finished = True
            out.goal_q = self.q
            out.goal_position = self.position
            out.goal_rotation = self.rotation
            return
        out.q[:] = self.q
        out.dq[:] = 0.0
        out.ddq[:] = 0.0
        out.position[:] = self.position
        out.rotation[:] = self.rotation
        out.twist[:] = 0.0
        out.accel[:] = 0.0
        out.finished = True
        out.goal_q = self.q
        out.goal_position = self.position
        out.goal_rotation = self.rotation
