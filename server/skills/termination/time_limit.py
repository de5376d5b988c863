"""Ends the skill at a fixed skill time: the given seconds, or the generator's duration, plus a buffer."""

from __future__ import annotations

from vilc.protocol import common_pb2
from vilc.server.skills.base import Command, Desired, Ending, TerminationHandler, TickContext, TrajectoryGenerator


class TimeLimit(TerminationHandler):
    def __init__(self, seconds: float, buffer_s: float = 0.0) -> None:
        self.seconds = float(seconds)
        self.buffer_s = float(buffer_s)
        self.limit = self.seconds + self.buffer_s

    def start(self, ctx: TickContext, generator: TrajectoryGenerator) -> None:
        base = self.seconds if self.seconds > 0 else (generator.duration or 0.0)
        self.limit = base + self.buffer_s

    def check(self, ctx: TickContext, desired: Desired, command: Command) -> Ending | None:
        if ctx.t >= self.limit - 1e-9:
            return Ending(common_pb2.TERMINATION_TIME, f"time limit {self.limit:.3f} s reached")
        return None
