"""A feedback controller added by one module plus its proto message (``joint_spring.proto``): a joint
spring towards a fixed posture, ``tau = k (q* - q) - d dq`` [Nm]. The server loads it with
``vilc-server --plugin tests.plugins.joint_spring``; a client sends its message packed in
``SkillRequest.custom_controller``. It also streams: a stream message's ``q`` moves the posture.
When it ends normally, the idle hold is the same spring, so the arm keeps going to ``q*``."""

from __future__ import annotations

import numpy as np

from tests.plugins import joint_spring_pb2
from vilc.server.errors import Refusal
from vilc.server.skills import validate as v
from vilc.server.skills.base import Command, Desired, FeedbackController, Impedance, Space, TickContext
from vilc.server.skills.registry import BuildContext, register


class JointSpring(FeedbackController):
    spaces = frozenset({Space.JOINT})
    stream_fields = frozenset({"q"})

    def __init__(self, q: np.ndarray, stiffness: float, damping: float) -> None:
        self.q = np.asarray(q, float).copy()  # [rad], shape (7,)
        self.k = float(stiffness)  # [Nm/rad]
        self.d = float(damping)  # [Nms/rad]

    def hold(self, imp: Impedance) -> FeedbackController:
        return JointSpring(self.q, self.k, self.d)

    def impedance(self, ctx: TickContext, desired: Desired, out: Impedance) -> None:
        if ctx.stream is not None and ctx.stream.q is not None:
            self.q[:] = ctx.stream.q
        out.K[:] = 0.0
        out.D[:] = 0.0
        out.K_q[:] = self.k
        out.D_q[:] = self.d

    def torque(self, ctx: TickContext, desired: Desired, imp: Impedance, out: Command) -> None:
        s = ctx.state
        np.subtract(self.q, s.q, out=out.tau)
        out.tau *= self.k
        out.tau -= self.d * s.dq
        out.tau += ctx.model.coriolis
        out.wrench[:] = 0.0
        out.coriolis_wrench[:] = 0.0


@register("controller", joint_spring_pb2.JointSpring)
def build(m: joint_spring_pb2.JointSpring, ctx: BuildContext) -> FeedbackController:
    if not 0 < m.stiffness <= 500:  # written so that NaN is refused too
        raise Refusal("stiffness", f"{m.stiffness} is not in (0, 500] Nm/rad")
    return JointSpring(v.joints("q", m.q, ctx.desc), m.stiffness, v.non_negative("damping", m.damping))
