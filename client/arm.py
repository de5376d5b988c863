"""``Arm``: the researcher's handle on one robot served by ``vilc-server``.

>>> from vilc.client import Arm
>>> with Arm("panda", connect="tcp/127.0.0.1:7447") as arm:
...     arm.goto_joints([0, -0.6, 0, -2.2, 0, 1.6, 0.8], duration=3.0)
...     arm.goto_pose_delta([0, 0, -0.05], duration=2.0, stiffness=[800] * 3 + [30] * 3)

Every call is a skill submitted to the server (trajectory generator + feedback controller +
termination handler); with ``block=True`` it waits for the skill's end and returns its
:class:`~vilc.client.state.SkillResult`, raising :class:`~vilc.client.errors.SkillFailed` when the
server reports a failure. The same script drives the simulator and a real arm.
"""

from __future__ import annotations

import logging
import os
import threading
import time
import weakref
from collections.abc import Callable, Sequence

import numpy as np
import numpy.typing as npt

from vilc.client import poses
from vilc.client.errors import ProtocolError, Refused, ServerGone, SkillFailed, Timeout, refusal
from vilc.client.state import ArmState, SkillResult
from vilc.client.stream import ImpedanceStream, JointStreamHandle, TorqueStream
from vilc.client.terminations import FinalJoints, FinalPose, StreamTimeout, Termination, TimeLimit, VirtualWalls
from vilc.client.transport import ClientTransport
from vilc.protocol import codec, common_pb2, lease_pb2, robot_pb2, skill_pb2, state_pb2

log = logging.getLogger("vilc.client")

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
#: translational [N/m] and rotational [Nm/rad] stiffness of goto_pose when none is given
DEFAULT_CARTESIAN_STIFFNESS = (2000.0, 2000.0, 2000.0, 150.0, 150.0, 150.0)
#: the thesis's execution stiffness (Table 5.1)
THESIS_STIFFNESS = (800.0, 800.0, 800.0, 30.0, 30.0, 30.0)
QUERY_TIMEOUT_S = 10.0
STATE_SILENCE_S = 3.0  # no state for this long while waiting → the server is gone
CONNECT_TIMEOUT_S = 2.0  # nothing to talk to at the endpoint after this long → fail (unless asked to wait longer)

_OPEN_ARMS: "weakref.WeakSet[Arm]" = weakref.WeakSet()


def open_arms(connect: str, robot: str) -> list["Arm"]:
    """The open ``Arm``s of this process on ``robot`` at ``connect`` (a ``Sim`` hands them the state its
    reset or step produced, so ``arm.state`` is never older than what the simulator just did)."""
    return [a for a in list(_OPEN_ARMS) if a.connect == connect and a.robot == robot and a._alive]


def _answer(cls, data: bytes, what: str, granted: str = "accepted"):
    """A server's answer of type ``cls``; Refused (its field and reason) when its ``granted`` flag is
    false, ProtocolError when the bytes are not such a message."""
    try:
        reply = codec.decode(cls, data, what=what)
    except codec.CodecError as exc:
        raise ProtocolError(str(exc)) from None
    if not getattr(reply, granted):
        raise refusal(reply.reason, reply.field)
    return reply


def _impedance_fields(stiffness, damping, damping_ratio) -> dict:
    out: dict = {"stiffness": list(map(float, np.ravel(stiffness)))}
    if damping is not None:
        out["damping"] = list(map(float, np.ravel(damping)))
    elif damping_ratio is not None:
        out["damping_ratio"] = float(damping_ratio)
    return out


def _nullspace(nullspace: dict | None) -> skill_pb2.NullSpace:
    ns = skill_pb2.NullSpace()
    if nullspace:
        unknown = set(nullspace) - {"q", "stiffness", "damping"}
        if unknown:
            raise ValueError(f"nullspace: unknown keys {sorted(unknown)}; valid: q, stiffness, damping")
        for key in ("q", "stiffness", "damping"):
            if key in nullspace:
                getattr(ns, key).extend(np.ravel(np.asarray(nullspace[key], float)).tolist())
    return ns


class Arm:
    """A connection to one robot's server. Thread-safe for reading state; issue skills from one thread.

    ``timeout`` [s]: how long to wait for the server's first state. When nothing at all answers at
    ``connect`` (no server, no router), the Arm gives up after ``min(timeout, 2 s)`` instead; pass
    ``wait=True`` to wait the whole ``timeout`` for a server that is still starting.

    ``tls``: this workstation's certificate folder (``vilc certs``; default ``$VILC_TLS_DIR``) for a
    server on another machine (``connect="tls/10.0.0.1:7447"``); ``insecure``: reach one without TLS.

    The first command (a skill, a stream, a simulator or robot operation) takes the robot's commander
    lease: while this process holds it, other clients are refused (:class:`~vilc.client.errors.NotInControl`,
    naming this one). It is given back on :meth:`close` and at exit; :meth:`take_control` takes it
    explicitly (``force=True`` from another holder, whose running skill then ends). Reads (state,
    history, recording) never need it.
    """

    def __init__(self, robot: str = "panda", connect: str = DEFAULT_ENDPOINT, *, timeout: float = 10.0,
                 wait: bool = False, tls: str | os.PathLike | None = None, insecure: bool = False) -> None:
        start = time.monotonic()
        self.robot = robot
        self.connect = connect
        self._t = ClientTransport(connect, robot, tls=tls, insecure=insecure)
        self.keys = self._t.keys
        self._cond = threading.Condition()
        # the newest state: its seq, and the message — decoded only when read (``_raw`` until then), so a
        # 1 kHz stream (several kHz in lockstep) costs a byte compare per state, not a protobuf decode
        self._latest: state_pb2.State | None = None
        self._raw: bytes | None = None
        self._seq: int | None = None
        self._latest_wall = 0.0
        self._cache: ArmState | None = None
        self._results: dict[int, SkillResult] = {}
        self._last_skill = 0
        self.notices: list[skill_pb2.StreamNotice] = []
        self.server_errors: list[str] = []
        self.bad_messages = 0
        self.stepper = None  # set by Sim.lockstep(): waits then advance the simulation instead of sleeping
        self.lease: lease_pb2.LeaseStatus | None = None  # the newest lease change the server reported
        self._alive = True
        self._was_alive = False
        self._restarted = False
        self._t.subscribe(self.keys.state, self._on_state)
        self._t.subscribe(self.keys.status, self._on_status)
        self._t.watch_alive(self._on_alive)
        self._wait_first_state(start, timeout, timeout if wait else min(timeout, CONNECT_TIMEOUT_S))
        self.info = codec.decode(common_pb2.ServerInfo, self._t.query(self.keys.info, None, QUERY_TIMEOUT_S),
                                 what="server info")
        _OPEN_ARMS.add(self)

    # ------------------------------------------------------------------ subscriptions
    def _on_state(self, payload: bytes) -> None:
        seq = codec.state_seq(payload)
        if seq is None:  # not the server's fixed layout: decode it now (it may not be a State at all)
            try:
                msg = codec.decode(state_pb2.State, payload, what="state")
            except codec.CodecError:
                self.bad_messages += 1
                return
            self.accept_state(msg)
            return
        with self._cond:
            if self._newer(seq):
                self._raw, self._seq = payload, seq
            self._cond.notify_all()

    def accept_state(self, msg: state_pb2.State) -> bool:
        """Take a state that arrived another way (a lockstep step's reply) if it is the newest; returns
        whether :attr:`state` is now that state."""
        with self._cond:
            if self._newer(msg.seq):
                self._latest, self._raw, self._seq = msg, None, msg.seq
            self._cond.notify_all()
            return self._seq == msg.seq

    def _newer(self, seq: int) -> bool:
        """Under the lock: whether a state ``seq`` is the newest; if so the cached reading is dropped."""
        if not (self._seq is None or seq >= self._seq or seq + 1000 < self._seq or self._restarted):
            return False
        self._restarted = False
        self._latest_wall = time.monotonic()
        self._cache = None
        return True

    def _message(self) -> state_pb2.State:
        """Under the lock: the newest State, decoded now if it arrived as bytes."""
        if self._raw is not None:
            try:
                self._latest = codec.decode(state_pb2.State, self._raw, what="state")
            except codec.CodecError:  # a stranger's bytes that look like ours: keep the last good state
                self.bad_messages += 1
            self._raw = None
        return self._latest

    def _on_status(self, payload: bytes) -> None:
        try:
            upd = codec.decode(skill_pb2.StatusUpdate, payload, what="status")
        except codec.CodecError:
            self.bad_messages += 1
            return
        which = upd.WhichOneof("update")
        with self._cond:
            if which == "skill":
                self._results[upd.skill.skill_id] = SkillResult.from_message(upd.skill)
            elif which == "stream":
                self.notices.append(upd.stream)
                del self.notices[:-100]
            elif which == "server_error":
                self.server_errors.append(upd.server_error)
            elif which == "lease":
                self.lease = upd.lease
                prev, new = upd.lease.previous.client_id, upd.lease.holder.client_id
                if prev == self._t.client_id and new != prev and upd.lease.event == lease_pb2.LEASE_TAKEN_OVER:
                    log.warning("robot '%s': client %s (host %s, pid %d) took control from this one; %s", self.robot,
                                new, upd.lease.holder.host, upd.lease.holder.pid, upd.lease.detail)
            self._cond.notify_all()

    def _on_alive(self, alive: bool) -> None:
        with self._cond:
            if alive and self._was_alive and not self._alive:
                self._restarted = True  # a new server counts its ticks from 0 again
                log.warning("robot '%s': the server at %s is back; reconnected (its first command takes the lease "
                            "again)", self.robot, self.connect)
            elif not alive and self._alive and self._was_alive:
                log.warning("robot '%s': the server at %s is gone (stopped, or the link was lost); waiting for it "
                            "to come back", self.robot, self.connect)
            self._alive = alive
            self._was_alive = self._was_alive or alive
            self._cond.notify_all()

    def _wait_first_state(self, start: float, timeout: float, connect_timeout: float) -> None:
        with self._cond:
            while self._seq is None:
                waited = time.monotonic() - start
                lonely = waited >= connect_timeout and not self._t.connected()
                if waited >= timeout or lonely:
                    self._t.close()
                    what = "nothing answers there" if lonely else "no state"
                    raise ServerGone(
                        f"no vilc server for robot '{self.robot}' at {self._t.endpoint} ({what} within {waited:.1f} s); "
                        f"start one with: vilc-server --robot {self.robot} --listen {self._t.endpoint}, or pass "
                        "Arm(..., timeout=T, wait=True) to wait longer for one that is starting")
                self._cond.wait(max(0.0, min(timeout - waited, connect_timeout - waited, 0.05)) or 0.01)

    # ------------------------------------------------------------------ the commander lease
    def take_control(self, force: bool = False, timeout: float = 5.0) -> None:
        """Take the robot's commander lease now (the first command takes it anyway). ``force=True`` takes it
        from another client (an operator's override): that client's running skill ends and the arm holds.
        Raises NotInControl naming the holder when another client holds it and ``force`` is False."""
        reply = self._t.lease(take=True, force=force, timeout=timeout)
        if not reply.granted:
            raise refusal(reply.reason, "lease")

    def release_control(self, timeout: float = 5.0) -> None:
        """Give the lease back (close() and exit do this): a running skill of this client ends, the arm holds."""
        reply = self._t.lease(take=False, timeout=timeout)
        if not reply.granted:
            raise refusal(reply.reason, reply.field)

    @property
    def in_control(self) -> bool:
        """Whether this process holds the lease, as the server last reported it."""
        return self.lease is not None and self.lease.holder.client_id == self._t.client_id

    # ------------------------------------------------------------------ the robot itself
    def recover(self, timeout: float = 30.0) -> None:
        """Clear a robot error (libfranka's automatic error recovery; a reconnection after a lost link);
        the arm then holds where it is. Raises Refused with the robot's reason when it cannot."""
        self._robot_op(robot_pb2.RobotRequest(recover=robot_pb2.Recover()), timeout)

    @property
    def gripper(self) -> "ArmGripper":
        """The robot's gripper (the Franka Hand on a real arm)."""
        return ArmGripper(self)

    def _robot_op(self, request: robot_pb2.RobotRequest, timeout: float) -> robot_pb2.RobotReply:
        if self.stepper is None:
            data = self._t.query(self.keys.robot_ops, codec.encode(request), timeout)
        else:  # a held lockstep clock: keep stepping while the hand moves
            pending = self._t.query_start(self.keys.robot_ops, codec.encode(request), timeout)
            while (data := pending.poll()) is None:
                self.stepper.step(10)
        return _answer(robot_pb2.RobotReply, data, "robot reply", granted="ok")

    # ------------------------------------------------------------------ state
    @property
    def state(self) -> ArmState:
        """The newest state (non-blocking)."""
        with self._cond:
            if self._cache is None:
                self._cache = ArmState.from_message(self._message())
            return self._cache

    def get_joints(self) -> np.ndarray:
        """Joint positions [rad], shape (7,)."""
        return self.state.q.copy()

    def get_pose(self) -> np.ndarray:
        """End-effector pose in the base frame, 4x4."""
        return self.state.O_T_EE.copy()

    def wait_for_state(self, min_seq: int, timeout: float = 5.0) -> ArmState:
        """Block until a state with ``seq >= min_seq`` arrived."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while self._seq < min_seq:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise Timeout(f"no state with seq >= {min_seq} within {timeout:g} s (newest {self._seq})")
                if self.stepper is not None:
                    self._cond.release()
                    try:
                        self.stepper.step(max(1, min(100, min_seq - self._seq)))
                    finally:
                        self._cond.acquire()
                else:
                    self._cond.wait(min(left, 0.05))
        return self.state

    # ------------------------------------------------------------------ skills
    def submit(self, request: skill_pb2.SkillRequest) -> int:
        """Submit a SkillRequest; returns the skill id. Raises Refused with the server's field and reason."""
        data = self._t.query(self.keys.skill, codec.encode(skill_pb2.SkillCommand(start=request)), QUERY_TIMEOUT_S)
        reply = _answer(skill_pb2.SkillReply, data, "skill reply")
        with self._cond:
            self._last_skill = reply.skill_id
            self._results.setdefault(reply.skill_id, SkillResult(reply.skill_id, request.name, "running", "", "", 0, 0, 0.0))
        return reply.skill_id

    def stop_skill(self, skill_id: int | None = None) -> None:
        """Stop the running skill (or ``skill_id``); the arm holds where it is."""
        data = self._t.query(self.keys.skill, codec.encode(skill_pb2.SkillCommand(stop=skill_pb2.StopSkill(
            skill_id=skill_id or 0))), QUERY_TIMEOUT_S)
        _answer(skill_pb2.SkillReply, data, "stop reply")

    def skill_result(self, skill_id: int | None = None) -> SkillResult | None:
        with self._cond:
            return self._results.get(skill_id or self._last_skill)

    def is_skill_done(self, skill_id: int | None = None) -> bool:
        result = self.skill_result(skill_id)
        return result is not None and result.finished

    def wait_for_skill(self, timeout: float | None = None, skill_id: int | None = None) -> SkillResult:
        """Block until the skill ended; returns its result (raises Timeout, ServerGone). ``timeout`` [s]:
        wall time, or robot time under a held lockstep clock."""
        skill_id = skill_id or self._last_skill
        if not skill_id:
            raise ValueError("no skill was submitted from this Arm")
        since = self._since()
        ended_at = None  # lockstep: when a stepped state showed the skill no longer running
        with self._cond:
            while True:
                result = self._results.get(skill_id)
                if result is not None and result.finished:
                    return result
                now = time.monotonic()
                if timeout is not None and self._elapsed(since) > timeout:
                    raise Timeout(f"skill {skill_id} still running after {timeout:g} s; "
                                  "call arm.stop_skill() to stop it or wait longer")
                if not self._alive or (self.stepper is None and now - self._latest_wall > STATE_SILENCE_S):
                    raise ServerGone(f"the server of robot '{self.robot}' stopped answering while skill {skill_id} ran")
                if self.stepper is None:
                    self._cond.wait(0.05)
                elif ended_at is not None:
                    # The clock stays held while the status is on its way: how many ticks a blocking call
                    # steps depends on the ticks alone, never on when a message arrived.
                    if now - ended_at > STATE_SILENCE_S:
                        raise ProtocolError(f"skill {skill_id} ended (tick {self.stepper.state.seq}) but its "
                                            f"status did not arrive within {STATE_SILENCE_S:g} s")
                    self._cond.wait(0.01)
                else:
                    self._cond.release()
                    try:
                        state = self.stepper.step(self.stepper.chunk)
                    finally:
                        self._cond.acquire()
                    if state is not None and state.skill_id != skill_id:
                        ended_at = time.monotonic()

    def _since(self) -> tuple[float, int]:
        return time.monotonic(), self.stepper.ticks if self.stepper is not None else 0

    def _elapsed(self, since: tuple[float, int]) -> float:
        """Seconds since ``since`` (from :meth:`_since`): robot time under a held lockstep clock (a loaded
        machine may step slower than real time, and the skill's end comes with its ticks), else wall time."""
        if self.stepper is not None:
            return (self.stepper.ticks - since[1]) * self.info.tick_s
        return time.monotonic() - since[0]

    def _run(self, request: skill_pb2.SkillRequest, block: bool, timeout: float | None) -> SkillResult | int:
        skill_id = self.submit(request)
        if not block:
            return skill_id
        result = self.wait_for_skill(timeout, skill_id)
        if result.state == "failed":
            raise SkillFailed(result)
        return result

    @staticmethod
    def _termination(term: Termination | None, default: Termination | None, walls: VirtualWalls | None):
        t = term if term is not None else default
        if walls is not None:
            t = walls if t is None else (t | walls)
        return None if t is None else t.to_proto()

    # ------------------------------------------------------------------ joint motions
    def goto_joints(self, q: npt.ArrayLike, duration: float = 3.0, *, block: bool = True,
                    stiffness: npt.ArrayLike | None = None, damping: npt.ArrayLike | None = None,
                    termination: Termination | None = None, timeout: float | None = None,
                    name: str = "goto_joints") -> SkillResult | int:
        """Min-jerk move to joints ``q`` [rad] (7,) in ``duration`` [s], joint impedance with Coriolis
        compensation. Ends when the joints are within 5e-4 rad of ``q`` (or 2 s after the trajectory)."""
        q = np.asarray(q, dtype=float).ravel()
        ctrl = skill_pb2.JointImpedance()
        if stiffness is not None:
            ctrl.stiffness.extend(np.ravel(np.asarray(stiffness, float)).tolist())
        if damping is not None:
            ctrl.damping.extend(np.ravel(np.asarray(damping, float)).tolist())
        req = skill_pb2.SkillRequest(name=name, min_jerk_joints=skill_pb2.MinJerkJoints(q_goal=q.tolist(), duration=duration),
                                     joint_impedance=ctrl)
        default = FinalJoints(tolerance=5e-4, velocity_tolerance=5e-3) | TimeLimit(0.0, 2.0)
        t = self._termination(termination, default, None)
        req.termination.CopyFrom(t)
        return self._run(req, block, timeout if timeout is not None else duration + 10.0)

    # ------------------------------------------------------------------ Cartesian motions
    def _cartesian(self, stiffness, damping, damping_ratio, inertia_shaping, inertia, nullspace,
                   geometric_stiffness=False, variable=False) -> skill_pb2.CartesianImpedance:
        ctrl = skill_pb2.CartesianImpedance(**_impedance_fields(stiffness, damping, damping_ratio),
                                            inertia_shaping=inertia_shaping, geometric_stiffness=geometric_stiffness,
                                            variable=variable)
        if inertia is not None:
            ctrl.inertia.extend(np.ravel(np.asarray(inertia, float)).tolist())
        ctrl.nullspace.CopyFrom(_nullspace(nullspace))
        return ctrl

    def goto_pose(self, pose: poses.PoseLike, duration: float = 3.0, *, block: bool = True,
                  stiffness: npt.ArrayLike = DEFAULT_CARTESIAN_STIFFNESS, damping: npt.ArrayLike | None = None,
                  damping_ratio: float | None = 1.0, linear: bool = False, inertia_shaping: bool = False,
                  inertia: npt.ArrayLike | None = None, geometric_stiffness: bool = False,
                  nullspace: dict | None = None, termination: Termination | None = None,
                  walls: VirtualWalls | None = None, timeout: float | None = None,
                  name: str = "goto_pose") -> SkillResult | int:
        """Move the end effector to ``pose`` (4x4, or (position, quaternion w-x-y-z)) in ``duration`` [s]
        under Cartesian impedance. ``stiffness``: 6 values [N/m x3, Nm/rad x3] or a 6x6 SPD matrix;
        damping: explicit, else ``damping_ratio`` zeta (d = 2 zeta sqrt(k lambda)), else None → the thesis's
        d = 2 sqrt(k). Ends at the goal (1 mm, 0.01 rad) or 2 s after the trajectory."""
        goal = poses.to_proto(pose)
        ctrl = self._cartesian(stiffness, damping, damping_ratio, inertia_shaping, inertia, nullspace, geometric_stiffness)
        req = skill_pb2.SkillRequest(name=name, cartesian_impedance=ctrl)
        if linear:
            req.linear_pose.CopyFrom(skill_pb2.LinearPose(goal=goal, duration=duration))
        else:
            req.min_jerk_pose.CopyFrom(skill_pb2.MinJerkPose(goal=goal, duration=duration))
        req.termination.CopyFrom(self._termination(termination, FinalPose() | TimeLimit(0.0, 2.0), walls))
        return self._run(req, block, timeout if timeout is not None else duration + 10.0)

    def goto_pose_delta(self, translation: npt.ArrayLike = (0.0, 0.0, 0.0), rotation: npt.ArrayLike | None = None,
                        duration: float = 3.0, *, frame: str = "base", block: bool = True,
                        stiffness: npt.ArrayLike = DEFAULT_CARTESIAN_STIFFNESS, damping: npt.ArrayLike | None = None,
                        damping_ratio: float | None = 1.0, linear: bool = False, nullspace: dict | None = None,
                        termination: Termination | None = None, walls: VirtualWalls | None = None,
                        timeout: float | None = None, name: str = "goto_pose_delta") -> SkillResult | int:
        """Move by ``translation`` [m] and ``rotation`` (quaternion, rotation vector or matrix) from the
        pose the skill starts at, expressed in the ``"base"`` frame or the ``"ee"`` frame."""
        if frame not in ("base", "ee"):
            raise ValueError(f"frame {frame!r}: use 'base' or 'ee'")
        delta = common_pb2.Pose(position=list(map(float, translation)), quaternion=poses.rotation_to_quat(rotation).tolist())
        ctrl = self._cartesian(stiffness, damping, damping_ratio, False, None, nullspace)
        req = skill_pb2.SkillRequest(name=name, cartesian_impedance=ctrl, relative_pose=skill_pb2.RelativePose(
            delta=delta, duration=duration, frame=skill_pb2.POSE_FRAME_EE if frame == "ee" else skill_pb2.POSE_FRAME_BASE,
            linear=linear))
        req.termination.CopyFrom(self._termination(termination, FinalPose() | TimeLimit(0.0, 2.0), walls))
        return self._run(req, block, timeout if timeout is not None else duration + 10.0)

    def execute_pose_trajectory(self, trajectory: Sequence[poses.PoseLike] | np.ndarray, rate_hz: float, *,
                                stiffness: npt.ArrayLike | Callable = THESIS_STIFFNESS,
                                stiffness_profile: npt.ArrayLike | None = None, profile_rate_hz: float = 100.0,
                                damping: npt.ArrayLike | None = None, damping_ratio: float | None = None,
                                goal_offset: npt.ArrayLike = (0.0, 0.0, 0.0), extend_s: float | None = None,
                                velocity_feedforward: bool = False, termination: Termination | None = None,
                                walls: VirtualWalls | None = None, block: bool = True, timeout: float | None = None,
                                variable: bool = False, learned_model=None, stability_guard: bool = True,
                                name: str = "pose_playback") -> SkillResult | int:
        """Play back recorded poses at ``rate_hz`` under Cartesian impedance (the thesis's execution phase).

        ``trajectory``: (N, 4, 4) poses or a sequence of poses; ``goal_offset`` [m] is reached ``extend_s``
        after the last sample (default 2 s when an offset is given) — the thesis presses the brick home
        with a goal 3 cm below. ``stiffness_profile``: optional (N, 3) translational stiffness per sample.
        ``stiffness`` may also be a callable ``f(t, state) -> (k_x, k_y, k_z)`` [N/m] of the playback time
        [s] and the :class:`ArmState`: it is evaluated at ``profile_rate_hz`` and streamed into the skill
        (in step with a held lockstep clock, else on the wall clock); rotational stiffness is then 30.
        ``variable``: also take stiffness streamed during the playback by someone else.
        ``learned_model``: an exported ``ImpedanceModel`` (vilc.client.learning.export.to_proto) that the
        server evaluates every tick for the translational stiffness (in-loop VILC); ``stability_guard``
        keeps Theorem 1's guard on it. Damping defaults to the thesis's d = 2 sqrt(k)."""
        if callable(stiffness):
            return self._execute_with_profile(trajectory, rate_hz, stiffness, profile_rate_hz, damping, damping_ratio,
                                              goal_offset, extend_s, velocity_feedforward, termination, walls,
                                              timeout, name)
        Ts = np.asarray([poses.as_matrix(p) for p in trajectory]) if not isinstance(trajectory, np.ndarray) \
            else np.asarray(trajectory, float)
        if Ts.ndim != 3 or Ts.shape[1:] != (4, 4) or Ts.shape[0] < 1:
            raise ValueError(f"trajectory: expected (N, 4, 4) poses, got shape {Ts.shape}")
        from vilc.protocol import geometry

        offset = np.asarray(goal_offset, float)
        if extend_s is None:
            extend_s = 2.0 if np.any(offset != 0) else 0.0
        pb = skill_pb2.PosePlayback(rate_hz=rate_hz, positions=Ts[:, :3, 3].ravel().tolist(),
                                    quaternions=geometry.matrix_to_quat(Ts[:, :3, :3]).ravel().tolist(),
                                    goal_offset=offset.tolist(), extend_s=extend_s,
                                    velocity_feedforward=velocity_feedforward)
        if stiffness_profile is not None:
            prof = np.asarray(stiffness_profile, float)
            if prof.shape != (Ts.shape[0], 3):
                raise ValueError(f"stiffness_profile: expected shape ({Ts.shape[0]}, 3), got {prof.shape}")
            pb.stiffness.extend(prof.ravel().tolist())
        if learned_model is not None:
            learned = skill_pb2.LearnedImpedance(model=learned_model, rotational_stiffness=list(np.ravel(stiffness)[3:6])
                                                 if np.size(stiffness) == 6 else [],
                                                 disable_stability_guard=not stability_guard)
            if damping_ratio is not None:
                learned.damping_ratio = damping_ratio
            req = skill_pb2.SkillRequest(name=name, pose_playback=pb, learned_impedance=learned)
        else:
            ctrl = self._cartesian(stiffness, damping, damping_ratio, False, None, None, variable=variable)
            req = skill_pb2.SkillRequest(name=name, pose_playback=pb, cartesian_impedance=ctrl)
        req.termination.CopyFrom(self._termination(termination, TimeLimit(0.0, 0.0), walls))
        duration = (Ts.shape[0] - 1) / rate_hz + extend_s
        return self._run(req, block, timeout if timeout is not None else duration + 10.0)

    def _followed(self, stream):
        """Under a held lockstep clock, every step waits for this stream's newest message (so what the
        ticks see does not depend on when a message happened to arrive)."""
        if self.stepper is not None:
            self.stepper.follow(stream)
        return stream

    def _execute_with_profile(self, trajectory, rate_hz, profile: Callable, profile_rate_hz, damping, damping_ratio,
                              goal_offset, extend_s, velocity_feedforward, termination, walls, timeout, name):
        rot = THESIS_STIFFNESS[3:]
        s0 = self.state
        k0 = np.asarray(profile(0.0, s0), dtype=float).ravel()
        if k0.shape != (3,):
            raise ValueError(f"the stiffness profile must return 3 values (k_x, k_y, k_z), got shape {k0.shape}")
        skill_id = self.execute_pose_trajectory(
            trajectory, rate_hz, stiffness=[*k0, *rot], damping=damping, damping_ratio=damping_ratio,
            goal_offset=goal_offset, extend_s=extend_s, velocity_feedforward=velocity_feedforward,
            termination=termination, walls=walls, block=False, variable=True, name=name)
        stream = self._followed(ImpedanceStream(self, skill_id))
        ticks = max(1, int(round(1.0 / (profile_rate_hz * self.info.tick_s))))
        period = 1.0 / profile_rate_hz
        since = self._since()
        t_start = None
        try:
            while not self.is_skill_done(skill_id):
                state = self.state
                if state.skill_id == skill_id:
                    t_start = state.time if t_start is None else t_start
                    k = np.asarray(profile(state.time - t_start, state), dtype=float).ravel()
                    stream.send(stiffness=[*k, *rot])
                elif t_start is not None:  # it ran and the newest state shows it over: its status is on its way
                    break
                if self.stepper is not None:
                    self.stepper.step(ticks)
                else:
                    time.sleep(period)
                if timeout is not None and self._elapsed(since) > timeout:
                    raise Timeout(f"playback with a stiffness profile still running after {timeout:g} s")
        finally:
            if self.stepper is not None and stream in self.stepper.streams:
                self.stepper.streams.remove(stream)
        result = self.wait_for_skill(10.0, skill_id)
        if result.state == "failed":
            raise SkillFailed(result)
        return result

    def run_guide_mode(self, duration: float, *, block: bool = True, damping: npt.ArrayLike | None = None,
                       termination: Termination | None = None, name: str = "guide_mode") -> SkillResult | int:
        """Gravity compensation only for ``duration`` [s]: the arm can be moved by hand (kinaesthetic teaching)."""
        ctrl = skill_pb2.GuideMode()
        if damping is not None:
            ctrl.damping.extend(np.ravel(np.asarray(damping, float)).tolist())
        req = skill_pb2.SkillRequest(name=name, hold=skill_pb2.Hold(), guide_mode=ctrl)
        req.termination.CopyFrom(self._termination(termination, TimeLimit(duration, 0.0), None))
        return self._run(req, block, duration + 10.0)

    def hold(self, *, block: bool = False, termination: Termination | None = None, name: str = "hold",
             stiffness: npt.ArrayLike | None = None) -> SkillResult | int:
        """Hold the current joints with joint impedance (until another skill or the termination)."""
        ctrl = skill_pb2.JointImpedance()
        if stiffness is not None:
            ctrl.stiffness.extend(np.ravel(np.asarray(stiffness, float)).tolist())
        req = skill_pb2.SkillRequest(name=name, hold=skill_pb2.Hold(), joint_impedance=ctrl)
        if termination is not None:
            req.termination.CopyFrom(termination.to_proto())
        return self._run(req, block, None)

    # ------------------------------------------------------------------ streams
    def start_impedance_stream(self, *, stiffness: npt.ArrayLike = DEFAULT_CARTESIAN_STIFFNESS,
                               damping: npt.ArrayLike | None = None, damping_ratio: float | None = 1.0,
                               timeout_s: float = 0.1, velocity_feedforward: bool = False,
                               inertia_shaping: bool = False, inertia: npt.ArrayLike | None = None,
                               nullspace: dict | None = None, termination: Termination | None = None,
                               walls: VirtualWalls | None = None, name: str = "impedance_stream") -> ImpedanceStream:
        """Start a pose stream under variable Cartesian impedance; returns the stream to ``send`` targets to.

        The newest target wins; stiffness and damping may be streamed too. When nothing arrives for
        ``timeout_s`` the skill ends and the arm holds where it is. Use as a context manager."""
        ctrl = self._cartesian(stiffness, damping, damping_ratio, inertia_shaping, inertia, nullspace, variable=True)
        req = skill_pb2.SkillRequest(name=name, pose_stream=skill_pb2.PoseStream(velocity_feedforward=velocity_feedforward),
                                     cartesian_impedance=ctrl)
        req.termination.CopyFrom(self._termination(termination, StreamTimeout(timeout_s), walls))
        skill_id = self.submit(req)
        return self._followed(ImpedanceStream(self, skill_id))

    def start_joint_stream(self, *, stiffness: npt.ArrayLike | None = None, timeout_s: float = 0.1,
                           velocity_feedforward: bool = False, name: str = "joint_stream") -> JointStreamHandle:
        """Start a joint-position stream under joint impedance; ``send(q=...)`` targets to it."""
        ctrl = skill_pb2.JointImpedance()
        if stiffness is not None:
            ctrl.stiffness.extend(np.ravel(np.asarray(stiffness, float)).tolist())
        req = skill_pb2.SkillRequest(name=name, joint_stream=skill_pb2.JointStream(velocity_feedforward=velocity_feedforward),
                                     joint_impedance=ctrl)
        req.termination.CopyFrom(StreamTimeout(timeout_s).to_proto())
        return self._followed(JointStreamHandle(self, self.submit(req)))

    def start_torque_stream(self, *, tau: npt.ArrayLike | None = None, timeout_s: float = 0.1,
                            name: str = "torque_stream") -> TorqueStream:
        """Joint torques passed through (gravity excluded; clamped and rate-limited by the server's
        safety layer); ``send(tau=...)`` them. The arm holds where it is when the stream stops."""
        ctrl = skill_pb2.TorquePassThrough(tau=[] if tau is None else np.ravel(np.asarray(tau, float)).tolist())
        req = skill_pb2.SkillRequest(name=name, hold=skill_pb2.Hold(), torque=ctrl)
        req.termination.CopyFrom(StreamTimeout(timeout_s).to_proto())
        return self._followed(TorqueStream(self, self.submit(req)))

    def publish_stream(self, payload: bytes) -> None:
        self._t.put(self.keys.stream, payload)

    # ------------------------------------------------------------------ telemetry
    def history_records(self, seconds: float = 0.0, since_seq: int = 0, until_seq: int = 0) -> np.ndarray:
        """Encoded States kept by the server (its ring buffer, default 30 s), oldest first, (N, size) uint8."""
        req = state_pb2.HistoryRequest(seconds=seconds, since_seq=since_seq, until_seq=until_seq)
        deadline = time.monotonic() + QUERY_TIMEOUT_S
        while True:
            try:
                parts = self._t.query_all(self.keys.history, codec.encode(req), QUERY_TIMEOUT_S)
                break
            except Refused as exc:  # the server's rate limit: its budget refills; ask again shortly
                if exc.field != "rate" or time.monotonic() > deadline:
                    raise
                time.sleep(0.1)
        try:
            chunks = [codec.state_batch_records(p, what="history reply") for p in parts]
        except codec.CodecError as exc:
            raise ProtocolError(str(exc)) from None
        if not chunks:
            return np.zeros((0, codec.LAYOUT.size), dtype=np.uint8)
        records = np.concatenate(chunks)
        return records[np.argsort(codec.record_seqs(records), kind="stable")]

    def history(self, seconds: float = 0.0, since_seq: int = 0, until_seq: int = 0) -> dict[str, np.ndarray]:
        """The last ``seconds`` of telemetry (or ticks ``since_seq``..``until_seq``) as numpy columns,
        one row per tick: ``seq``, ``time`` [s], ``q`` (N, 7), ``O_T_EE`` (N, 16, column-major), ..."""
        return codec.state_columns(self.history_records(seconds, since_seq, until_seq))

    def record(self, path, **kw):
        """Record this robot's telemetry to an MCAP file: ``with arm.record("run.mcap"): ...``.

        See :class:`vilc.client.recorder.Recorder` (keyword arguments: compression, chunk_size, backfill)."""
        from vilc.client.recorder import Recorder

        return Recorder(self, path, **kw)

    # ------------------------------------------------------------------ lifecycle
    @property
    def transport(self) -> ClientTransport:
        return self._t

    def close(self) -> None:
        _OPEN_ARMS.discard(self)
        self._t.close()

    def __enter__(self) -> "Arm":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class ArmGripper:
    """The robot's gripper. Each call blocks until the hand is done and returns the width [m] it ended at;
    a refused or failed command raises Refused with the reason."""

    TIMEOUT_S = 60.0  # homing a Franka Hand takes seconds

    def __init__(self, arm: Arm) -> None:
        self._arm = arm

    def homing(self) -> float:
        return self._arm._robot_op(robot_pb2.RobotRequest(gripper_homing=robot_pb2.GripperHoming()),
                                   self.TIMEOUT_S).gripper_width

    def move(self, width: float, speed: float = 0.05) -> float:
        req = robot_pb2.RobotRequest(gripper_move=robot_pb2.GripperMove(width=width, speed=speed))
        return self._arm._robot_op(req, self.TIMEOUT_S).gripper_width

    def grasp(self, width: float, force: float = 20.0, speed: float = 0.05, epsilon_inner: float = 0.005,
              epsilon_outer: float = 0.005) -> float:
        req = robot_pb2.RobotRequest(gripper_grasp=robot_pb2.GripperGrasp(
            width=width, speed=speed, force=force, epsilon_inner=epsilon_inner, epsilon_outer=epsilon_outer))
        return self._arm._robot_op(req, self.TIMEOUT_S).gripper_width

    @property
    def width(self) -> float:
        """The width of the newest state [m] (non-blocking)."""
        return self._arm.state.gripper_width
