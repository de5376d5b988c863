"""The connection under an :class:`~vilc.client.arm.Arm`: the transport, the newest state (decoded
only when read), the skills' results from the status key, the commander lease, and the waits
(on the wall clock, or by stepping a held lockstep clock). The skills themselves are the Arm's.
"""

from __future__ import annotations

import logging
import os
import threading
import time
import weakref

import numpy as np

from vilc.client.clock import WALL, Clock
from vilc.client.errors import ProtocolError, Refused, ServerGone, SkillFailed, Timeout
from vilc.client.state import ArmState, SkillResult
from vilc.client.transport import ClientTransport, decode_reply
from vilc.protocol import codec, common_pb2, lease_pb2, robot_pb2, skill_pb2, state_pb2
from vilc.protocol import keys as keys_mod

log = logging.getLogger("vilc.client")

DEFAULT_ENDPOINT = keys_mod.DEFAULT_ENDPOINT
QUERY_TIMEOUT_S = 10.0
STATE_SILENCE_S = 3.0  # no state for this long while waiting → the server is gone
CONNECT_TIMEOUT_S = 2.0  # nothing to talk to at the endpoint after this long → fail (unless asked to wait longer)

_OPEN_ARMS: "weakref.WeakSet[ArmLink]" = weakref.WeakSet()


def open_arms(connect: str, robot: str) -> list[ArmLink]:
    """The open ``Arm``s of this process on ``robot`` at ``connect`` (a ``Sim`` hands them the state its
    reset or step produced, so ``arm.state`` is never older than what the simulator just did)."""
    return [a for a in list(_OPEN_ARMS) if a.connect == connect and a.robot == robot and a._alive]


class ArmLink:
    """One robot's server, as a client sees it: state, skill results, lease, history (see :class:`Arm`)."""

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
        self.clock: Clock = WALL  # Sim.lockstep(arm) gives it its held clock (use_clock): waits then step
        self._ran: set[int] = set()  # skills a stepped state showed running (lockstep)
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
            if msg.skill_id:  # a stepped state shows this skill running: see wait_for_skill
                if len(self._ran) > 1000:
                    self._ran.clear()
                self._ran.add(msg.skill_id)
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
        assert self._latest is not None  # read only once the first state came (the constructor waits for it)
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
        self._t.lease(take=True, force=force, timeout=timeout)

    def release_control(self, timeout: float = 5.0) -> None:
        """Give the lease back (close() and exit do this): a running skill of this client ends, the arm holds."""
        self._t.lease(take=False, timeout=timeout)

    @property
    def in_control(self) -> bool:
        """Whether this process holds the lease, as the server last reported it."""
        return self.lease is not None and self.lease.holder.client_id == self._t.client_id

    # ------------------------------------------------------------------ the robot itself
    def recover(self, timeout: float = 30.0) -> None:
        """Clear a robot error (libfranka's automatic error recovery; a reconnection after a lost link);
        the arm then holds where it is. Raises Refused with the robot's reason when it cannot."""
        self._robot_op(robot_pb2.RobotRequest(recover=robot_pb2.Recover()), timeout)

    def use_clock(self, clock: Clock | None) -> None:
        """Wait on ``clock`` from now on (None: the wall clock); see :mod:`vilc.client.clock`."""
        self.clock = clock if clock is not None else WALL

    @property
    def stepper(self) -> Clock | None:
        """The held lockstep clock this Arm steps while it waits, or None."""
        return self.clock if self.clock.held else None

    def _robot_op(self, request: robot_pb2.RobotRequest, timeout: float) -> robot_pb2.RobotReply:
        if not self.clock.held:
            data = self._t.query(self.keys.robot_ops, codec.encode(request), timeout)
        else:  # a held lockstep clock: keep stepping while the hand moves
            pending = self._t.query_start(self.keys.robot_ops, codec.encode(request), timeout)
            while (got := pending.poll()) is None:
                self.clock.advance(0.0, 10)
            data = got
        return decode_reply(robot_pb2.RobotReply, data, "robot reply")

    # ------------------------------------------------------------------ state
    @property
    def state(self) -> ArmState:
        """The newest state (non-blocking)."""
        with self._cond:
            if self._cache is None:
                self._cache = ArmState.from_message(self._message())
            return self._cache

    def get_joints(self) -> np.ndarray:
        """Joint positions of the newest state [rad], shape (7,): ``arm.state.q`` itself, read-only (no
        copy; ``.copy()`` it to change it)."""
        return self.state.q

    def get_pose(self) -> np.ndarray:
        """End-effector pose of the newest state in the base frame O, shape (4, 4), translation [m]:
        ``arm.state.O_T_EE`` itself, read-only (no copy; ``.copy()`` it to make a target from it)."""
        return self.state.O_T_EE

    def wait_for_state(self, min_seq: int, timeout: float = 5.0) -> ArmState:
        """Block until a state with ``seq >= min_seq`` arrived."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while (seq := -1 if self._seq is None else self._seq) < min_seq:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise Timeout(f"no state with seq >= {min_seq} within {timeout:g} s (newest {self._seq})")
                self.clock.wait(self._cond, min(left, 0.05), max(1, min(100, min_seq - seq)))
        return self.state

    # ------------------------------------------------------------------ skills
    def submit(self, request: skill_pb2.SkillRequest) -> int:
        """Submit a SkillRequest; returns the skill id. Raises Refused with the server's field and reason."""
        data = self._t.query(self.keys.skill, codec.encode(skill_pb2.SkillCommand(start=request)), QUERY_TIMEOUT_S)
        reply = decode_reply(skill_pb2.SkillReply, data, "skill reply")
        with self._cond:
            self._last_skill = reply.skill_id
            self._results.setdefault(reply.skill_id, SkillResult(reply.skill_id, request.name, "running", "", "", 0, 0, 0.0))
        return reply.skill_id

    def stop_skill(self, skill_id: int | None = None) -> None:
        """Stop the running skill (or ``skill_id``); the arm holds where it is."""
        data = self._t.query(self.keys.skill, codec.encode(skill_pb2.SkillCommand(stop=skill_pb2.StopSkill(
            skill_id=skill_id or 0))), QUERY_TIMEOUT_S)
        decode_reply(skill_pb2.SkillReply, data, "stop reply")

    def skill_result(self, skill_id: int | None = None) -> SkillResult | None:
        """The newest known result of ``skill_id`` (default: the last one submitted), or None."""
        with self._cond:
            return self._results.get(skill_id or self._last_skill)

    def is_skill_done(self, skill_id: int | None = None) -> bool:
        """Whether ``skill_id`` (default: the last one submitted) has ended, as the server last reported.
        Under a held clock also as the stepped states show it: over once a stepped state showed it
        running and the newest shows another skill — its status is a message of its own and may come a
        step later, and the ticks a caller steps must not depend on when it arrives."""
        skill_id = skill_id or self._last_skill
        with self._cond:
            if self.stepper is not None and skill_id in self._ran and self._message().skill_id != skill_id:
                return True
            result = self._results.get(skill_id)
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
            if self.stepper is not None and skill_id in self._ran and self._message().skill_id != skill_id:
                ended_at = time.monotonic()  # it ran, and the newest stepped state is past it
            while True:
                result = self._results.get(skill_id)
                # Under a held clock the ticks stepped must not depend on when the status arrives: it is
                # taken only once a stepped state shows the skill over (a status that overtook the state
                # of the skill's last tick would otherwise save a chunk on one run and not on the next).
                if result is not None and result.finished and (self.stepper is None or ended_at is not None):
                    return result
                now = time.monotonic()
                if timeout is not None and self._elapsed(since) > timeout:
                    raise Timeout(f"skill {skill_id} still running after {timeout:g} s; "
                                  "call arm.stop_skill() to stop it or wait longer")
                held = self.clock.held
                if not self._alive or (not held and now - self._latest_wall > STATE_SILENCE_S):
                    raise ServerGone(f"the server of robot '{self.robot}' stopped answering while skill {skill_id} ran")
                if not held:
                    self.clock.wait(self._cond, 0.05, 0)
                elif ended_at is not None:
                    # The clock stays held while the status is on its way: how many ticks a blocking call
                    # steps depends on the ticks alone, never on when a message arrived.
                    if now - ended_at > STATE_SILENCE_S:
                        raise ProtocolError(f"skill {skill_id} ended (tick {self.state.seq}) but its "
                                            f"status did not arrive within {STATE_SILENCE_S:g} s")
                    self._cond.wait(0.01)
                else:
                    state = self.clock.wait(self._cond, 0.0, self.clock.chunk)
                    if state is not None and state.skill_id != skill_id:
                        ended_at = time.monotonic()

    def _since(self) -> float:
        return self.clock.now(self.info.tick_s)

    def _elapsed(self, since: float) -> float:
        """Seconds since ``since`` (from :meth:`_since`): robot time under a held lockstep clock (a loaded
        machine may step slower than real time, and the skill's end comes with its ticks), else wall time."""
        return self.clock.now(self.info.tick_s) - since

    def run_skill(self, request: skill_pb2.SkillRequest, *, block: bool = True,
                  timeout: float | None = None) -> SkillResult | int:
        """Run any skill (:func:`vilc.client.requests.skill_request` builds one, extensions' parts
        included): with ``block``, wait up to ``timeout`` [s] for its end and return its result (raises
        SkillFailed on a failure), else return its id at once."""
        return self._run(request, block, timeout)

    def _run(self, request: skill_pb2.SkillRequest, block: bool, timeout: float | None) -> SkillResult | int:
        skill_id = self.submit(request)
        if not block:
            return skill_id
        result = self.wait_for_skill(timeout, skill_id)
        if result.state == "failed":
            raise SkillFailed(result)
        return result

    def publish_stream(self, payload: bytes) -> None:
        """Publish an encoded StreamTarget on the stream key (a stream handle's send does this)."""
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
        """The Zenoh transport this Arm uses (shared by the process's Arms and Sims on the same endpoint)."""
        return self._t

    def close(self) -> None:
        """Close the connection; the last user of the robot in this process gives the lease back."""
        _OPEN_ARMS.discard(self)
        self._t.close()

