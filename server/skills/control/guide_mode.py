"""Guide mode: gravity compensation only (the backend's), so a person can move the arm (SPEC §2).
An optional joint damping makes it calmer to teach with: ``tau = -D dq``."""

from __future__ import annotations

import numpy as np

from vilc.server.skills.base import Command, Desired, FeedbackController, Impedance, TickContext


class GuideMode(FeedbackController):
    def __init__(self, damping: np.ndarray) -> None:
        self.damping_q = np.asarray(damping, float).copy()

    def impedance(self, ctx: TickContext, desired: Desired, out: Impedance) -> None:
        out.K[:] = 0.0
        out.D[:] = 0.0
        out.K_q[:] = 0.0
        out.D_q[:] = self.damping_q

    def torque(self, ctx: TickContext, desired: Desired, imp: Impedance, out: Command) -> None:
        np.multiply(self.damping_q, ctx.state.dq, out=out.tau)
        np.negative(out.tau, out=out.tau)
        out.wrench[:] = 0.0
        out.coriolis_wrench[:] = 0.0
