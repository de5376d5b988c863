"""Pure request builders: keyword arguments → ``SkillRequest``, testable without a server.

:func:`skill_request` is the generic one: it puts each part's message into its member of the
request — a built-in message (``skill_pb2.MinJerkJoints``, ``skill_pb2.JointImpedance``, ...) into its
``oneof`` member, any other message (a server extension's, ``docs/adding_a_controller.md``) packed
into ``custom_trajectory`` / ``custom_controller``::

    req = skill_request(skill_pb2.Hold(), my_pb2.MySpring(q=q, stiffness=50), TimeLimit(2.0))
    arm.run_skill(req)
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from google.protobuf.message import Message

from vilc.client import poses
from vilc.client.terminations import FinalJoints, FinalPose, StreamTimeout, Termination, TimeLimit, VirtualWalls
from vilc.protocol import common_pb2, geometry, model_pb2, skill_pb2

__all__ = ["DEFAULT_CARTESIAN_STIFFNESS", "THESIS_STIFFNESS", "CartesianGains", "PlaybackGoal", "cartesian_impedance",
           "goto_joints", "goto_pose", "goto_pose_delta", "guide_mode", "hold", "impedance_stream", "joint_stream",
           "pose_playback", "skill_request", "compose_termination", "termination_proto", "torque_stream"]

#: translational [N/m] and rotational [Nm/rad] stiffness of goto_pose when none is given
DEFAULT_CARTESIAN_STIFFNESS = (2000.0, 2000.0, 2000.0, 150.0, 150.0, 150.0)
#: the thesis's execution stiffness (Table 5.1)
THESIS_STIFFNESS = (800.0, 800.0, 800.0, 30.0, 30.0, 30.0)


@dataclass(frozen=True)
class CartesianGains:
    """A Cartesian impedance's gains. ``stiffness``: 6 values [N/m x3, Nm/rad x3] or a 6x6 SPD matrix;
    damping: explicit (6 values or 6x6 [Ns/m, Nms/rad]), else ``damping_ratio`` zeta
    (d = 2 zeta sqrt(k lambda)), else None: the thesis's d = 2 sqrt(k)."""

    stiffness: npt.ArrayLike = DEFAULT_CARTESIAN_STIFFNESS
    damping: npt.ArrayLike | None = None
    damping_ratio: float | None = 1.0
    inertia_shaping: bool = False
    inertia: npt.ArrayLike | None = None  # K_M, 6 values or 6x6, with inertia_shaping
    geometric_stiffness: bool = False
    nullspace: dict[str, npt.ArrayLike] | None = None  # keys q [rad] (7,), stiffness [Nm/rad], damping [Nms/rad]
    variable: bool = False  # also take stiffness and damping streamed while it runs


@dataclass(frozen=True)
class PlaybackGoal:
    """Where a playback ends: ``offset`` [m] (3,) from its last sample, reached ``extend_s`` [s] after
    it (None: 2 s when an offset is given, else 0)."""

    offset: npt.ArrayLike = (0.0, 0.0, 0.0)
    extend_s: float | None = None


def _floats(values: npt.ArrayLike) -> list[float]:
    out: list[float] = np.ravel(np.asarray(values, float)).tolist()
    return out


def _nullspace(nullspace: dict[str, npt.ArrayLike] | None) -> skill_pb2.NullSpace:
    ns = skill_pb2.NullSpace()
    if nullspace:
        unknown = set(nullspace) - {"q", "stiffness", "damping"}
        if unknown:
            raise ValueError(f"nullspace: unknown keys {sorted(unknown)}; valid: q, stiffness, damping")
        for key in ("q", "stiffness", "damping"):
            if key in nullspace:
                getattr(ns, key).extend(_floats(nullspace[key]))
    return ns


def cartesian_impedance(gains: CartesianGains) -> skill_pb2.CartesianImpedance:
    """The ``CartesianImpedance`` controller message of ``gains``."""
    ctrl = skill_pb2.CartesianImpedance(stiffness=_floats(gains.stiffness), inertia_shaping=gains.inertia_shaping,
                                        geometric_stiffness=gains.geometric_stiffness, variable=gains.variable)
    if gains.damping is not None:
        ctrl.damping.extend(_floats(gains.damping))
    elif gains.damping_ratio is not None:
        ctrl.damping_ratio = float(gains.damping_ratio)
    if gains.inertia is not None:
        ctrl.inertia.extend(_floats(gains.inertia))
    ctrl.nullspace.CopyFrom(_nullspace(gains.nullspace))
    return ctrl


def _joint_impedance(stiffness: npt.ArrayLike | None, damping: npt.ArrayLike | None = None) -> skill_pb2.JointImpedance:
    ctrl = skill_pb2.JointImpedance()
    if stiffness is not None:
        ctrl.stiffness.extend(_floats(stiffness))
    if damping is not None:
        ctrl.damping.extend(_floats(damping))
    return ctrl


def compose_termination(term: Termination | None, default: Termination | None = None,
                walls: VirtualWalls | None = None) -> skill_pb2.Termination | None:
    """``term`` (else ``default``), ended also by ``walls``; None when there is neither."""
    t = term if term is not None else default
    if walls is not None:
        t = walls if t is None else (t | walls)
    return None if t is None else t.to_proto()


def _request(name: str, term: skill_pb2.Termination | None, **parts: Message) -> skill_pb2.SkillRequest:
    req = skill_pb2.SkillRequest(name=name, **parts)
    if term is not None:
        req.termination.CopyFrom(term)
    return req


def goto_joints(q: npt.ArrayLike, duration: float = 3.0, *, stiffness: npt.ArrayLike | None = None,
                damping: npt.ArrayLike | None = None, termination: Termination | None = None,
                name: str = "goto_joints") -> skill_pb2.SkillRequest:
    """Min-jerk to joints ``q`` [rad] (7,) in ``duration`` [s] under joint impedance (stiffness
    [Nm/rad], damping [Nms/rad], 7 each); ends within 5e-4 rad of ``q`` or 2 s after the trajectory."""
    default = FinalJoints(tolerance=5e-4, velocity_tolerance=5e-3) | TimeLimit(0.0, 2.0)
    return _request(name, compose_termination(termination, default),
                    min_jerk_joints=skill_pb2.MinJerkJoints(q_goal=_floats(q), duration=duration),
                    joint_impedance=_joint_impedance(stiffness, damping))


def goto_pose(pose: poses.PoseLike, duration: float = 3.0, *, gains: CartesianGains = CartesianGains(),
              linear: bool = False, termination: Termination | None = None, walls: VirtualWalls | None = None,
              name: str = "goto_pose") -> skill_pb2.SkillRequest:
    """To ``pose`` (4x4, or (position [m], quaternion w-x-y-z)) in ``duration`` [s], min-jerk (or
    ``linear``) under Cartesian impedance; ends at the goal (1 mm, 0.01 rad) or 2 s after the trajectory."""
    goal = poses.to_proto(pose)
    gen = ({"linear_pose": skill_pb2.LinearPose(goal=goal, duration=duration)} if linear
           else {"min_jerk_pose": skill_pb2.MinJerkPose(goal=goal, duration=duration)})
    return _request(name, compose_termination(termination, FinalPose() | TimeLimit(0.0, 2.0), walls),
                    cartesian_impedance=cartesian_impedance(gains), **gen)


def goto_pose_delta(translation: npt.ArrayLike = (0.0, 0.0, 0.0), rotation: npt.ArrayLike | None = None,
                    duration: float = 3.0, *, frame: str = "base", gains: CartesianGains = CartesianGains(),
                    linear: bool = False, termination: Termination | None = None, walls: VirtualWalls | None = None,
                    name: str = "goto_pose_delta") -> skill_pb2.SkillRequest:
    """By ``translation`` [m] (3,) and ``rotation`` (quaternion, rotation vector or matrix) from where
    the skill starts, in the ``"base"`` or the ``"ee"`` frame."""
    if frame not in ("base", "ee"):
        raise ValueError(f"frame {frame!r}: use 'base' or 'ee'")
    delta = common_pb2.Pose(position=_floats(translation), quaternion=poses.rotation_to_quat(rotation).tolist())
    rel = skill_pb2.RelativePose(delta=delta, duration=duration, linear=linear,
                                 frame=skill_pb2.POSE_FRAME_EE if frame == "ee" else skill_pb2.POSE_FRAME_BASE)
    return _request(name, compose_termination(termination, FinalPose() | TimeLimit(0.0, 2.0), walls),
                    cartesian_impedance=cartesian_impedance(gains), relative_pose=rel)


def as_poses(trajectory: Sequence[poses.PoseLike] | np.ndarray) -> np.ndarray:
    """(N, 4, 4) poses of a trajectory given as such an array or as a sequence of poses."""
    Ts = (np.asarray([poses.as_matrix(p) for p in trajectory]) if not isinstance(trajectory, np.ndarray)
          else np.asarray(trajectory, float))
    if Ts.ndim != 3 or Ts.shape[1:] != (4, 4) or Ts.shape[0] < 1:
        raise ValueError(f"trajectory: expected (N, 4, 4) poses, got shape {Ts.shape}")
    return Ts


def pose_playback(trajectory: Sequence[poses.PoseLike] | np.ndarray, rate_hz: float, *,
                  gains: CartesianGains = CartesianGains(THESIS_STIFFNESS, damping_ratio=None),
                  goal: PlaybackGoal = PlaybackGoal(), stiffness_profile: npt.ArrayLike | None = None,
                  velocity_feedforward: bool = False, learned_model: model_pb2.ImpedanceModel | None = None,
                  stability_guard: bool = True, termination: Termination | None = None,
                  walls: VirtualWalls | None = None, name: str = "pose_playback") -> skill_pb2.SkillRequest:
    """Play back poses (N, 4, 4) at ``rate_hz`` [Hz] under Cartesian impedance (``gains``), or, with
    ``learned_model``, under the learned impedance (the gains' rotational stiffness and damping ratio
    kept); ``stiffness_profile``: (N, 3) translational stiffness [N/m] per sample. Ends at its end."""
    Ts = as_poses(trajectory)
    offset = np.asarray(goal.offset, float)
    extend_s = goal.extend_s if goal.extend_s is not None else (2.0 if np.any(offset != 0) else 0.0)
    pb = skill_pb2.PosePlayback(rate_hz=rate_hz, positions=Ts[:, :3, 3].ravel().tolist(),
                                quaternions=geometry.matrix_to_quat(Ts[:, :3, :3]).ravel().tolist(),
                                goal_offset=offset.tolist(), extend_s=extend_s, velocity_feedforward=velocity_feedforward)
    if stiffness_profile is not None:
        prof = np.asarray(stiffness_profile, float)
        if prof.shape != (Ts.shape[0], 3):
            raise ValueError(f"stiffness_profile: expected shape ({Ts.shape[0]}, 3), got {prof.shape}")
        pb.stiffness.extend(prof.ravel().tolist())
    term = compose_termination(termination, TimeLimit(0.0, 0.0), walls)
    if learned_model is None:
        return _request(name, term, pose_playback=pb, cartesian_impedance=cartesian_impedance(gains))
    k = gains.stiffness
    learned = skill_pb2.LearnedImpedance(model=learned_model, rotational_stiffness=list(np.ravel(k)[3:6])
                                         if np.size(k) == 6 else [], disable_stability_guard=not stability_guard)
    if gains.damping_ratio is not None:
        learned.damping_ratio = gains.damping_ratio
    return _request(name, term, pose_playback=pb, learned_impedance=learned)


def playback_duration(request: skill_pb2.SkillRequest) -> float:
    """How long a pose playback request's trajectory lasts [s] (its samples, then its extension)."""
    pb = request.pose_playback
    return (len(pb.positions) // 3 - 1) / pb.rate_hz + pb.extend_s


def guide_mode(duration: float, *, damping: npt.ArrayLike | None = None, termination: Termination | None = None,
               name: str = "guide_mode") -> skill_pb2.SkillRequest:
    """Gravity compensation only for ``duration`` [s], with an optional joint damping [Nms/rad] (7,)."""
    ctrl = skill_pb2.GuideMode(damping=[] if damping is None else _floats(damping))
    return _request(name, compose_termination(termination, TimeLimit(duration, 0.0)), hold=skill_pb2.Hold(), guide_mode=ctrl)


def hold(*, stiffness: npt.ArrayLike | None = None, termination: Termination | None = None,
         name: str = "hold") -> skill_pb2.SkillRequest:
    """Hold the joints where the skill starts, under joint impedance (stiffness [Nm/rad] (7,))."""
    return _request(name, compose_termination(termination), hold=skill_pb2.Hold(), joint_impedance=_joint_impedance(stiffness))


def impedance_stream(*, gains: CartesianGains = CartesianGains(variable=True), timeout_s: float = 0.1,
                     velocity_feedforward: bool = False, termination: Termination | None = None,
                     walls: VirtualWalls | None = None, name: str = "impedance_stream") -> skill_pb2.SkillRequest:
    """A pose stream under variable Cartesian impedance, ended by ``timeout_s`` [s] without a message."""
    return _request(name, compose_termination(termination, StreamTimeout(timeout_s), walls),
                    pose_stream=skill_pb2.PoseStream(velocity_feedforward=velocity_feedforward),
                    cartesian_impedance=cartesian_impedance(gains))


def joint_stream(*, stiffness: npt.ArrayLike | None = None, timeout_s: float = 0.1, velocity_feedforward: bool = False,
                 name: str = "joint_stream") -> skill_pb2.SkillRequest:
    """A joint-position stream under joint impedance, ended by ``timeout_s`` [s] without a message."""
    return _request(name, StreamTimeout(timeout_s).to_proto(),
                    joint_stream=skill_pb2.JointStream(velocity_feedforward=velocity_feedforward),
                    joint_impedance=_joint_impedance(stiffness))


def torque_stream(*, tau: npt.ArrayLike | None = None, timeout_s: float = 0.1,
                  name: str = "torque_stream") -> skill_pb2.SkillRequest:
    """Joint torques [Nm] (7,) passed through (gravity excluded), then streamed; ends after ``timeout_s`` [s]."""
    ctrl = skill_pb2.TorquePassThrough(tau=[] if tau is None else _floats(tau))
    return _request(name, StreamTimeout(timeout_s).to_proto(), hold=skill_pb2.Hold(), torque=ctrl)


def _members(oneof: str) -> dict[str, str]:
    """Message full name → member name, for the ``SkillRequest`` oneof ``oneof``."""
    fields = skill_pb2.SkillRequest.DESCRIPTOR.oneofs_by_name[oneof].fields
    return {f.message_type.full_name: f.name for f in fields if f.message_type.full_name != "google.protobuf.Any"}


_TRAJECTORIES = _members("trajectory")
_CONTROLLERS = _members("controller")


def _place(req: skill_pb2.SkillRequest, msg: Message, members: dict[str, str], custom: str) -> None:
    member = members.get(msg.DESCRIPTOR.full_name)
    if member is not None:
        getattr(req, member).CopyFrom(msg)
    else:
        getattr(req, custom).Pack(msg)


def termination_proto(termination: Termination | skill_pb2.Termination | Message) -> skill_pb2.Termination:
    """A client :class:`~vilc.client.terminations.Termination`, a ``skill_pb2.Termination``, or an
    extension's termination message (packed into ``Termination.custom``) as a ``skill_pb2.Termination``."""
    if isinstance(termination, Termination):
        return termination.to_proto()
    if isinstance(termination, skill_pb2.Termination):
        return termination
    out = skill_pb2.Termination()
    out.custom.Pack(termination)
    return out


def skill_request(trajectory: Message, controller: Message,
                  termination: Termination | skill_pb2.Termination | Message | None = None, *,
                  name: str = "") -> skill_pb2.SkillRequest:
    """A ``SkillRequest`` of a trajectory generator's message, a feedback controller's message and an
    optional termination (None: the server's default — the time limit of a timed generator plus
    0.5 s, the stream timeout of a streaming one). ``name`` labels it in logs and recordings."""
    req = skill_pb2.SkillRequest(name=name)
    _place(req, trajectory, _TRAJECTORIES, "custom_trajectory")
    _place(req, controller, _CONTROLLERS, "custom_controller")
    if termination is not None:
        req.termination.CopyFrom(termination_proto(termination))
    return req
