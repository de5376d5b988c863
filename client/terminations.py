"""Termination conditions as a small algebra: combine with ``|`` (any) and ``&`` (all).

>>> arm.goto_pose(T, 4.0, termination=Contact(force=8.0) | TimeLimit(6.0))
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from vilc.client import poses
from vilc.protocol import skill_pb2


class Termination(ABC):
    @abstractmethod
    def to_proto(self) -> skill_pb2.Termination:
        """The protocol message of this condition."""

    def __or__(self, other: "Termination") -> "Termination":
        return AnyOf([*_flatten(self, AnyOf), *_flatten(other, AnyOf)])

    def __and__(self, other: "Termination") -> "Termination":
        return AllOf([*_flatten(self, AllOf), *_flatten(other, AllOf)])


def _flatten(t: Termination, kind: type[AnyOf] | type[AllOf]) -> list[Termination]:
    return list(t.items) if isinstance(t, kind) else [t]


@dataclass(frozen=True)
class AnyOf(Termination):
    items: list[Termination]

    def to_proto(self) -> skill_pb2.Termination:
        """The Termination message: the skill ends when any item fires."""
        return skill_pb2.Termination(any=skill_pb2.TerminationList(items=[i.to_proto() for i in self.items]))


@dataclass(frozen=True)
class AllOf(Termination):
    items: list[Termination]

    def to_proto(self) -> skill_pb2.Termination:
        """The Termination message: the skill ends when all items have fired."""
        return skill_pb2.Termination(all=skill_pb2.TerminationList(items=[i.to_proto() for i in self.items]))


@dataclass(frozen=True)
class TimeLimit(Termination):
    """End after ``seconds`` [s] (0: the trajectory's duration) plus ``buffer_s``."""

    seconds: float = 0.0
    buffer_s: float = 0.0

    def to_proto(self) -> skill_pb2.Termination:
        return skill_pb2.Termination(time=skill_pb2.TimeLimit(seconds=self.seconds, buffer_s=self.buffer_s))


@dataclass(frozen=True)
class FinalJoints(Termination):
    """End when the trajectory is over and the joints are within ``tolerance`` [rad] of the goal."""

    q: Sequence[float] | None = None
    tolerance: float = 1e-3
    velocity_tolerance: float = 1e-2

    def to_proto(self) -> skill_pb2.Termination:
        return skill_pb2.Termination(final_joints=skill_pb2.FinalJoints(
            q=[] if self.q is None else list(map(float, self.q)), position_tolerance=self.tolerance,
            velocity_tolerance=self.velocity_tolerance))


@dataclass(frozen=True)
class FinalPose(Termination):
    """End when the trajectory is over and the pose is within tolerances [m], [rad] of the goal."""

    pose: poses.PoseLike | None = None
    tolerance: float = 1e-3
    rotation_tolerance: float = 1e-2
    velocity_tolerance: float = 1e-2

    def to_proto(self) -> skill_pb2.Termination:
        m = skill_pb2.FinalPose(position_tolerance=self.tolerance, rotation_tolerance=self.rotation_tolerance,
                                velocity_tolerance=self.velocity_tolerance)
        if self.pose is not None:
            m.pose.CopyFrom(poses.to_proto(self.pose))
        return skill_pb2.Termination(final_pose=m)


@dataclass(frozen=True)
class Contact(Termination):
    """End on contact: ``force`` [N] (a scalar for all three axes, or 6 values incl. moments [Nm])
    on the estimated external wrench, and/or ``torque`` [Nm] (scalar or 7) on the joint estimate."""

    force: float | Sequence[float] | None = None
    torque: float | Sequence[float] | None = None

    def to_proto(self) -> skill_pb2.Termination:
        m = skill_pb2.Contact()
        if self.force is not None:
            f = np.atleast_1d(np.asarray(self.force, float))
            m.wrench.extend(np.concatenate([np.repeat(f, 3), np.zeros(3)]) if f.size == 1 else f)
        if self.torque is not None:
            t = np.atleast_1d(np.asarray(self.torque, float))
            m.torque.extend(np.repeat(t, 7) if t.size == 1 else t)
        return skill_pb2.Termination(contact=m)


@dataclass(frozen=True)
class StreamTimeout(Termination):
    """End a streaming skill when no message came for ``seconds``; the arm holds where it is."""

    seconds: float = 0.1

    def to_proto(self) -> skill_pb2.Termination:
        return skill_pb2.Termination(stream_timeout=skill_pb2.StreamTimeout(timeout_s=self.seconds))


@dataclass(frozen=True)
class VirtualWalls(Termination):
    """Keep the end effector (and with ``include_links`` every link origin) inside a box [m]."""

    lower: Sequence[float]
    upper: Sequence[float]
    include_links: bool = False
    lookahead_s: float = 0.0

    def to_proto(self) -> skill_pb2.Termination:
        return skill_pb2.Termination(walls=skill_pb2.VirtualWalls(
            lower=list(map(float, self.lower)), upper=list(map(float, self.upper)),
            include_links=self.include_links, lookahead_s=self.lookahead_s))
