"""Streams into a running skill: each ``send`` is one StreamTarget; the server uses the newest.

A stream object carries a random sender id and a sequence number per message, so a lockstep
client can make the simulator wait for its messages (:meth:`vilc.client.Sim.step`) and a
benchmark can match each message with the first tick that used it.
"""

from __future__ import annotations

import secrets
import time

import numpy as np
import numpy.typing as npt

from vilc.client import poses
from vilc.client.errors import VilcError
from vilc.protocol import codec, stream_pb2


class _Stream:
    def __init__(self, arm, skill_id: int) -> None:
        self.arm = arm
        self.skill_id = skill_id
        self.sender = secrets.randbits(63) | 1
        self.seq = 0
        self.closed = False

    def _send(self, msg: stream_pb2.StreamTarget) -> int:
        if self.closed:
            raise RuntimeError("this stream is closed; start a new one")
        self.seq += 1
        msg.skill_id = self.skill_id
        msg.sender = self.sender
        msg.seq = self.seq
        msg.sent_time = time.time()
        self.arm.publish_stream(codec.encode(msg))
        return self.seq

    @property
    def sync(self) -> tuple[int, int]:
        """(sender, last seq) — what a lockstep step should wait for."""
        return self.sender, self.seq

    @property
    def refusals(self) -> list:
        """The server's notices about refused messages of this stream."""
        return [n for n in self.arm.notices if n.sender == self.sender]

    def close(self, stop: bool = True) -> None:
        """End the stream; with ``stop`` the skill is stopped at once (else it ends at its timeout)."""
        if self.closed:
            return
        self.closed = True
        if stop and not self.arm.is_skill_done(self.skill_id):
            try:
                self.arm.stop_skill(self.skill_id)
            except VilcError:  # already ended (timeout) between the check and the stop
                pass

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _flat(x: npt.ArrayLike | None) -> list[float]:
    return [] if x is None else np.ravel(np.asarray(x, dtype=float)).tolist()


class ImpedanceStream(_Stream):
    """Targets for a pose-stream skill under variable Cartesian impedance."""

    def send(self, pose: poses.PoseLike | None = None, *, stiffness: npt.ArrayLike | None = None,
             damping: npt.ArrayLike | None = None, twist: npt.ArrayLike | None = None,
             pose_offset: npt.ArrayLike | None = None) -> int:
        """Send a desired pose (4x4 or (position, quaternion)), and/or stiffness (6 or 6x6), damping,
        twist (6), and a ``pose_offset`` [m] (3,) on the running skill's desired position (a variable
        playback: VICES's offset, kept until the next one, at most ``limits.MAX_POSE_OFFSET_M`` per axis).
        Returns the message's sequence number. Non-blocking."""
        msg = stream_pb2.StreamTarget(stiffness=_flat(stiffness), damping=_flat(damping), twist=_flat(twist),
                                      pose_offset=_flat(pose_offset))
        if pose is not None:
            msg.pose.CopyFrom(poses.to_proto(pose))
        return self._send(msg)


class JointStreamHandle(_Stream):
    """Targets for a joint-stream skill."""

    def send(self, q: npt.ArrayLike, dq: npt.ArrayLike | None = None) -> int:
        """Send joint targets ``q`` [rad] (7,) and optional velocities ``dq`` [rad/s] (7,); the message's seq."""
        return self._send(stream_pb2.StreamTarget(q=_flat(q), dq=_flat(dq)))


class TorqueStream(_Stream):
    """Torques for a torque pass-through skill."""

    def send(self, tau: npt.ArrayLike) -> int:
        """Send joint torques ``tau`` [Nm] (7,), gravity excluded; the message's seq."""
        return self._send(stream_pb2.StreamTarget(tau=_flat(tau)))
