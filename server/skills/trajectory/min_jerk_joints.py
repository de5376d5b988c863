"""Minimum-jerk joint trajectory from the joints at the start to a goal."""

from __future__ import annotations

import numpy as np

from vilc.server import kernels
from vilc.server.skills.base import Desired, Space, TickContext, TrajectoryGenerator
from vilc.server.skills.trajectory.profiles import min_jerk


class MinJerkJoints(TrajectoryGenerator):
    space = Space.JOINT
    duration: float  # always timed [s]

    def __init__(self, q_goal: np.ndarray, duration: float) -> None:
        self.q_goal = np.asarray(q_goal, dtype=float).copy()
        self.duration = float(duration)
        self.q0 = np.zeros_like(self.q_goal)
        self._delta = np.zeros_like(self.q_goal)
        self._fast = kernels.compiled()
        if self._fast:
            from vilc.server.kernels import trajectory as ktraj

            self._step = ktraj.joint_interpolation
            self._profile = ktraj.MIN_JERK

    def start(self, ctx: TickContext) -> None:
        self.q0[:] = ctx.state.q
        np.subtract(self.q_goal, self.q0, out=self._delta)

    def step(self, ctx: TickContext, out: Desired) -> None:
        if self._fast:
            self._step(ctx.t, self.duration, self._profile, self.q0, self._delta, out.q, out.dq, out.ddq)
            out.space = Space.JOINT
            out.finished = ctx.t >= self.duration
            out.goal_q = self.q_goal
            return
        s, ds, dds = min_jerk(ctx.t, self.duration)
        out.space = Space.JOINT
        np.multiply(self._delta, s, out=out.q)
        out.q += self.q0
        np.multiply(self._delta, ds, out=out.dq)
        np.multiply(self._delta, dds, out=out.ddq)
        out.finished = ctx.t >= self.duration
        out.goal_q = self.q_goal
