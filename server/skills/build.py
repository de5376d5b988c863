"""Skill requests → skills: every parameter checked at the edge, every refusal naming its field.

The registries map each ``oneof`` member of ``SkillRequest`` to a builder; a member without a
builder is refused with the list of valid ones, so an unknown or unset type never reaches the loop.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from vilc.protocol import common_pb2, geometry, limits, skill_pb2
from vilc.server.config import ServerConfig
from vilc.server.description import RobotDescription
from vilc.server.errors import Refusal
from vilc.server.skills import validate as v
from vilc.server.skills.base import FeedbackController, Space, TerminationHandler, TrajectoryGenerator
from vilc.server.skills.control.cartesian_impedance import CartesianImpedance
from vilc.server.skills.control.cartesian_law import CartesianLaw
from vilc.server.skills.control.damping import DampingRule
from vilc.server.skills.control.guide_mode import GuideMode
from vilc.server.skills.control.joint_impedance import JointImpedance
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


@dataclass
class BuildContext:
    desc: RobotDescription
    config: ServerConfig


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


def _min_jerk_joints(m: skill_pb2.MinJerkJoints, ctx: BuildContext) -> TrajectoryGenerator:
    return MinJerkJoints(v.joints("q_goal", m.q_goal, ctx.desc), _duration("duration", m.duration))


def _min_jerk_pose(m: skill_pb2.MinJerkPose, ctx: BuildContext) -> TrajectoryGenerator:
    p, R = v.pose("goal", m.goal)
    return MinJerkPose(p, R, _duration("duration", m.duration))


def _linear_pose(m: skill_pb2.LinearPose, ctx: BuildContext) -> TrajectoryGenerator:
    p, R = v.pose("goal", m.goal)
    return LinearPose(p, R, _duration("duration", m.duration))


def _relative_pose(m: skill_pb2.RelativePose, ctx: BuildContext) -> TrajectoryGenerator:
    if m.frame not in (skill_pb2.POSE_FRAME_BASE, skill_pb2.POSE_FRAME_EE):
        raise Refusal("frame", f"{m.frame} is not a PoseFrame; valid: POSE_FRAME_BASE (0), POSE_FRAME_EE (1)")
    if not len(m.delta.quaternion):
        dp = v.position("delta.position", m.delta.position)
        dR = np.eye(3)
    else:
        dp, dR = v.pose("delta", m.delta)
    return RelativePose(dp, dR, _duration("duration", m.duration), m.frame == skill_pb2.POSE_FRAME_EE, m.linear)


def _pose_stream(m: skill_pb2.PoseStream, ctx: BuildContext) -> TrajectoryGenerator:
    return PoseStream(m.velocity_feedforward)


def _joint_stream(m: skill_pb2.JointStream, ctx: BuildContext) -> TrajectoryGenerator:
    return JointStream(m.velocity_feedforward)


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


def _hold(m: skill_pb2.Hold, ctx: BuildContext) -> TrajectoryGenerator:
    return Hold(Space.CARTESIAN)  # the space is settled once the controller is known


GENERATORS: dict[str, Callable] = {
    "min_jerk_joints": _min_jerk_joints,
    "min_jerk_pose": _min_jerk_pose,
    "linear_pose": _linear_pose,
    "relative_pose": _relative_pose,
    "pose_stream": _pose_stream,
    "joint_stream": _joint_stream,
    "pose_playback": _pose_playback,
    "hold": _hold,
}

# ---------------------------------------------------------------------------- controllers


def nullspace_params(m: skill_pb2.NullSpace, ctx: BuildContext) -> tuple[np.ndarray | None, np.ndarray, np.ndarray | None]:
    q = v.joints("nullspace.q", m.q, ctx.desc) if len(m.q) else None
    k = v.per_joint("nullspace.stiffness", m.stiffness, ctx.desc, ctx.config.nullspace_stiffness, upper=1000.0)
    d = v.per_joint("nullspace.damping", m.damping, ctx.desc, 2.0 * np.sqrt(k), upper=200.0) if len(m.damping) else None
    return q, k, d


def damping_rule(stiffness: np.ndarray, damping_values, damping_ratio: float | None, prefix: str = "") -> DampingRule:
    if len(damping_values):
        D, _ = v.matrix6(f"{prefix}damping", damping_values)
        return DampingRule("explicit", D=D)
    if damping_ratio is not None:
        zeta = v.positive(f"{prefix}damping_ratio", damping_ratio, "a positive damping ratio")
        if zeta > 10:
            raise Refusal(f"{prefix}damping_ratio", f"{zeta} is above 10; typical values are 0.5 to 1.5")
        return DampingRule("ratio", zeta=zeta)
    return DampingRule("sqrt")


def _joint_impedance(m: skill_pb2.JointImpedance, ctx: BuildContext) -> FeedbackController:
    k = v.per_joint("stiffness", m.stiffness, ctx.desc, np.array(ctx.config.joint_stiffness), upper=5000.0)
    d = v.per_joint("damping", m.damping, ctx.desc, 0.0, upper=500.0) if len(m.damping) else None
    return JointImpedance(k, d, coriolis=not m.no_coriolis, acceleration_feedforward=m.acceleration_feedforward)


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
    return CartesianImpedance(K, diagonal, rule, law, variable=m.variable)


def max_pose_error(ctx: BuildContext) -> tuple[float, float]:
    """The Cartesian law's pose-error bound [m], [rad] (safety.max_position_error / max_rotation_error)."""
    return ctx.config.safety.max_position_error, ctx.config.safety.max_rotation_error


def _guide_mode(m: skill_pb2.GuideMode, ctx: BuildContext) -> FeedbackController:
    return GuideMode(v.per_joint("damping", m.damping, ctx.desc, 0.0, upper=50.0))


def _torque(m: skill_pb2.TorquePassThrough, ctx: BuildContext) -> FeedbackController:
    tau = v.joint_torques("tau", m.tau, ctx.desc) if len(m.tau) else np.zeros(ctx.desc.dof)
    return TorquePassThrough(tau)


def _learned_impedance(m: skill_pb2.LearnedImpedance, ctx: BuildContext) -> FeedbackController:
    from vilc.server.skills.control.learned import build_learned  # it uses this module's helpers

    return build_learned(m, ctx)


CONTROLLERS: dict[str, Callable] = {
    "joint_impedance": _joint_impedance,
    "cartesian_impedance": _cartesian_impedance,
    "guide_mode": _guide_mode,
    "torque": _torque,
    "learned_impedance": _learned_impedance,
}

# ---------------------------------------------------------------------------- termination


class _TerminationBudget:
    """Counts a skill's termination items and walls while they are built (each is checked every tick)."""

    def __init__(self) -> None:
        self.items = 0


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
        raise Refusal(field, "is empty: set one of any, all, time, final_joints, final_pose, contact, stream_timeout, walls")
    sub = getattr(m, kind)
    f = f"{field}.{kind}"
    if kind in ("any", "all"):
        if not len(sub.items):
            raise Refusal(f"{f}.items", "is empty")
        if len(sub.items) > limits.MAX_TERMINATION_ITEMS:  # refused before any item is built
            raise Refusal(f"{f}.items", f"has {len(sub.items)} items; the limit is {limits.MAX_TERMINATION_ITEMS}")
        items = [_termination(item, ctx, f"{f}.items[{i}]", walls, budget, depth + 1) for i, item in enumerate(sub.items)]
        return Any(items) if kind == "any" else All(items)
    if kind == "time":
        return TimeLimit(v.duration(f"{f}.seconds", sub.seconds), v.duration(f"{f}.buffer_s", sub.buffer_s))
    if kind == "final_joints":
        q = v.joints(f"{f}.q", sub.q, ctx.desc) if len(sub.q) else None
        return FinalJoints(q, v.non_negative(f"{f}.position_tolerance", sub.position_tolerance) or 1e-3,
                           v.non_negative(f"{f}.velocity_tolerance", sub.velocity_tolerance) or 1e-2)
    if kind == "final_pose":
        p, R = v.pose(f"{f}.pose", sub.pose) if sub.HasField("pose") else (None, None)
        return FinalPose(p, R, v.non_negative(f"{f}.position_tolerance", sub.position_tolerance) or 1e-3,
                         v.non_negative(f"{f}.rotation_tolerance", sub.rotation_tolerance) or 1e-2,
                         v.non_negative(f"{f}.velocity_tolerance", sub.velocity_tolerance) or 1e-2)
    if kind == "contact":
        wrench = v.vector(f"{f}.wrench", sub.wrench, 6, lower=0.0) if len(sub.wrench) else None
        torque = v.vector(f"{f}.torque", sub.torque, ctx.desc.dof, lower=0.0) if len(sub.torque) else None
        if wrench is None and torque is None:
            raise Refusal(f, "needs wrench (6) and/or torque (7) thresholds")
        return Contact(wrench, torque)
    if kind == "stream_timeout":
        return StreamTimeout(v.duration(f"{f}.timeout_s", sub.timeout_s, positive_only=True))
    if kind == "walls":
        if len(walls) >= limits.MAX_WALLS:
            raise Refusal(f, f"the skill has more than {limits.MAX_WALLS} virtual-wall boxes (the limit)")
        lo = v.position(f"{f}.lower", sub.lower)
        hi = v.position(f"{f}.upper", sub.upper)
        bad = np.flatnonzero(~(lo < hi))
        if bad.size:
            raise Refusal(f"{f}.upper[{bad[0]}]", f"{hi[bad[0]]} is not above lower[{bad[0]}] = {lo[bad[0]]}")
        wall = VirtualWalls(lo, hi, sub.include_links, v.duration(f"{f}.lookahead_s", sub.lookahead_s))
        walls.append(wall)
        return wall
    raise Refusal(field, f"unknown termination {kind!r}")  # pragma: no cover - oneof is closed


def _compatible(gen: TrajectoryGenerator, ctrl: FeedbackController, gen_kind: str, ctrl_kind: str) -> None:
    if isinstance(gen, Hold):
        gen.space = Space.JOINT if Space.CARTESIAN not in ctrl.spaces else Space.CARTESIAN
        return
    if gen.space not in ctrl.spaces:
        joint_gens = [k for k in GENERATORS if k in ("min_jerk_joints", "joint_stream", "hold")]
        pose_gens = [k for k in GENERATORS if k not in ("min_jerk_joints", "joint_stream")]
        valid = pose_gens if Space.CARTESIAN in ctrl.spaces else joint_gens
        raise Refusal("start.trajectory", f"{gen_kind} gives {gen.space.name.lower()} targets, which {ctrl_kind} "
                                          f"cannot follow; with {ctrl_kind} use one of: {', '.join(valid)}")


def build(request: skill_pb2.SkillRequest, ctx: BuildContext) -> SkillSpec:
    """Validate a SkillRequest; raise Refusal with a field path under ``start.``."""
    v.name("start.name", request.name)
    gen_kind = request.WhichOneof("trajectory")
    if gen_kind is None:
        raise Refusal("start.trajectory", f"is not set; set one of: {', '.join(GENERATORS)}")
    ctrl_kind = request.WhichOneof("controller")
    if ctrl_kind is None:
        raise Refusal("start.controller", f"is not set; set one of: {', '.join(CONTROLLERS)}")
    controllers = CONTROLLERS
    try:
        gen = GENERATORS[gen_kind](getattr(request, gen_kind), ctx)
    except Refusal as r:
        raise r.within(f"start.{gen_kind}") from None
    try:
        ctrl = controllers[ctrl_kind](getattr(request, ctrl_kind), ctx)
    except Refusal as r:
        raise r.within(f"start.{ctrl_kind}") from None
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
    goal = getattr(gen, "goal", None)
    for wall in walls:
        if goal is not None and not wall.contains(goal[0]):
            raise Refusal(f"start.{gen_kind}.goal.position",
                          f"{np.round(goal[0], 4).tolist()} is outside the skill's virtual walls")
        if isinstance(gen, PosePlayback):
            inside = np.all((gen.positions >= wall.lower) & (gen.positions <= wall.upper), axis=1)
            if not inside.all():
                raise Refusal(f"start.{gen_kind}.positions[{int(np.argmin(inside))}]", "is outside the skill's virtual walls")
            if not wall.contains(gen.goal_position):
                raise Refusal(f"start.{gen_kind}.goal_offset", "moves the goal outside the skill's virtual walls")
    stream_fields = gen.stream_fields | ctrl.stream_fields | term.stream_fields
    varying = bool(getattr(ctrl, "variable", False)) or getattr(gen, "stiffness", None) is not None \
        or bool(getattr(ctrl, "varying", False))
    return SkillSpec(request.name or f"{gen_kind}+{ctrl_kind}", gen, ctrl, term, walls, stream_fields, varying)


def reason_name(reason: int) -> str:
    return common_pb2.TerminationReason.Name(reason).removeprefix("TERMINATION_").lower()
