"""Stream generators: the newest streamed target wins (no interpolation, no queue).

Until the first message arrives the arm holds where it was when the skill started. With velocity
feed-forward the streamed twist (or joint velocity) becomes the desired velocity.
"""

from __future__ import annotations

import numpy as np

from vilc.server.skills.base import Desired, Space, TickContext, TrajectoryGenerator


class PoseStream(TrajectoryGenerator):
    space = Space.CARTESIAN
    stream_fields = frozenset({"pose", "twist"})

    def __init__(self, velocity_feedforward: bool) -> None:
        self.velocity_feedforward = velocity_feedforward
        self.position = np.zeros(3)
        self.rotation = np.eye(3)

    def start(self, ctx: TickContext) -> None:
        self.position[:] = ctx.model.position
        self.rotation[:] = ctx.model.rotation

    def step(self, ctx: TickContext, out: Desired) -> None:
        sample = ctx.stream
        out.space = Space.CARTESIAN
        out.twist[:] = 0.0
        out.accel[:] = 0.0
        if sample is not None and sample.position is not None:
            self.position[:] = sample.position
            self.rotation[:] = sample.rotation
            if self.velocity_feedforward and sample.twist is not None:
                out.twist[:] = sample.twist
        out.position[:] = self.position
        out.rotation[:] = self.rotation
        out.finished = False
        out.goal_position = self.position
        out.goal_rotation = self.rotation


class JointStream(TrajectoryGenerator):
    space = Space.JOINT
    stream_fields = frozenset({"q", "dq"})

    def __init__(self, velocity_feedforward: bool) -> None:
        self.velocity_feedforward = velocity_feedforward
        self.q = np.zeros(7)

    def start(self, ctx: TickContext) -> None:
        self.q[:] = ctx.state.q

    def step(self, ctx: TickContext, out: Desired) -> None:
        sample = ctx.stream
        out.space = Space.JOINT
        out.dq[:] = 0.0
        out.ddq[:] = 0.0
        if sample is not None and sample.q is not None:
            self.q[:] = sample.q
            if self.velocity_feedforward and sample.dq is not None:
                out.dq[:] = sample.dq
        out.q[:] = self.q
        out.finished = False
        out.goal_q = self.q
