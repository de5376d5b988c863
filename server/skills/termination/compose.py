"""Composition: ``Any`` fires when one of its handlers fires, ``All`` when all hold on the same tick.
(A client's stop request ends any skill; the engine handles it before the handlers run.)"""

from __future__ import annotations

from vilc.server.skills.base import Command, Desired, Ending, TerminationHandler, TickContext, TrajectoryGenerator


class Any(TerminationHandler):
    def __init__(self, items: list[TerminationHandler]) -> None:
        self.items = items
        self.stream_fields = frozenset().union(*(i.stream_fields for i in items)) if items else frozenset()

    def start(self, ctx: TickContext, generator: TrajectoryGenerator) -> None:
        for item in self.items:
            item.start(ctx, generator)

    def check(self, ctx: TickContext, desired: Desired, command: Command) -> Ending | None:
        for item in self.items:
            ending = item.check(ctx, desired, command)
            if ending is not None:
                return ending
        return None


class All(Any):
    def check(self, ctx: TickContext, desired: Desired, command: Command) -> Ending | None:
        endings = []
        for item in self.items:
            ending = item.check(ctx, desired, command)
            if ending is None:
                return None
            endings.append(ending)
        if not endings:
            return None
        return Ending(endings[0].reason, " and ".join(e.detail for e in endings))


class Never(TerminationHandler):
    """No termination of its own (streams without a timeout, the idle hold)."""

    def check(self, ctx: TickContext, desired: Desired, command: Command) -> Ending | None:
        return None
