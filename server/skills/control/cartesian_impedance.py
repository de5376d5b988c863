"""Cartesian impedance control: constant or variable (streamed) stiffness and damping.

The law is :mod:`.cartesian_law`. With ``variable``, each tick takes the newest streamed
stiffness (and damping, else the damping rule) — the thesis's variable impedance control; a
playback trajectory's own per-sample stiffness profile is used the same way. A variable controller
also takes a streamed ``pose_offset`` (VICES's other half: a shift of the generator's desired
position, kept until the next one), so that a policy can press with a set force through a playback.
"""

from __future__ import annotations

import numpy as np

from vilc.server import kernels

from vilc.server.skills.base import Capabilities, Command, Desired, FeedbackController, Impedance, Space, TickContext
from vilc.server.skills.control.cartesian_law import CartesianLaw
from vilc.server.skills.control.damping import DampingRule
from vilc.server.skills.control.offset import OffsetRamp


class CartesianLawController(FeedbackController):
    """A controller whose impedance drives :class:`.CartesianLaw`; subclasses give ``impedance``."""

    spaces = frozenset({Space.CARTESIAN})
    caps = Capabilities(cartesian=True)
    rule: DampingRule
    law: CartesianLaw

    def start(self, ctx: TickContext) -> None:
        self.law.start(ctx)

    def damping(self, ctx: TickContext, out: Impedance) -> None:
        self.rule.derive(out)

    def torque(self, ctx: TickContext, desired: Desired, imp: Impedance, out: Command) -> None:
        self.law.torque(ctx, desired, imp, out)


class CartesianImpedance(CartesianLawController):
    def __init__(self, K: np.ndarray, diagonal: bool, rule: DampingRule, law: CartesianLaw,
                 variable: bool = False, offset: OffsetRamp | None = None) -> None:
        self.K0 = np.asarray(K, float).copy()
        self.diagonal0 = diagonal
        self.rule = rule
        self.law = law
        self.variable = variable
        self.stream_fields = frozenset({"stiffness", "damping", "pose_offset"}) if variable else frozenset()
        self.caps = Capabilities(cartesian=True, varying=variable)
        self.K = self.K0.copy()
        self.diagonal = diagonal
        self.D_stream: np.ndarray | None = None
        self.offset: np.ndarray | None = None  # [m] (3,) the newest streamed pose offset ...
        # ... followed at a bounded speed (a variable controller only: nothing else takes an offset)
        self.ramp = (offset or OffsetRamp.default()) if variable else None
        self._fast = kernels.compiled()
        if self._fast:
            from vilc.server.kernels.impedance import target_stiffness

            self._target = target_stiffness

    def hold(self, imp: Impedance) -> FeedbackController:
        """Hold with the last tick's bounded stiffness and damping, without inertia shaping."""
        law = self.law
        return CartesianImpedance(imp.K.copy(), imp.diagonal, DampingRule("explicit", D=imp.D.copy()),
                                  CartesianLaw(inertia_shaping=False, geometric=law.geometric, coriolis=law.coriolis,
                                               K_null=law.K_null, D_null=law.D_null, max_error=law.max_error))

    def impedance(self, ctx: TickContext, desired: Desired, out: Impedance) -> None:
        sample = ctx.stream
        if self.variable and sample is not None and sample.stiffness is not None:
            self.K = sample.stiffness
            self.diagonal = sample.stiffness_diagonal
            self.D_stream = sample.damping
        if self.variable and sample is not None and sample.pose_offset is not None:
            self.offset = sample.pose_offset
        if self.offset is not None and self.ramp is not None:
            desired.position += self.ramp.follow(self.offset)
        out.diagonal = self.diagonal
        if self._fast:
            self._target(self.K, desired.stiffness, out.K, out.K_q, out.D_q)
        else:
            out.K[:] = self.K
            if not np.isnan(desired.stiffness[0]):  # the trajectory's own translational profile
                for i in range(3):
                    out.K[i, i] = desired.stiffness[i]
        self.rule.prepare(ctx, out)
        if self.D_stream is not None:
            out.derive_damping = False
            out.D[:] = self.D_stream
        if not self._fast:
            out.K_q[:] = 0.0
            out.D_q[:] = 0.0
