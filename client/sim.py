"""``Sim``: the simulator's own controls (``vilc/<robot>/sim/**``) — reset, external wrenches,
object poses, pictures, and the lockstep clock. A server driving a real arm refuses them all."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

import numpy as np
import numpy.typing as npt

from vilc.client import poses
from vilc.client.arm import open_arms
from vilc.client.state import ArmState
from vilc.client.transport import ClientTransport, decode_reply
from vilc.protocol import codec, geometry, sim_pb2
from vilc.protocol import keys as keys_mod

DEFAULT_ENDPOINT = keys_mod.DEFAULT_ENDPOINT
SIM_TIMEOUT_S = 30.0


class Sim:
    def __init__(self, robot: str = "panda", connect: str = DEFAULT_ENDPOINT, *, tls: str | os.PathLike | None = None,
                 insecure: bool = False) -> None:
        self.robot = robot
        self.connect = connect
        self._t = ClientTransport(connect, robot, tls=tls, insecure=insecure)
        self.keys = self._t.keys

    def _call(self, op: str, req: sim_pb2.SimRequest, timeout: float = SIM_TIMEOUT_S) -> sim_pb2.SimReply:
        return decode_reply(sim_pb2.SimReply, self._t.query(self.keys.sim(op), codec.encode(req), timeout),
                            f"sim/{op} reply")

    def _state(self, reply: sim_pb2.SimReply, arms=()) -> ArmState | None:
        """The state a reply carries, handed first to this process's open arms on the same server."""
        if not reply.HasField("state"):
            return None
        taker = None
        for arm in {*arms, *open_arms(self.connect, self.robot)}:
            if arm.accept_state(reply.state) and taker is None:
                taker = arm
        # an arm's own reading of it (decoded once per state, however often it is read: a stepped
        # client reads every step's state twice, and a decode costs about 0.3 ms)
        return taker.state if taker is not None else ArmState.from_message(reply.state)

    def reset(self, joints: npt.ArrayLike | None = None, *, keep_objects: bool = False,
              seed: int | None = None) -> ArmState | None:
        """Teleport the arm to ``joints`` [rad] (default: home) at rest; objects back to their start unless kept.
        A running skill is stopped; the arm holds the new posture. Returns the state after the reset, which
        this process's ``Arm``s on the server take too (``arm.get_pose()`` right after is the new pose).
        ``seed`` (> 0) restarts the simulator's sensor noise, so that an episode stepped in lockstep
        repeats exactly, whatever ran on the server before it."""
        q = [] if joints is None else np.ravel(np.asarray(joints, float)).tolist()
        if seed is not None and not 0 < seed < 1 << 64:
            raise ValueError(f"seed {seed}: use an integer in [1, 2**64)")
        req = sim_pb2.SimReset(q=q, keep_objects=keep_objects, seed=seed or 0)
        return self._state(self._call("reset", sim_pb2.SimRequest(reset=req)))

    def apply_wrench(self, wrench: npt.ArrayLike, frame: str = "ee", duration: float | None = None) -> None:
        """Exert ``wrench`` (fx, fy, fz [N], mx, my, mz [Nm]), base-frame components, on body ``frame``
        ("ee" or a body name) for ``duration`` [s] of simulated time (None: until cleared)."""
        w = np.ravel(np.asarray(wrench, float)).tolist()
        self._call("apply_wrench", sim_pb2.SimRequest(apply_wrench=sim_pb2.ApplyWrench(
            wrench=w, frame=frame, duration=duration or 0.0)))

    def clear_wrench(self) -> None:
        """Remove the external wrench (:meth:`apply_wrench`) at once."""
        self._call("clear_wrench", sim_pb2.SimRequest(clear_wrench=sim_pb2.ClearWrench()))

    def body_pose(self, name: str, timeout: float = SIM_TIMEOUT_S) -> np.ndarray:
        """A body's pose in the base frame, 4x4. A read: it needs no lease (a viewer may ask)."""
        r = self._call("body_pose", sim_pb2.SimRequest(body_pose=sim_pb2.BodyPose(body=name)), timeout)
        return geometry.pose_matrix(r.pose.position, r.pose.quaternion)

    def set_body_pose(self, name: str, pose: poses.PoseLike) -> None:
        """Move the free body (object) ``name`` to ``pose`` (4x4, or (position [m] (3,), quaternion w-x-y-z (4,)))."""
        self._call("set_body_pose", sim_pb2.SimRequest(set_body_pose=sim_pb2.SetBodyPose(body=name, pose=poses.to_proto(pose))))

    def render(self, width: int = 960, height: int = 720, camera: str = "") -> bytes:
        """A PNG of the scene from ``camera`` ("front", "side", "closeup", or "" for the free view)."""
        return self._call("render", sim_pb2.SimRequest(render=sim_pb2.Render(width=width, height=height, camera=camera))).png

    def step(self, ticks: int = 1, sync: list[tuple[int, int]] | None = None, arms=(), *,
             wrench: npt.ArrayLike | None = None, frame: str = "ee") -> ArmState | None:
        """Advance exactly ``ticks`` ticks (lockstep clock) once the stream messages ``sync``
        [(sender, seq), ...] have arrived — first setting the external ``wrench`` on ``frame`` when
        given; returns the state after the last tick, which this process's ``Arm``s on the server (and
        the given ``arms``) also take (so ``arm.state`` is the state after the step, not a late one)."""
        req = sim_pb2.SimRequest(step=sim_pb2.Step(ticks=ticks, sync=[sim_pb2.StreamSync(sender=s, seq=q) for s, q in (sync or [])]))
        if wrench is not None:
            req.step.apply_wrench.CopyFrom(sim_pb2.ApplyWrench(wrench=np.ravel(np.asarray(wrench, float)).tolist(), frame=frame))
        return self._state(self._call("step", req), arms)

    def release(self) -> None:
        """Let the lockstep clock run freely again."""
        self._call("release", sim_pb2.SimRequest(release=sim_pb2.Release()))

    @contextlib.contextmanager
    def lockstep(self, *arms, chunk: int = 10) -> Iterator["Stepper"]:
        """Hold the simulator's clock: inside, time advances only through ``stepper.step(n)``, and the
        given arms' blocking calls (``wait_for_skill``, blocking moves) step it instead of sleeping."""
        stepper = Stepper(self, arms, chunk)
        for arm in arms:
            arm.use_clock(stepper)
        try:
            stepper.step(1)
            yield stepper
        finally:
            for arm in arms:
                arm.use_clock(None)
            self.release()

    def close(self) -> None:
        """Close the connection (shared with the process's Arms on the same endpoint)."""
        self._t.close()

    def __enter__(self) -> "Sim":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class Stepper:
    """Advances a lockstep simulation, waiting each time for the streams it was told about: the held
    clock (:class:`vilc.client.clock.Clock`) of the arms it was made for."""

    held = True

    def __init__(self, sim: Sim, arms=(), chunk: int = 10) -> None:
        self.sim = sim
        self.arms = tuple(arms)
        self.chunk = chunk  # ticks per step while an arm waits for a skill
        self.streams: list = []
        self.ticks = 0
        self.state: ArmState | None = None

    def follow(self, stream) -> None:
        """Make every step wait for ``stream``'s newest message (an Arm's streams are followed already)."""
        if stream not in self.streams:
            self.streams.append(stream)

    def unfollow(self, stream) -> None:
        """Stop waiting for ``stream``'s messages."""
        if stream in self.streams:
            self.streams.remove(stream)

    def now(self, tick_s: float) -> float:
        """The robot time stepped so far [s]."""
        return self.ticks * tick_s

    def wait(self, cond, seconds: float, ticks: int) -> ArmState | None:
        """Step ``ticks`` with ``cond`` released (the states it brings need it)."""
        cond.release()
        try:
            return self.step(ticks)
        finally:
            cond.acquire()

    def advance(self, seconds: float, ticks: int) -> ArmState | None:
        """Step ``ticks`` (``seconds`` is a wall clock's and unused); the newest stepped state."""
        return self.step(ticks)

    def step(self, ticks: int = 1, *, wrench: npt.ArrayLike | None = None, frame: str = "ee") -> ArmState | None:
        """Advance exactly ``ticks`` ticks, once every followed stream's newest message has arrived;
        ``wrench`` (f, m) [N, Nm] shape (6,) on ``frame`` is exerted from the first of them (one round
        trip). The newest state of the arms, or None."""
        self.streams = [s for s in self.streams if not s.closed]
        sync = [s.sync for s in self.streams if s.seq > 0]
        self.state = self.sim.step(ticks, sync, self.arms, wrench=wrench, frame=frame)
        self.ticks += ticks
        return self.state
