"""Playback of a recorded pose trajectory at its recorded rate, then an offset goal.

Samples are interpolated linearly in position and by slerp in orientation between recorded
instants. After the last sample the pose moves over ``extend_s`` (min-jerk) to the last sample
plus ``goal_offset``: the thesis displaces the goal 3 cm below the real one so that impedance
control presses the brick home (SPEC §4), extending 8 s of demonstration to 10 s.
The desired velocity is zero unless ``velocity_feedforward`` (the thesis's choice, §5.1).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from vilc.server import kernels
from vilc.server.skills.base import Capabilities, Desired, Space, TickContext, TrajectoryGenerator
from vilc.server.skills.trajectory.profiles import min_jerk


class PosePlayback(TrajectoryGenerator):
    space = Space.CARTESIAN
    duration: float  # the samples' span and the extension [s]

    def __init__(self, positions: np.ndarray, rotations: np.ndarray, rate_hz: float, goal_offset: np.ndarray,
                 extend_s: float, stiffness: np.ndarray | None = None, velocity_feedforward: bool = False) -> None:
        self.positions = np.asarray(positions, float)  # (N, 3)
        self.rotations = np.asarray(rotations, float)  # (N, 3, 3)
        self.n = self.positions.shape[0]
        self.rate = float(rate_hz)
        self.goal_offset = np.asarray(goal_offset, float)
        self.extend_s = float(extend_s)
        self.stiffness = None if stiffness is None else np.asarray(stiffness, float)  # (N, 3)
        self.velocity_feedforward = velocity_feedforward
        self.t_samples = (self.n - 1) / self.rate
        self.duration = self.t_samples + self.extend_s
        # relative rotations between consecutive samples, for slerp
        self._omega = np.array([pin.log3(self.rotations[i].T @ self.rotations[i + 1]) for i in range(self.n - 1)]
                               ) if self.n > 1 else np.zeros((0, 3))
        self._velocity = np.diff(self.positions, axis=0) * self.rate if self.n > 1 else np.zeros((0, 3))
        self.goal_position = self.positions[-1] + self.goal_offset
        self.goal_rotation = self.rotations[-1]
        self.caps = Capabilities(varying=stiffness is not None)  # its own stiffness profile varies
        self._fast = kernels.compiled()
        if self._fast:
            from vilc.server.kernels import trajectory as ktraj

            self._interpolate = ktraj.sample_interpolation
            self.positions = np.ascontiguousarray(self.positions)
            self.rotations = np.ascontiguousarray(self.rotations)
            self._omega = np.ascontiguousarray(self._omega, dtype=float)
            self._E = np.zeros((3, 3))

    def outside(self, lower: np.ndarray, upper: np.ndarray) -> tuple[str, str] | None:
        """The first sample outside the box [lower, upper] [m] (3,) each, as (field, reason); None when all are inside."""
        inside = np.all((self.positions >= lower) & (self.positions <= upper), axis=1)
        if not inside.all():
            return f"positions[{int(np.argmin(inside))}]", "is outside the skill's virtual walls"
        if not np.all((self.goal_position >= lower) & (self.goal_position <= upper)):
            return "goal_offset", "moves the goal outside the skill's virtual walls"
        return None

    def step(self, ctx: TickContext, out: Desired) -> None:
        t = ctx.t
        out.space = Space.CARTESIAN
        out.twist[:] = 0.0
        out.accel[:] = 0.0
        if t < self.t_samples:
            x = t * self.rate
            i = int(x)
            a = x - i
            if self._fast:
                self._interpolate(self.positions, self.rotations, self._omega, i, a, out.position, out.rotation, self._E)
            else:
                out.position[:] = self.positions[i] + a * (self.positions[i + 1] - self.positions[i])
                np.dot(self.rotations[i], pin.exp3(self._omega[i] * a), out=out.rotation)
            if self.velocity_feedforward:
                out.twist[:3] = self._velocity[i]
                out.twist[3:] = self.rotations[i] @ self._omega[i] * self.rate
            k = i
        else:
            s, ds, dds = min_jerk(t - self.t_samples, self.extend_s) if self.extend_s > 0 else (1.0, 0.0, 0.0)
            out.position[:] = self.positions[-1] + s * self.goal_offset
            out.rotation[:] = self.rotations[-1]
            if self.velocity_feedforward:
                out.twist[:3] = ds * self.goal_offset
            k = self.n - 1
        if self.stiffness is not None:
            out.stiffness[:] = self.stiffness[k]
        out.finished = t >= self.duration
        out.goal_position = self.goal_position
        out.goal_rotation = self.goal_rotation
