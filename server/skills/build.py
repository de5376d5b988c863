"""Skill requests → skills: every parameter checked at the edge, every refusal naming its field.

Every part is registered in :mod:`.registry` with its proto message and builder; a member
without a builder, or an extension nobody registered, is refused with the list of valid ones, so an
unknown or unset type never reaches the loop.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vilc.protocol import geometry, limits, skill_pb2
from vilc.server.errors import Refusal
from vilc.server.skills import validate as v
from vilc.server.skills.base import FeedbackController, Space, TerminationHandler, TrajectoryGenerator
from vilc.server.skills.registry import REGISTRY, BuildContext, register
from vilc.server.skills.control.cartesian_impedance import CartesianImpedance
from vilc.server.skills.control.cartesian_law import CartesianLaw
from vilc.server.skills.control.damping import DampingRule
from vilc.server.skills.control.guide_mode import GuideMode
from vilc.server.skills.control.joint_impedance import JointImpedance
from vilc.server.skills.control.offset import OffsetRamp
from vilc.server.skills.control.torque import TorquePassThrough
from vilc.server.skills.termination.compose import All, Any, Never
from vilc.server.skills.termination.contact import Contact
from vilc.server.skills.termination.final import FinalJoints, FinalPose
from vilc.server.skills.termination.stream_timeout import StreamTimeout
from vilc.server.skills.termination.time_limit import TimeLimit
from vilc.server.skills.termination.walls import VirtualWalls
from vilc.server.skills.trajectory.hold import Hold
from vilc.server.skills.trajectory.min_jerk_joints import MinJerkJoints
from vilc.server.skills.trajectory.playback import PosePlayback
from vilc.server.skills.trajectory.pose_interpolation import LinearPose, MinJerkPose, RelativePose
from vilc.server.skills.trajectory.stream import JointStream, PoseStream

DEFAULT_TIME_BUFFER_S = 0.5  # a timed skill without termination ends this long after its trajectory
DEFAULT_STREAM_TIMEOUT_S = 1.0  # a streaming skill without termination ends after this silence
MAX_DURATION_S = limits.MAX_DURATION_S
MAX_PLAYBACK_SAMPLES = limits.MAX_PLAYBACK_SAMPLES


__all__ = ["REGISTRY", "BuildContext", "SkillSpec", "build"]
JOINT, CARTESIAN = frozenset({Space.JOINT}), frozenset({Space.CARTESIAN})


@dataclass
class SkillSpec:
    """A validated skill, not yet started."""

    name: str
    generator: TrajectoryGenerator
    controller: FeedbackController
    termination: TerminationHandler
    walls: list[VirtualWalls]
    stream_fields: frozenset[str]
    rise_limited: bool  # its stiffness varies while it runs (Theorem 1's rise limit applies)


# ---------------------------------------------------------------------------- generators

def _duration(field: str, value: float) -> float:
    return v.duration(field, value, positive_only=True)


@register("trajectory", skill_pb2.MinJerkJoints, name="min_jerk_joints", spaces=JOINT, builtin=True)
def _min_jerk_joints(m: skill_pb2.MinJerkJoints, ctx: BuildContext) -> TrajectoryGenerator:
    return MinJerkJoints(v.joints("q_goal", m.q_goal, ctx.desc), _duration("duration", m.duration))


@register("trajectory", skill_pb2.MinJerkPose, name="min_jerk_pose", spaces=CARTESIAN, builtin=True)
def _min_jerk_pose(m: skill_pb2.MinJerkPose, ctx: BuildContext) -> TrajectoryGenerator:
    p, R = v.pose("goal", m.goal)
    return MinJerkPose(p, R, _duration("duration", m.duration))


@register("trajectory", skill_pb2.LinearPose, name="linear_pose", spaces=CARTESIAN, builtin=True)
def _linear_pose(m: skill_pb2.LinearPose, ctx: BuildContext) -> TrajectoryGenerator:
    p, R = v.pose("goal", m.goal)
    return LinearPose(p, R, _duration("duration", m.duration))


@register("trajectory", skill_pb2.RelativePose, name="relative_pose", spaces=CARTESIAN, builtin=True)
def _relative_pose(m: skill_pb2.RelativePose, ctx: BuildContext) -> TrajectoryGenerator:
    if m.frame not in (skill_pb2.POSE_FRAME_BASE, skill_pb2.POSE_FRAME_EE):
        raise Refusal("frame", f"{m.frame} is not a PoseFrame; valid: POSE_FRAME_BASE (0), POSE_FRAME_EE (1)")
    if not len(m.delta.quaternion):
        dp = v.position("delta.position", m.delta.position)
        dR = np.eye(3)
    else:
        dp, dR = v.pose("delta", m.delta)
    return RelativePose(dp, dR, _duration("duration", m.duration), m.frame == skill_pb2.POSE_FRAME_EE, m.linear)


@register("trajectory", skill_pb2.PoseStream, name="pose_stream", spaces=CARTESIAN, builtin=True)
def _pose_stream(m: skill_pb2.PoseStream, ctx: BuildContext) -> TrajectoryGenerator:
    return PoseStream(m.velocity_feedforward)


@register("trajectory", skill_pb2.JointStream, name="joint_stream", spaces=JOINT, builtin=True)
def _joint_stream(m: skill_pb2.JointStream, ctx: BuildContext) -> TrajectoryGenerator:
    return JointStream(m.velocity_feedforward)


@register("trajectory", skill_pb2.PosePlayback, name="pose_playback", spaces=CARTESIAN, builtin=True)
def _pose_playback(m: skill_pb2.PosePlayback, ctx: BuildContext) -> TrajectoryGenerator:
    rate = v.in_range("rate_hz", m.rate_hz, 0.0, limits.MAX_RATE_HZ, " Hz", open_lower=True)
    if len(m.positions) == 0 or len(m.positions) % 3:
        raise Refusal("positions", f"has {len(m.positions)} values; expected N*3 (N >= 1 samples of x, y, z)")
    n = len(m.positions) // 3
    if n > MAX_PLAYBACK_SAMPLES:
        raise Refusal("positions", f"{n} samples is more than the limit {MAX_PLAYBACK_SAMPLES}")
    if len(m.quaternions) != 4 * n:
        raise Refusal("quaternions", f"has {len(m.quaternions)} values; expected {4 * n} (4 per position sample)")
    pos = np.asarray(m.positions, dtype=float).reshape(n, 3)
    quat = np.asarray(m.quaternions, dtype=float).reshape(n, 4)
    bad = np.flatnonzero(~np.all(np.isfinite(pos), axis=1))
    if bad.size:
        raise Refusal(f"positions[{bad[0]}]", "is not finite")
    bad = np.flatnonzero(~(np.linalg.norm(pos, axis=1) <= limits.MAX_POSITION_M))
    if bad.size:
        raise Refusal(f"positions[{bad[0]}]", f"is more than the limit {limits.MAX_POSITION_M} m from the base frame's origin")
    norms = np.linalg.norm(quat, axis=1)
    bad = np.flatnonzero(~(np.abs(norms - 1.0) <= v.UNIT_QUATERNION_TOLERANCE))
    if bad.size:
        raise Refusal(f"quaternions[{bad[0]}]", f"is not a unit quaternion (norm {norms[bad[0]]:.6g})")
    quat = quat / norms[:, None]
    offset = v.position("goal_offset", m.goal_offset) if len(m.goal_offset) else np.zeros(3)
    extend = v.duration("extend_s", m.extend_s)
    if np.any(offset != 0) and extend == 0:
        raise Refusal("extend_s", "is 0 but goal_offset is not: give the time [s] to move to the offset goal")
    stiffness = None
    if len(m.stiffness):
        if len(m.stiffness) != 3 * n:
            raise Refusal("stiffness", f"has {len(m.stiffness)} values; expected {3 * n} (k_x, k_y, k_z per sample)")
        stiffness = np.asarray(m.stiffness, dtype=float).reshape(n, 3)
        bad = np.flatnonzero(~np.all((stiffness >= 0) & (stiffness <= limits.MAX_IMPEDANCE), axis=1))
        if bad.size:
            raise Refusal(f"stiffness[{bad[0]}]", f"{stiffness[bad[0]].tolist()} has a negative, NaN or absurd value "
                                                 f"(the limit is {limits.MAX_IMPEDANCE:g} N/m)")
    if (n - 1) / rate + extend > MAX_DURATION_S:
        raise Refusal("positions", f"the playback lasts longer than {MAX_DURATION_S:.0f} s")
    return PosePlayback(pos, geometry.quat_to_matrix(quat), rate, offset, extend, stiffness, m.velocity_feedforward)


@register("trajectory", skill_pb2.Hold, name="hold", builtin=True)
def _hold(m: skill_pb2.Hold, ctx: BuildContext) -> TrajectoryGenerator:
    return Hold(Space.CARTESIAN)  # the space is settled once the controller is known


# ---------------------------------------------------------------------------- controllers


def nullspace_params(m: skill_pb2.NullSpace, ctx: BuildContext) -> tuple[np.ndarray | None, np.ndarray, np.ndarray | None]:
    """The null-space posture of a Cartesian controller: joints [rad] (7,) (None: where it starts),
    stiffness [Nm/rad] (7,) and damping [Nms/rad] (7,) (None: 2 sqrt(k))."""
    q = v.joints("nullspace.q", m.q, ctx.desc) if len(m.q) else None
    k = v.per_joint("nullspace.stiffness", m.stiffness, ctx.desc, ctx.config.nullspace_stiffness, upper=1000.0)
    d = v.per_joint("nullspace.damping", m.damping, ctx.desc, 2.0 * np.sqrt(k), upper=200.0) if len(m.damping) else None
    return q, k, d


def damping_rule(stiffness: np.ndarray | None, damping_values, damping_ratio: float | None, prefix: str = "") -> DampingRule:
    """The damping rule of a Cartesian controller: explicit ``damping_values`` (6 or 36 values) [Ns/m,
    Nms/rad], else ``damping_ratio`` zeta, else d = 2 sqrt(k). ``stiffness`` is not read."""
    if len(damping_values):
        D, _ = v.matrix6(f"{prefix}damping", damping_values)
        return DampingRule("explicit", D=D)
    if damping_ratio is not None:
        zeta = v.positive(f"{prefix}damping_ratio", damping_ratio, "a positive damping ratio")
        if zeta > 10:
            raise Refusal(f"{prefix}damping_ratio", f"{zeta} is above 10; typical values are 0.5 to 1.5")
        return DampingRule("ratio", zeta=zeta)
    return DampingRule("sqrt")


@register("controller", skill_pb2.JointImpedance, name="joint_impedance", builtin=True)
def _joint_impedance(m: skill_pb2.JointImpedance, ctx: BuildContext) -> FeedbackController:
    k = v.per_joint("stiffness", m.stiffness, ctx.desc, np.array(ctx.config.joint_stiffness), upper=5000.0)
    d = v.per_joint("damping", m.damping, ctx.desc, 0.0, upper=500.0) if len(m.damping) else None
    return JointImpedance(k, d, coriolis=not m.no_coriolis, acceleration_feedforward=m.acceleration_feedforward)


@register("controller", skill_pb2.CartesianImpedance, name="cartesian_impedance", builtin=True)
def _cartesian_impedance(m: skill_pb2.CartesianImpedance, ctx: BuildContext) -> FeedbackController:
    if not len(m.stiffness):
        raise Refusal("stiffness", "is missing: give 6 values (k_x, k_y, k_z [N/m], k_rx, k_ry, k_rz [Nm/rad]) or a 6x6 matrix")
    K, diagonal = v.matrix6("stiffness", m.stiffness)
    rule = damping_rule(K, m.damping, m.damping_ratio if m.HasField("damping_ratio") else None)
    K_M = None
    if m.inertia_shaping:
        if not len(m.inertia):
            raise Refusal("inertia", "inertia shaping needs the desired inertia K_M: 6 values or a 6x6 SPD matrix")
        K_M, _ = v.matrix6("inertia", m.inertia)
        if not np.all(np.linalg.eigvalsh(K_M) > 0):
            raise Refusal("inertia", "K_M must be positive definite (every value > 0)")
    elif len(m.inertia):
        raise Refusal("inertia", "is only used with inertia_shaping = true")
    q_null, k_null, d_null = nullspace_params(m.nullspace, ctx)
    law = CartesianLaw(inertia_shaping=m.inertia_shaping, K_M=K_M, geometric=m.geometric_stiffness,
                       coriolis=not m.no_coriolis, acceleration_feedforward=m.acceleration_feedforward,
                       q_null=q_null, K_null=k_null, D_null=d_null, max_error=max_pose_error(ctx))
    return CartesianImpedance(K, diagonal, rule, law, variable=m.variable, offset=offset_ramp(ctx))


def offset_ramp(ctx: BuildContext) -> OffsetRamp:
    """How fast a pose offset may move the target (safety.max_offset_speed), on the tick's period."""
    return OffsetRamp(ctx.config.safety.max_offset_speed, ctx.config.tick_s)


def max_pose_error(ctx: BuildContext) -> tuple[float, float]:
    """The Cartesian law's pose-error bound [m], [rad] (safety.max_position_error / max_rotation_error)."""
    return ctx.config.safety.max_position_error, ctx.config.safety.max_rotation_error


@register("controller", skill_pb2.GuideMode, name="guide_mode", builtin=True)
def _guide_mode(m: skill_pb2.GuideMode, ctx: BuildContext) -> FeedbackController:
    return GuideMode(v.per_joint("damping", m.damping, ctx.desc, 0.0, upper=50.0))


@register("controller", skill_pb2.TorquePassThrough, name="torque", builtin=True)
def _torque(m: skill_pb2.TorquePassThrough, ctx: BuildContext) -> FeedbackController:
    tau = v.joint_torques("tau", m.tau, ctx.desc) if len(m.tau) else np.zeros(ctx.desc.dof)
    return TorquePassThrough(tau)


@register("controller", skill_pb2.LearnedImpedance, name="learned_impedance", builtin=True)
def _learned_impedance(m: skill_pb2.LearnedImpedance, ctx: BuildContext) -> FeedbackController:
    from vilc.server.skills.control.learned import build_learned  # it uses this module's helpers

    return build_learned(m, ctx)


# ---------------------------------------------------------------------------- termination


class _TerminationBudget:
    """Counts a skill's termination items and walls while they are built (each is checked every tick)."""

    def __init__(self) -> None:
        self.items = 0


@register("termination", skill_pb2.TimeLimit, name="time", builtin=True)
def _time(m: skill_pb2.TimeLimit, ctx: BuildContext) -> TerminationHandler:
    return TimeLimit(v.duration("seconds", m.seconds), v.duration("buffer_s", m.buffer_s))


@register("termination", skill_pb2.FinalJoints, name="final_joints", builtin=True)
def _final_joints(m: skill_pb2.FinalJoints, ctx: BuildContext) -> TerminationHandler:
    q = v.joints("q", m.q, ctx.desc) if len(m.q) else None
    return FinalJoints(q, v.non_negative("position_tolerance", m.position_tolerance) or 1e-3,
                       v.non_negative("velocity_tolerance", m.velocity_tolerance) or 1e-2)


@register("termination", skill_pb2.FinalPose, name="final_pose", builtin=True)
def _final_pose(m: skill_pb2.FinalPose, ctx: BuildContext) -> TerminationHandler:
    p, R = v.pose("pose", m.pose) if m.HasField("pose") else (None, None)
    return FinalPose(p, R, v.non_negative("position_tolerance", m.position_tolerance) or 1e-3,
                     v.non_negative("rotation_tolerance", m.rotation_tolerance) or 1e-2,
                     v.non_negative("velocity_tolerance", m.velocity_tolerance) or 1e-2)


@register("termination", skill_pb2.Contact, name="contact", builtin=True)
def _contact(m: skill_pb2.Contact, ctx: BuildContext) -> TerminationHandler:
    wrench = v.vector("wrench", m.wrench, 6, lower=0.0) if len(m.wrench) else None
    torque = v.vector("torque", m.torque, ctx.desc.dof, lower=0.0) if len(m.torque) else None
    if wrench is None and torque is None:
        raise Refusal("", "needs wrench (6) and/or torque (7) thresholds")
    return Contact(wrench, torque)


@register("termination", skill_pb2.StreamTimeout, name="stream_timeout", builtin=True)
def _stream_timeout(m: skill_pb2.StreamTimeout, ctx: BuildContext) -> TerminationHandler:
    return StreamTimeout(v.duration("timeout_s", m.timeout_s, positive_only=True))


@register("termination", skill_pb2.VirtualWalls, name="walls", builtin=True)
def _walls(m: skill_pb2.VirtualWalls, ctx: BuildContext) -> TerminationHandler:
    lo = v.position("lower", m.lower)
    hi = v.position("upper", m.upper)
    bad = np.flatnonzero(~(lo < hi))
    if bad.size:
        raise Refusal(f"upper[{bad[0]}]", f"{hi[bad[0]]} is not above lower[{bad[0]}] = {lo[bad[0]]}")
    return VirtualWalls(lo, hi, m.include_links, v.duration("lookahead_s", m.lookahead_s))


COMPOSITIONS = ("any", "all")


def _termination(m: skill_pb2.Termination, ctx: BuildContext, field: str, walls: list[VirtualWalls],
                 budget: _TerminationBudget | None = None, depth: int = 1) -> TerminationHandler:
    budget = budget if budget is not None else _TerminationBudget()
    budget.items += 1
    if budget.items > limits.MAX_TERMINATION_ITEMS:
        raise Refusal(field, f"the skill has more than {limits.MAX_TERMINATION_ITEMS} termination items (the limit)")
    if depth > limits.MAX_TERMINATION_DEPTH:
        raise Refusal(field, f"any/all compositions are nested deeper than {limits.MAX_TERMINATION_DEPTH} (the limit)")
    kind = m.WhichOneof("kind")
    if kind is None:
        raise Refusal(field, f"is empty: set one of {', '.join(COMPOSITIONS + tuple(REGISTRY.names('termination')))}")
    if kind in COMPOSITIONS:
        sub = getattr(m, kind)
        f = f"{field}.{kind}"
        if not len(sub.items):
            raise Refusal(f"{f}.items", "is empty")
        if len(sub.items) > limits.MAX_TERMINATION_ITEMS:  # refused before any item is built
            raise Refusal(f"{f}.items", f"has {len(sub.items)} items; the limit is {limits.MAX_TERMINATION_ITEMS}")
        items = [_termination(item, ctx, f"{f}.items[{i}]", walls, budget, depth + 1) for i, item in enumerate(sub.items)]
        return Any(items) if kind == "any" else All(items)
    part, msg, f = REGISTRY.resolve("termination", m, kind, field)
    if part.builtin and part.name == "walls" and len(walls) >= limits.MAX_WALLS:
        raise Refusal(f, f"the skill has more than {limits.MAX_WALLS} virtual-wall boxes (the limit)")
    try:
        handler = part.build(msg, ctx)
    except Refusal as r:
        raise r.within(f) from None
    if isinstance(handler, VirtualWalls):
        walls.append(handler)
    return handler


def _compatible(gen: TrajectoryGenerator, ctrl: FeedbackController, gen_kind: str, ctrl_kind: str) -> None:
    if not gen.follow(ctrl.spaces):
        valid = REGISTRY.names("trajectory", ctrl.spaces)
        raise Refusal("start.trajectory", f"{gen_kind} gives {gen.space.name.lower()} targets, which {ctrl_kind} "
                                          f"cannot follow; with {ctrl_kind} use one of: {', '.join(valid)}")


def _part(kind, request: skill_pb2.SkillRequest, oneof: str, ctx: BuildContext):
    """Build the request's part of ``kind`` from its ``oneof``; (the part, its name)."""
    part, msg, field = REGISTRY.resolve(kind, request, request.WhichOneof(oneof), "start", f"start.{oneof}")
    try:
        return part.build(msg, ctx), part.name
    except Refusal as r:
        raise r.within(field) from None


def build(request: skill_pb2.SkillRequest, ctx: BuildContext) -> SkillSpec:
    """Validate a SkillRequest; raise Refusal with a field path under ``start.``."""
    v.name("start.name", request.name)
    gen, gen_kind = _part("trajectory", request, "trajectory", ctx)
    ctrl, ctrl_kind = _part("controller", request, "controller", ctx)
    _compatible(gen, ctrl, gen_kind, ctrl_kind)
    walls: list[VirtualWalls] = []
    if request.HasField("termination"):
        term = _termination(request.termination, ctx, "start.termination", walls)
    elif gen.duration is not None:
        term = TimeLimit(0.0, DEFAULT_TIME_BUFFER_S)
    elif gen.stream_fields:
        term = StreamTimeout(DEFAULT_STREAM_TIMEOUT_S)
    else:
        term = Never()
    for wall in walls:
        outside = gen.outside(wall.lower, wall.upper)
        if outside is not None:
            raise Refusal(f"start.{request.WhichOneof('trajectory')}.{outside[0]}", outside[1])
    stream_fields = gen.stream_fields | ctrl.stream_fields | term.stream_fields
    varying = gen.caps.varying or ctrl.caps.varying
    return SkillSpec(request.name or f"{gen_kind}+{ctrl_kind}", gen, ctrl, term, walls, stream_fields, varying)
