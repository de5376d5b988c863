"""Virtual walls: a box the end effector (and, optionally, every link origin) must stay inside.

It fires *before* the wall is crossed: when the position extrapolated ``lookahead_s`` ahead at the
current velocity leaves the box; the arm then holds where it is and stops short of the wall.
Pose targets outside the box are refused at the edge (see the engine's validation).
"""

from __future__ import annotations

import numpy as np

from vilc.protocol import common_pb2
from vilc.server.skills.base import Command, Desired, Ending, TerminationHandler, TickContext

DEFAULT_LOOKAHEAD_S = 0.05


class VirtualWalls(TerminationHandler):
    def __init__(self, lower: np.ndarray, upper: np.ndarray, include_links: bool, lookahead_s: float) -> None:
        self.lower = np.asarray(lower, float).copy()
        self.upper = np.asarray(upper, float).copy()
        self.include_links = include_links
        self.lookahead_s = lookahead_s if lookahead_s > 0 else DEFAULT_LOOKAHEAD_S

    def contains(self, p: np.ndarray) -> bool:
        """Whether position ``p`` [m] (3,) lies in the box [lower, upper]."""
        return bool(np.all(p >= self.lower) and np.all(p <= self.upper))

    def check(self, ctx: TickContext, desired: Desired, command: Command) -> Ending | None:
        model = ctx.model
        ahead = model.position + self.lookahead_s * model.twist[:3]
        if not self.contains(ahead):
            return Ending(common_pb2.TERMINATION_VIRTUAL_WALL,
                          f"end effector would leave the walls [{self.lower.round(3).tolist()}, "
                          f"{self.upper.round(3).tolist()}] within {self.lookahead_s * 1e3:.0f} ms; holding")
        if self.include_links:
            links = model.link_positions()
            inside = np.all((links >= self.lower) & (links <= self.upper), axis=1)
            if not inside.all():
                i = int(np.argmin(inside))
                return Ending(common_pb2.TERMINATION_VIRTUAL_WALL,
                              f"link {model.desc.link_frames[i]} left the walls; holding")
        return None
