"""The skill engine: one tick = model update → trajectory generator → feedback controller →
termination handler → safety layer → telemetry.

The engine always has a skill: when no user skill runs, an *idle* skill holds the arm (at the
end of the trajectory after a normal end, where it is after a stop, a contact, a wall or a fault).
A skill submitted from a network thread waits in a queue and replaces the running one between two
ticks; the tick that swaps computes its command with the new skill, so there is no gap. Nothing here
raises into the loop: a part that fails or commands NaN is replaced by a hold and reported.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from vilc.protocol import common_pb2, limits, skill_pb2
from vilc.server.backends.base import RobotState
from vilc.server.bounded import LRU
from vilc.server.config import ServerConfig
from vilc.server.description import RobotDescription
from vilc.server.model import RobotModel
from vilc.server.safety import Safety
from vilc.server.skills.base import (
    FAILED_REASONS,
    HOLD_DESIRED_REASONS,
    Command,
    Desired,
    Ending,
    Impedance,
    Space,
    StreamSample,
    TickContext,
)
from vilc.server.skills.build import SkillSpec
from vilc.server.skills.control.joint_impedance import JointImpedance
from vilc.server.skills.termination.compose import Never
from vilc.server.skills.trajectory.hold import Hold
from vilc.server.telemetry import Telemetry, TickRecord

log = logging.getLogger("vilc.server.engine")

IDLE_ID = 0


@dataclass
class Skill:
    """A skill in the engine: its parts, id and life."""

    id: int
    spec: SkillSpec
    state: common_pb2.SkillState = common_pb2.SKILL_RUNNING
    t0: float = 0.0
    start_seq: int = 0

    def __post_init__(self) -> None:
        self.generator = self.spec.generator
        self.controller = self.spec.controller
        self.termination = self.spec.termination

    @property
    def name(self) -> str:
        """The skill's name (its request's)."""
        return self.spec.name


class Inbox:
    """The newest validated stream sample (newest wins) — written by the stream callback thread,
    read once per tick. Reference assignment is atomic, so no lock is needed.

    Per sender it keeps the highest seq that arrived (lockstep barriers) and the highest one accepted
    (the seq gate), for the ``limits.MAX_STREAM_SENDERS`` senders heard from most recently."""

    def __init__(self) -> None:
        self.latest: StreamSample | None = None
        self.refused = 0
        self.superseded = 0
        self.stale = 0  # refused: seq not above the sender's last accepted one
        self.jump = 0  # poses that jumped too far from the previous target (clipped or refused)
        self.lead = 0  # poses too far ahead of the measured pose (clipped or refused)
        self.last_seq: LRU[int, int] = LRU(limits.MAX_STREAM_SENDERS)  # sender → highest seq received
        self.accepted_seq: LRU[int, int] = LRU(limits.MAX_STREAM_SENDERS)  # sender → highest seq accepted

    def arrived(self, sender: int, seq: int) -> None:
        """A message arrived (valid or not): messages of this sender skipped before it were superseded."""
        last = self.last_seq.get(sender, 0)
        if seq > last:
            if last:  # a hostile jump of the seq is not 2^64 lost messages
                self.superseded += min(seq - last - 1, limits.MAX_SUPERSEDED_PER_GAP)
            self.last_seq.set(sender, seq)

    def offer(self, sample: StreamSample) -> None:
        """Hand a validated sample to the next tick (one not used yet is superseded and counted)."""
        prev = self.latest
        if prev is not None and not prev.used:
            self.superseded += 1
        self.accepted_seq.set(sample.sender, sample.seq)
        self.latest = sample

    def seen(self, sender: int, seq: int) -> bool:
        """Whether a message of ``sender`` with ``seq`` or later has arrived."""
        return self.last_seq.get(sender, 0) >= seq


StatusSink = Callable[[skill_pb2.SkillStatus], None]


class Engine:
    def __init__(self, desc: RobotDescription, model: RobotModel, config: ServerConfig, telemetry: Telemetry,
                 publish_status: StatusSink) -> None:
        self.desc = desc
        self.model = model
        self.config = config
        self.dt = config.tick_s
        self.telemetry = telemetry
        self.publish_status = publish_status
        self.safety = Safety(desc, config.safety, config.tick_s)
        self.inbox = Inbox()
        self.ctx = TickContext(state=RobotState(), model=model, dt=self.dt)
        self.desired = Desired()
        self.imp = Impedance()
        self.cmd = Command()
        self.tau = np.zeros(desc.dof)
        # Skills submitted and not started yet: an immutable tuple, replaced whole under _pending_lock, so
        # a network thread iterates its own snapshot while the loop takes them; the loop only *tries*
        # the lock (held for a tuple concatenation) and takes them a tick later when it is busy.
        self._pending: tuple[Skill, ...] = ()
        self._pending_lock = threading.Lock()
        self._stops: deque[tuple[int, str]] = deque()  # (skill id, 0: whichever runs; why)
        self._next_id = 1
        self._id_lock = threading.Lock()  # skills arrive on several network threads
        self.current: Skill = self._idle_hold(None, None)
        self.seq = 0
        self.last_stream_time = -np.inf
        # the tick's numbers: the loop writes its timings here, the engine the rest, telemetry encodes them
        self.record = TickRecord()
        self.started = False

    # ------------------------------------------------------------------ from network threads
    def submit(self, spec: SkillSpec, before: Callable[[int], None] | None = None) -> int:
        """Queue a validated skill; it starts at the next tick. Returns its id.

        ``before(skill_id)`` runs before the skill is queued: a network thread does its own work
        there (encoding the reply) rather than while the next tick, which starts the skill, runs.
        """
        with self._id_lock:
            skill_id = self._next_id
            self._next_id = self._next_id % limits.UINT32_MAX + 1  # the id is a uint32 on the wire; 0 is the idle hold
        if before is not None:
            before(skill_id)
        skill = Skill(skill_id, spec)
        with self._pending_lock:
            self._pending = self._pending + (skill,)
        return skill_id

    def request_stop(self, skill_id: int, detail: str = "stopped on request") -> tuple[bool, str]:
        """Stop skill ``skill_id`` (0: whichever runs) at the next tick; the arm holds. (ok, why not)."""
        pending = self._pending  # read before current: a skill the loop starts meanwhile is in one of them
        current = self.current
        if skill_id and skill_id != current.id and all(s.id != skill_id for s in pending):
            if current.id == IDLE_ID:
                return False, f"skill {skill_id} is not running (no skill is running)"
            return False, f"skill {skill_id} is not running (skill {current.id} '{current.name}' is)"
        self._stops.append((skill_id, detail))
        return True, ""

    def stream_target(self, skill_id: int) -> Skill:
        """The skill a stream message for ``skill_id`` goes to: the running one, or one submitted
        but not started yet (so a client may stream right after its skill was accepted)."""
        pending = self._pending  # a snapshot (the tuple is never changed in place), read before current
        current = self.current
        if skill_id == current.id:
            return current
        for skill in reversed(pending):
            if skill.id == skill_id:
                return skill
        return current

    # ------------------------------------------------------------------ the tick
    def start(self, state: RobotState) -> None:
        """Before the first tick: hold where the arm is, with the torque it holds (zero)."""
        self.model.update(state.q, state.dq, 0)
        self.ctx.state = state
        self.current = self._idle_hold(None, None)
        self._start_skill(self.current, state)
        self.safety.reset_torque(np.zeros(self.desc.dof))
        self.started = True

    def reset(self, state: RobotState) -> None:
        """The simulator was reset (the arm teleported): end the skill, hold the new posture."""
        self.model.update(state.q, state.dq, self.seq)
        self.ctx.state = state
        skill = self.current
        if skill.id != IDLE_ID:
            self._finish(skill, common_pb2.SKILL_STOPPED, common_pb2.TERMINATION_STOP_REQUESTED,
                         "the simulation was reset", state)
        with self._pending_lock:  # a loop command between ticks, not the tick: it may wait
            self._pending = ()
        self.current = self._idle_hold(None, None)
        self._start_skill(self.current, state)
        self.safety.reset_torque(np.zeros(self.desc.dof))

    def tick(self, state: RobotState) -> np.ndarray:
        """Compute this tick's command [Nm] (gravity excluded), shape (7,). Never raises."""
        t_start = time.perf_counter_ns()
        ctx = self.ctx
        ctx.state = state
        self.model.update(state.q, state.dq, self.seq)
        ctx.seq = self.seq
        if state.error:
            self._end(Ending(common_pb2.TERMINATION_ROBOT_ERROR, state.error), state)
        self._take_pending(state)
        self._take_stops()
        self._take_stream(state)
        ending = self._step(self.current, state)
        if ending is not None:
            self._end(ending, state)
            if self._step(self.current, state) is not None:  # the hold failed too: command nothing
                self.cmd.tau[:] = 0.0
        tau = self.cmd.tau
        ctrl = self.current.controller
        rec = self.record
        rec.model_ns = ctrl.model_ns if ctrl.caps.model_timing else 0
        self.safety.filter_torque(tau, state.q, state.dq)
        self.tau[:] = tau
        rec.compute_ns = time.perf_counter_ns() - t_start
        skill = self.current
        inbox = self.inbox
        rec.seq = self.seq
        rec.skill_id = skill.id
        rec.skill_state = common_pb2.SKILL_IDLE if skill.id == IDLE_ID else skill.state
        rec.stream_refused, rec.stream_superseded = inbox.refused, inbox.superseded
        rec.stream_stale, rec.stream_jump, rec.stream_lead = inbox.stale, inbox.jump, inbox.lead
        self.telemetry.record(rec, state, self.model, self.desired, self.imp, self.cmd, self.tau, self.safety.counts)
        self.seq += 1
        return self.tau

    def _step(self, skill: Skill, state: RobotState) -> Ending | None:
        """Run the skill's three parts and the impedance safety; None, or why it must end now."""
        ctx, des, imp, cmd = self.ctx, self.desired, self.imp, self.cmd
        ctx.t = self._since(state.time, skill.t0)
        try:
            skill.generator.step(ctx, des)
            ctrl = skill.controller
            imp.model_fault = False
            ctrl.impedance(ctx, des, imp)
            if imp.model_fault:
                self.safety.count("model_output")
            cartesian = ctrl.caps.cartesian
            if cartesian:
                self.safety.limit_stiffness(imp)
            ctrl.damping(ctx, imp)
            if cartesian:
                self.safety.limit_damping(imp)
            cmd.pose_error_clipped = False
            ctrl.torque(ctx, des, imp, cmd)
            if cmd.pose_error_clipped:
                self.safety.count("pose_error")
        except Exception as exc:  # a part's bug must not stop the loop
            log.exception("skill %d '%s' raised; holding", skill.id, skill.name)
            return Ending(common_pb2.TERMINATION_NON_FINITE, f"controller error: {type(exc).__name__}: {exc}")
        if np.count_nonzero(np.isfinite(cmd.tau)) != cmd.tau.size:  # = not all finite (a C call, no wrapper)
            self.safety.count("non_finite")
            return Ending(common_pb2.TERMINATION_NON_FINITE, "the controller commanded a non-finite torque; holding")
        if skill.id == IDLE_ID:
            return None
        try:
            return skill.termination.check(ctx, des, cmd)
        except Exception as exc:
            log.exception("termination of skill %d raised", skill.id)
            return Ending(common_pb2.TERMINATION_NON_FINITE, f"termination error: {type(exc).__name__}: {exc}")

    # ------------------------------------------------------------------ skill life
    def _take_pending(self, state: RobotState) -> None:
        if not self._pending or not self._pending_lock.acquire(blocking=False):
            return  # nothing new, or a network thread is appending right now: the next tick takes it
        pending, self._pending = self._pending, ()
        self._pending_lock.release()
        newest = pending[-1]
        for skill, after in zip(pending, pending[1:]):  # replaced before it ever ran
            self._finish(skill, common_pb2.SKILL_PREEMPTED, common_pb2.TERMINATION_PREEMPTED,
                         f"replaced by skill {after.id} before it started", state)
        old = self.current
        if old.id != IDLE_ID:
            self._finish(old, common_pb2.SKILL_PREEMPTED, common_pb2.TERMINATION_PREEMPTED,
                         f"replaced by skill {newest.id} '{newest.name}'", state)
        self._start_skill(newest, state)
        self.current = newest
        self._status(newest, common_pb2.SKILL_RUNNING, common_pb2.TERMINATION_REASON_UNSPECIFIED, "started", state)

    def _take_stops(self) -> None:
        while self._stops:
            skill_id, detail = self._stops.popleft()
            if skill_id in (0, self.current.id) and self.current.id != IDLE_ID:
                self._end(Ending(common_pb2.TERMINATION_STOP_REQUESTED, detail), self.ctx.state)

    def _take_stream(self, state: RobotState) -> None:
        sample = self.inbox.latest
        ctx = self.ctx
        if sample is None or sample.skill_id != self.current.id:
            ctx.stream = None
            ctx.stream_age = np.inf
            return
        if not sample.used:
            sample.used = True
            self.last_stream_time = state.time
            self.record.stream_seq = sample.seq
            self.record.stream_sent_time = sample.sent_time
        ctx.stream = sample
        ctx.stream_age = self._since(state.time, self.last_stream_time)

    def _since(self, now: float, then: float) -> float:
        """Robot time elapsed [s], on the tick grid (robot time is: libfranka's 1 ms cycle, the simulator's
        tick). A difference of two large times differs in its last bits with the absolute time; counting
        ticks makes a skill's time the same whatever ran before it, so lockstep runs repeat exactly."""
        if then == -np.inf:
            return np.inf
        return round((now - then) / self.dt) * self.dt

    def _start_skill(self, skill: Skill, state: RobotState) -> None:
        skill.t0 = state.time
        skill.start_seq = self.seq
        self.ctx.t = 0.0
        self.ctx.stream = None
        self.ctx.stream_age = np.inf
        self.last_stream_time = -np.inf
        skill.generator.start(self.ctx)
        skill.controller.start(self.ctx)
        skill.termination.start(self.ctx, skill.generator)
        self.safety.new_skill(skill.spec.rise_limited, floor=skill.controller.caps.guarded)

    def _end(self, ending: Ending, state: RobotState) -> None:
        """The running skill ends now; the idle hold takes over in this very tick."""
        skill = self.current
        if ending.reason == common_pb2.TERMINATION_STOP_REQUESTED:
            final = common_pb2.SKILL_STOPPED
        elif ending.reason in FAILED_REASONS:
            final = common_pb2.SKILL_FAILED
        else:
            final = common_pb2.SKILL_DONE
        if skill.id != IDLE_ID:
            self._finish(skill, final, ending.reason, ending.detail, state)
        elif final == common_pb2.SKILL_FAILED:
            log.error("idle hold failed: %s", ending.detail)
        hold = self._idle_hold(skill, ending)
        self._start_skill(hold, state)
        self.current = hold

    def _finish(self, skill: Skill, final: common_pb2.SkillState,
                reason: common_pb2.TerminationReason, detail: str, state: RobotState) -> None:
        skill.state = final
        self._status(skill, final, reason, detail, state)

    def _status(self, skill: Skill, final: common_pb2.SkillState,
                reason: common_pb2.TerminationReason, detail: str, state: RobotState) -> None:
        msg = skill_pb2.SkillStatus(skill_id=skill.id, name=skill.name, state=final, reason=reason, detail=detail,
                                    start_seq=skill.start_seq, end_seq=self.seq, time=state.time)
        try:
            self.publish_status(msg)
        except Exception:  # the network must never stop the loop
            log.exception("publishing a status failed")

    def _idle_hold(self, previous: Skill | None, ending: Ending | None) -> Skill:
        """The skill that holds the arm after ``previous`` ended (or at start-up)."""
        des = self.desired
        hold_desired = ending is not None and ending.reason in HOLD_DESIRED_REASONS
        hold_ctrl = None
        if previous is not None and ending is not None and ending.reason not in FAILED_REASONS:
            hold_ctrl = previous.controller.hold(self.imp)  # the finished controller knows how to hold
        if hold_ctrl is None:
            hold_ctrl = JointImpedance(np.array(self.config.joint_stiffness))
            gen = Hold(Space.JOINT)
        elif Space.CARTESIAN in hold_ctrl.spaces:
            gen = Hold(Space.CARTESIAN, position=des.position if hold_desired else None,
                       rotation=des.rotation if hold_desired else None)
        else:
            gen = Hold(Space.JOINT, q=des.q if hold_desired else None)
        spec = SkillSpec("idle", gen, hold_ctrl, Never(), [], frozenset(), False)
        return Skill(IDLE_ID, spec, state=common_pb2.SKILL_IDLE)
