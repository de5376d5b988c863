"""Joint-torque pass-through: a constant torque, or the newest streamed one (gravity excluded).
The safety layer still clamps and rate-limits it."""

from __future__ import annotations

import numpy as np

from vilc.server.skills.base import Command, Desired, FeedbackController, Impedance, TickContext


class TorquePassThrough(FeedbackController):
    stream_fields = frozenset({"tau"})

    def __init__(self, tau: np.ndarray) -> None:
        self.tau = np.asarray(tau, float).copy()

    def impedance(self, ctx: TickContext, desired: Desired, out: Impedance) -> None:
        out.K[:] = 0.0
        out.D[:] = 0.0
        out.K_q[:] = 0.0
        out.D_q[:] = 0.0

    def torque(self, ctx: TickContext, desired: Desired, imp: Impedance, out: Command) -> None:
        sample = ctx.stream
        if sample is not None and sample.tau is not None:
            self.tau[:] = sample.tau
        out.tau[:] = self.tau
        out.wrench[:] = 0.0
        out.coriolis_wrench[:] = 0.0
