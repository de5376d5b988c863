"""The 1 kHz run loop and its clocks.

``realtime``: each tick starts on a 1 ms grid of the monotonic clock (:mod:`vilc.server.clock`:
its sleep, spin and catch-up). The only mode on a real robot, whose ``read`` blocks on its own cycle
(the backend then paces itself, and the robot's own clock runs on).

``lockstep`` (simulation): simulated time advances as fast as the machine allows while a skill
runs or a simulated wrench acts; while the arm only idles it is paced like realtime (no CPU is
burnt on nothing, the state stream stays at 1 kHz). A client *holds* the clock with step requests
(``vilc/<robot>/sim/step``): each advances exactly N ticks after the stream messages it names have
arrived, then the loop waits — so a client in step with the simulator gets the same result every
run. A holder silent for ``step_lease_s`` is let go. Of a step's states only the first and the last
are published (the reply carries the last); the others are in the history, where a recorder fetches
them: a simulator stepped at 10x real time would otherwise send 10 000 states a second.
"""

from __future__ import annotations

import gc
import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import TYPE_CHECKING

from vilc.server.backends.base import Backend, RobotState
from vilc.server.clock import RealtimeClock, raise_priority, reduce_timer_slack
from vilc.server.skills.engine import IDLE_ID, Engine

if TYPE_CHECKING:
    import numpy as np

log = logging.getLogger("vilc.server.loop")

#: a free-running lockstep clock's shortest interval between two published states [ns] (1 kHz of wall time)
FREE_RUN_PUBLISH_NS = 1_000_000
#: how long a step request waits for the stream messages it names [s]
STEP_SYNC_TIMEOUT_S = 1.0


class StepGate:
    """Lets a client advance the simulation N ticks at a time (lockstep clock only)."""

    def __init__(self, lease_s: float, seen: Callable[[int, int], bool]) -> None:
        self.lease_s = lease_s
        self.seen = seen
        self.holding = False
        self.budget = 0
        self.step_ticks = 0  # ticks of the step now running
        self._requests: deque[tuple[int, list[tuple[int, int]], Callable[[], None], Callable[[], None] | None]] = deque()
        self._pending_reply: Callable[[], None] | None = None
        self._event = threading.Event()
        self._last_request = 0.0
        self.sync_timeouts = 0

    def request(self, ticks: int, sync: list[tuple[int, int]], reply: Callable[[], None],
                before: Callable[[], None] | None = None) -> None:
        """From a network thread: run ``before`` (on the loop thread), ``ticks`` more ticks, then ``reply``."""
        self._requests.append((ticks, sync, reply, before))
        self.holding = True
        self._last_request = time.monotonic()
        self._event.set()

    @property
    def inside_step(self) -> bool:
        """After a tick that was neither the first nor the last of a held step."""
        return 0 < self.budget < self.step_ticks - 1

    @property
    def pending(self) -> int:
        """Step requests queued and not started yet."""
        return len(self._requests)

    def release(self) -> None:
        """Stop holding: the lockstep clock runs freely again."""
        self.holding = False
        self._event.set()

    def wake(self) -> None:
        """Wake the loop waiting at the gate (a new request, a stream message)."""
        self._event.set()

    def before_tick(self, run_commands: Callable[[], None], tick_wanted: Callable[[], bool] = lambda: False) -> bool:
        """Block until a tick may run. Returns False when the gate is not holding (free run).
        ``tick_wanted``: a loop command waits for a tick's state (a reset's reply) — one tick runs for it."""
        while True:
            run_commands()
            if self.budget > 0:
                self.budget -= 1
                return True
            if self.holding and tick_wanted():
                return True
            if self._pending_reply is not None:
                reply, self._pending_reply = self._pending_reply, None
                reply()
                self._last_request = time.monotonic()  # the lease counts the client's silence from its answer
            if self._requests:
                ticks, sync, reply, before = self._requests.popleft()
                self._wait_for(sync, run_commands)
                if before is not None:
                    before()
                self.budget = self.step_ticks = ticks
                self._pending_reply = reply
                continue
            if not self.holding:
                return False
            self._event.wait(0.05)
            self._event.clear()
            if not self._requests and time.monotonic() - self._last_request > self.lease_s:
                log.warning("stepping client silent for %.1f s: lockstep runs freely again", self.lease_s)
                self.holding = False

    def _wait_for(self, sync: list[tuple[int, int]], run_commands: Callable[[], None]) -> None:
        deadline = time.monotonic() + STEP_SYNC_TIMEOUT_S
        for sender, seq in sync:
            while not self.seen(sender, seq):
                if time.monotonic() > deadline:
                    self.sync_timeouts += 1
                    log.warning("step waited %.1f s for stream message %d of sender %x; stepping anyway",
                                STEP_SYNC_TIMEOUT_S, seq, sender)
                    return
                run_commands()
                time.sleep(50e-6)


class Loop:
    """Drives a backend and the engine at the configured clock."""

    def __init__(self, backend: Backend, engine: Engine, clock: str, realtime: RealtimeClock,
                 step_lease_s: float, notify: Callable[[], None], busy: Callable[[], bool] = lambda: False,
                 nice: int = 0, rt_priority: int = 0) -> None:
        """``realtime``: the clock of the realtime mode (:meth:`RealtimeClock.from_config`); ``rt_priority``,
        ``nice``: the loop thread's (:func:`raise_priority`; the lockstep clock, which has no deadline,
        takes the nice only)."""
        self.backend = backend
        self.engine = engine
        # lockstep: nice only (about 12 % more simulated time per wall second against the client's
        # threads, measured), no SCHED_FIFO: without a deadline it would only starve the others
        self.nice = nice
        self.rt_priority = rt_priority if clock == "realtime" else 0
        self.priority = ""  # what raise_priority granted: "fifo", "nice" or ""
        self.clock_mode = clock
        self.clock = realtime
        # lockstep while idle: paced for the state stream, by sleeping (no spin: nothing is waiting on it)
        self.idle_clock = RealtimeClock(realtime.period_ns * 1e-9, 0.0)
        self.gate = StepGate(step_lease_s, engine.inbox.seen)
        self.notify = notify
        self.busy = busy
        self._commands: deque[Callable[[], None]] = deque()
        self._after_tick: deque[Callable[[], None]] = deque()
        self.between_ticks: Callable[[], None] | None = None  # e.g. MuJoCo's window's sync (--viewer)
        self._running = True
        self.free_running = False  # lockstep: the last tick ran as fast as the machine allows (no holder, not idle)
        self._wait_end = 0
        self.state: RobotState | None = None
        # Set between ticks. Network handlers wait for it before running Python (ServerTransport), so
        # that a message arriving mid-tick takes the GIL after the tick, not from it (MuJoCo's step
        # releases the GIL, and any waiting thread would take it there).
        self.slack = threading.Event()
        self.slack.set()

    def raise_helper(self) -> None:
        """On a thread that takes the GIL between ticks (the query pump, the outbox), realtime clock:
        SCHED_FIFO just below the loop's. Preempted by another process while holding the GIL, such a
        thread would hold up the loop thread for a scheduler slice, whatever the loop's own priority."""
        if self.clock_mode == "realtime":
            raise_priority(self.nice, max(0, self.rt_priority - 10))

    # ------------------------------------------------------------------ commands between ticks
    def call_soon(self, fn: Callable[[], None]) -> None:
        """Run ``fn`` on the loop thread before the next tick (sim operations, from network threads)."""
        self._commands.append(fn)
        self.gate.wake()

    @property
    def pending_commands(self) -> int:
        """Commands queued for the loop thread and not run yet."""
        return len(self._commands)

    def after_next_tick(self, fn: Callable[[], None]) -> None:
        """From the loop thread (a command): run ``fn`` once the next tick's state is recorded — a reply
        that must show what the command did. A held lockstep clock runs that one tick for it."""
        self._after_tick.append(fn)

    def _run_after_tick(self) -> None:
        while self._after_tick:
            fn = self._after_tick.popleft()
            try:
                fn()
            except Exception:
                log.exception("after-tick reply failed")

    def _run_commands(self) -> None:
        while self._commands:
            fn = self._commands.popleft()
            try:
                fn()
            except Exception:
                log.exception("loop command failed")

    def stop(self) -> None:
        """End the loop after the current tick (from any thread)."""
        self._running = False
        self.slack.set()
        self.gate.release()

    # ------------------------------------------------------------------ run
    def run(self) -> None:
        """Run ticks on this thread until :meth:`stop`, the backend pacing them (realtime or lockstep)."""
        reduce_timer_slack()
        self.priority, line = raise_priority(self.nice, self.rt_priority)
        log.info(line)
        self.state = self.backend.start()
        self.engine.start(self.state)
        # Everything built so far lives as long as the server: keep the collector from walking it.
        gc.collect()
        gc.freeze()
        try:
            self.backend.control(self._tick, lambda: self._running, self._wait)
        finally:
            self.slack.set()
            self.backend.stop()

    def _wait(self) -> None:
        self.slack.set()
        self.notify()  # publishes the last tick's state: its command is already written
        self._run_after_tick()
        self._run_commands()
        if self.between_ticks is not None:
            self.between_ticks()
        if self.backend.paces_itself:
            pass  # the robot's own cycle paces the loop: the backend's read blocks until it
        elif self.clock_mode == "lockstep":
            self.free_running = False
            if self.gate.before_tick(self._run_commands, lambda: bool(self._after_tick)):
                self.idle_clock.reset()
            elif self.busy() or self.engine.current.id != IDLE_ID:
                self.free_running = True
                # Free run: no yield between ticks. The simulator's mj_step releases the GIL twice per tick,
                # so the network threads get it; a time.sleep(0) here cost 25 us of CPU and a context
                # switch per tick (measured: the lockstep period went from ~150 to ~85-120 us without it).
                self.idle_clock.reset()
            else:
                self.idle_clock.wait()
        else:
            self.clock.wait()
        if not self.backend.paces_itself:  # the tick starts with the backend's read (a physics step)
            self.slack.clear()
        now = time.perf_counter_ns()
        self.engine.record.period_ns = now - self._wait_end if self._wait_end else 0
        self._wait_end = now

    def _tick(self, state: RobotState) -> np.ndarray:
        self.slack.clear()  # a robot that paces the loop: its read was the wait, the tick starts here
        engine = self.engine
        now = time.perf_counter_ns()
        engine.record.backend_ns = now - self._wait_end if self._wait_end else 0
        deadline = self.clock.deadline_ns
        tau = engine.tick(state)
        if deadline and time.perf_counter_ns() > deadline:
            engine.record.deadline_misses += 1
        self.state = state
        return tau
