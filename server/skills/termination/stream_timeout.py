"""Ends a streaming skill when no stream message has arrived for ``timeout_s`` of robot time
(counted from the skill's start until the first message). The arm then holds where it is, from the
tick on which the timeout is reached."""

from __future__ import annotations

from vilc.protocol import common_pb2
from vilc.server.skills.base import Command, Desired, Ending, TerminationHandler, TickContext


class StreamTimeout(TerminationHandler):
    def __init__(self, timeout_s: float) -> None:
        self.timeout_s = float(timeout_s)

    def check(self, ctx: TickContext, desired: Desired, command: Command) -> Ending | None:
        age = min(ctx.stream_age, ctx.t)
        # the tick on which it fires is inside the timeout: with 20 ms it fires on the 20th tick after
        # the last message's (whose hold then commands at 20 ms), not the 21st; ages lie on the tick grid
        if age > self.timeout_s - 0.5 * ctx.dt:
            return Ending(common_pb2.TERMINATION_STREAM_TIMEOUT,
                          f"no stream message for {age * 1e3:.0f} ms (timeout {self.timeout_s * 1e3:.0f} ms); holding the pose")
        return None
