"""Pose trajectories from the end-effector pose at the start to a goal: position along a time
scaling, orientation by slerp (shortest arc) on the same scaling.

    p(s) = p0 + s (p1 - p0),   R(s) = R0 exp(s log(R0^T R1)),   v = ds (p1 - p0),   w = ds R0 log(R0^T R1)
"""

from __future__ import annotations

from abc import abstractmethod
from collections.abc import Callable

import numpy as np
import pinocchio as pin

from vilc.server import kernels
from vilc.server.skills.base import Desired, Space, TickContext, TrajectoryGenerator
from vilc.server.skills.trajectory.profiles import linear, min_jerk

Profile = Callable[[float, float], tuple[float, float, float]]


class PoseInterpolation(TrajectoryGenerator):
    """Base of the goal-pose generators; ``goal_from_start`` decides the goal once the start is known."""

    space = Space.CARTESIAN
    duration: float  # always timed [s]

    def __init__(self, duration: float, profile: Profile) -> None:
        self.duration = float(duration)
        self.profile = profile
        self.p0 = np.zeros(3)
        self.R0 = np.eye(3)
        self.p1 = np.zeros(3)
        self.R1 = np.eye(3)
        self._dp = np.zeros(3)
        self._omega_body = np.zeros(3)  # log(R0^T R1)
        self._omega_world = np.zeros(3)  # R0 log(R0^T R1)
        self._fast = kernels.compiled() and profile in (linear, min_jerk)
        if self._fast:
            from vilc.server.kernels import trajectory as ktraj

            self._step = ktraj.pose_interpolation
            self._profile = ktraj.LINEAR if profile is linear else ktraj.MIN_JERK
            self._E = np.zeros((3, 3))

    @abstractmethod
    def goal_from_start(self, p0: np.ndarray, R0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The goal pose, given the pose the skill starts from."""

    def start(self, ctx: TickContext) -> None:
        self.p0[:] = ctx.model.position
        self.R0[:] = ctx.model.rotation
        p1, R1 = self.goal_from_start(self.p0, self.R0)
        self.p1[:] = p1
        self.R1[:] = R1
        np.subtract(self.p1, self.p0, out=self._dp)
        self._omega_body[:] = pin.log3(self.R0.T @ self.R1)
        np.dot(self.R0, self._omega_body, out=self._omega_world)

    def step(self, ctx: TickContext, out: Desired) -> None:
        if self._fast:
            self._step(ctx.t, self.duration, self._profile, self.p0, self._dp, self.R0, self._omega_body,
                       self._omega_world, out.position, out.rotation, out.twist, out.accel, self._E)
            out.space = Space.CARTESIAN
            out.finished = ctx.t >= self.duration
            out.goal_position = self.p1
            out.goal_rotation = self.R1
            return
        s, ds, dds = self.profile(ctx.t, self.duration)
        out.space = Space.CARTESIAN
        np.multiply(self._dp, s, out=out.position)
        out.position += self.p0
        np.dot(self.R0, pin.exp3(self._omega_body * s), out=out.rotation)
        np.multiply(self._dp, ds, out=out.twist[:3])
        np.multiply(self._omega_world, ds, out=out.twist[3:])
        np.multiply(self._dp, dds, out=out.accel[:3])
        np.multiply(self._omega_world, dds, out=out.accel[3:])
        out.finished = ctx.t >= self.duration
        out.goal_position = self.p1
        out.goal_rotation = self.R1


class MinJerkPose(PoseInterpolation):
    goal: tuple[np.ndarray, np.ndarray]  # known when built: position [m] (3,), rotation (3, 3)

    def __init__(self, position: np.ndarray, rotation: np.ndarray, duration: float) -> None:
        super().__init__(duration, min_jerk)
        self.goal = (np.asarray(position, float).copy(), np.asarray(rotation, float).copy())

    def goal_from_start(self, p0: np.ndarray, R0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.goal


class LinearPose(PoseInterpolation):
    goal: tuple[np.ndarray, np.ndarray]  # known when built: position [m] (3,), rotation (3, 3)

    def __init__(self, position: np.ndarray, rotation: np.ndarray, duration: float) -> None:
        super().__init__(duration, linear)
        self.goal = (np.asarray(position, float).copy(), np.asarray(rotation, float).copy())

    def goal_from_start(self, p0: np.ndarray, R0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.goal


class RelativePose(PoseInterpolation):
    """Goal = start pose moved by ``delta``, expressed in the base frame or the start EE frame."""

    def __init__(self, translation: np.ndarray, rotation: np.ndarray, duration: float, in_ee_frame: bool,
                 linear_profile: bool) -> None:
        super().__init__(duration, linear if linear_profile else min_jerk)
        self.dt_ = np.asarray(translation, float).copy()
        self.dR = np.asarray(rotation, float).copy()
        self.in_ee_frame = in_ee_frame

    def goal_from_start(self, p0: np.ndarray, R0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self.in_ee_frame:
            return p0 + R0 @ self.dt_, R0 @ self.dR
        return p0 + self.dt_, self.dR @ R0
