"""The state message of each tick, and the ring buffer that answers history queries.

Each tick's State is encoded in place (:class:`~vilc.protocol.codec.StateEncoder`, fixed layout)
and copied into a preallocated ring of ``history_s / tick_s`` records — no allocation in the
tick. The transport's publisher thread sends records from the ring; history queries copy a range
of it. A record is complete before :attr:`Telemetry.latest` points at it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from collections.abc import Iterator
from typing import Any

import numpy as np

from vilc.protocol.codec import LAYOUT, StateEncoder, record_seqs, state_seq
from vilc.server import kernels
from vilc.server.backends.base import RobotState
from vilc.server.model import RobotModel
from vilc.server.safety import COUNTERS as SAFETY_COUNTERS
from vilc.server.skills.base import Command, Desired, Impedance, Space

U32 = (1 << 32) - 1  # masks of the State's fixed32 / fixed64 fields
U64 = (1 << 64) - 1


@dataclass
class TickRecord:
    """The tick's own numbers, in one preallocated record: the loop writes its timings, the engine
    the skill's and the stream's, the publisher its own time; :meth:`Telemetry.record` encodes it.
    Integers wrap at their field's width when encoded (counters roll over; nothing raises)."""

    seq: int = 0  # the tick's number
    skill_id: int = 0
    skill_state: int = 0  # common_pb2.SkillState
    compute_ns: int = 0  # [ns] the engine's tick (model, skill, safety)
    period_ns: int = 0  # [ns] between the starts of the last two cycles (the loop)
    backend_ns: int = 0  # [ns] the backend's read (the loop)
    deadline_misses: int = 0  # ticks that ended after their slot's deadline (the loop), cumulative
    publish_ns: int = 0  # [ns] publishing the previous record (the daemon's notify)
    model_ns: int = 0  # [ns] the controller's model this tick (with caps.model_timing)
    stream_seq: int = 0  # seq of the newest stream message used
    stream_sent_time: float = 0.0  # [s] its sender's wall time
    stream_refused: int = 0  # stream messages refused, cumulative
    stream_superseded: int = 0  # stream messages replaced before a tick used them, cumulative
    stream_stale: int = 0  # the target gate's counts, cumulative
    stream_jump: int = 0
    stream_lead: int = 0


class Telemetry:
    def __init__(self, history_s: float, tick_s: float) -> None:
        self.capacity = max(1, int(round(history_s / tick_s)))
        self.ring = np.zeros((self.capacity, LAYOUT.size), dtype=np.uint8)
        # Touch every page now, not in the tick. The zeros are mapped lazily, and numpy asks Linux for
        # transparent huge pages on an array this large (madvise): the tick that first wrote each 2 MB
        # of the ring took the page fault, with its zeroing and compaction — a 3-10 ms stall every 1.2 s
        # (2 MB of 1750-byte records) through the server's first 30 s (measured, realtime clock).
        self.ring.fill(0)
        self.latest = -1  # seq of the newest complete record
        e: Any = StateEncoder()  # its field views are attributes named by the layout's slots
        self.enc = e
        self._O_T_EE = e.O_T_EE.reshape(4, 4).T  # column-major views: [i, j] ↔ slot 4 j + i
        self._O_T_EE_d = e.O_T_EE_d.reshape(4, 4).T
        self._K = e.K.reshape(6, 6)
        self._D = e.D.reshape(6, 6)
        self._O_T_EE_d[3, :] = (0.0, 0.0, 0.0, 1.0)
        self._safety = [e.views[f"safety.{n}"] for n in SAFETY_COUNTERS]
        self._gate = [e.views[f"safety.{n}"] for n in ("stream_stale", "stream_jump", "stream_lead")]
        self._gate_last = (0, 0, 0)
        self._fast = kernels.compiled()
        if self._fast:  # the float fields in one kernel call (vilc.server.kernels.telemetry)
            from vilc.server.kernels import telemetry as ktel

            self._record = ktel.record
            self._offsets = np.array([LAYOUT.slots[f].offset for f in ktel.FIELDS], dtype=np.int64)
            self._scratch = np.zeros(1)
            self._safety_offsets = np.array([LAYOUT.slots[f"safety.{n}"].offset for n in SAFETY_COUNTERS],
                                            dtype=np.int64)
            for name, width in ktel.INTEGERS:
                assert np.dtype(LAYOUT.slots[name].dtype).itemsize == width, name
            self._int_offsets = np.array([LAYOUT.slots[n].offset for n, _ in ktel.INTEGERS], dtype=np.int64)

    def record(self, tick: TickRecord, state: RobotState, model: RobotModel, desired: Desired, imp: Impedance,
               cmd: Command, tau: np.ndarray, safety_counts: np.ndarray) -> None:
        """Encode tick ``tick.seq``'s State into the ring: the tick's numbers, the measured ``state``, the
        model's twist and Λ, the desired targets, the bounded impedance, the command ``tau`` [Nm] (7,) and
        the safety layer's counts (10,). Never raises on an integer: each is written modulo its field's
        width (counters wrap; a client's sequence number fills its 64 bits)."""
        e: Any = self.enc  # a view per layout slot: e.q, e.K, ... (set from the layout, unknown to mypy)
        seq = tick.seq
        if self._fast:
            self._record(e.u8, self._offsets, state.time, time.time(), state.q, state.dq, state.tau_J, state.tau_ext_hat,
                         state.O_T_EE, state.O_F_ext_hat_K, model.twist, model.Lambda, model.dynamics_ready, tau,
                         cmd.wrench, cmd.coriolis_wrench, desired.space == Space.CARTESIAN, desired.rotation,
                         desired.position, desired.q, imp.K, imp.D, imp.K_q, imp.D_q, tick.stream_sent_time,
                         state.gripper_width, safety_counts, self._safety_offsets, self._scratch, self._int_offsets,
                         seq, tick.skill_id & U32, tick.skill_state, tick.compute_ns, tick.period_ns, tick.backend_ns,
                         np.uint64(tick.deadline_misses & U64), np.uint64(tick.stream_seq & U64),
                         tick.stream_refused & U32, tick.stream_superseded & U32, tick.stream_stale & U32,
                         tick.stream_jump & U32, tick.stream_lead & U32, tick.publish_ns, tick.model_ns, self.ring,
                         seq % self.capacity)
            self.latest = seq
            return
        e.seq[0] = seq
        e.time[0] = state.time
        e.wall_time[0] = time.time()
        e.q[:] = state.q
        e.dq[:] = state.dq
        e.tau_J[:] = state.tau_J
        e.tau_ext_hat[:] = state.tau_ext_hat
        self._O_T_EE[:] = state.O_T_EE
        e.O_F_ext_hat_K[:] = state.O_F_ext_hat_K
        e.O_dP_EE[:] = model.twist
        if model.dynamics_ready:
            e.Lambda_diag[:] = model.Lambda.diagonal()
        else:
            e.Lambda_diag[:] = 0.0
        e.tau_c[:] = tau
        e.O_F_c[:] = cmd.wrench
        e.O_F_coriolis[:] = cmd.coriolis_wrench
        if desired.space == Space.CARTESIAN:
            self._O_T_EE_d[:3, :3] = desired.rotation
            self._O_T_EE_d[:3, 3] = desired.position
            e.q_d[:] = np.nan
        else:
            self._O_T_EE_d[:3, :] = np.nan
            e.q_d[:] = desired.q
        self._K[:] = imp.K
        self._D[:] = imp.D
        e.K_q[:] = imp.K_q
        e.D_q[:] = imp.D_q
        e.skill_id[0] = tick.skill_id & U32
        e.skill_state[0] = tick.skill_state
        e.compute_ns[0] = min(tick.compute_ns, 0xFFFFFFFF)
        e.period_ns[0] = min(tick.period_ns, 0xFFFFFFFF)
        e.backend_ns[0] = min(tick.backend_ns, 0xFFFFFFFF)
        e.deadline_misses[0] = tick.deadline_misses & U64
        e.stream_seq[0] = tick.stream_seq & U64
        e.stream_sent_time[0] = tick.stream_sent_time
        for view, n in zip(self._safety, safety_counts):
            view[0] = n  # numpy uint64 → uint32 wraps by itself (a Python int would raise)
        stream_gate = (tick.stream_stale, tick.stream_jump, tick.stream_lead)
        if stream_gate != self._gate_last:  # they rarely change, and the buffer keeps what was written
            self._gate_last = stream_gate
            for view, n in zip(self._gate, stream_gate):
                view[0] = n & U32
        e.safety_stream_refused[0] = tick.stream_refused & U32
        e.safety_stream_superseded[0] = tick.stream_superseded & U32
        e.gripper_width[0] = state.gripper_width
        e.publish_ns[0] = min(tick.publish_ns, 0xFFFFFFFF)
        e.model_ns[0] = min(tick.model_ns, 0xFFFFFFFF)
        self.ring[seq % self.capacity] = e.u8
        self.latest = seq

    def record_bytes(self, seq: int) -> bytes | None:
        """The encoded State of tick ``seq`` if the ring still holds it."""
        if seq < 0 or seq > self.latest or seq <= self.latest - self.capacity:
            return None
        rec = self.ring[seq % self.capacity].tobytes()
        return rec if state_seq(rec) == seq else None

    def history_range(self, seconds: float = 0.0, since_seq: int = 0, until_seq: int = 0,
                      tick_s: float = 0.001) -> tuple[int, int]:
        """The seqs [start, end] a history request covers (end < start: none)."""
        latest = self.latest
        if latest < 0:
            return 0, -1
        # keep one record of slack: the loop may be writing the slot after `latest`
        oldest = max(0, latest - self.capacity + 2)
        start = oldest
        if since_seq > 0:
            start = max(start, since_seq)
        elif seconds > 0 and seconds / tick_s < self.capacity:  # longer (even 1e308 s): all that is kept
            start = max(start, latest - int(round(seconds / tick_s)) + 1)
        end = latest if until_seq <= 0 else min(latest, until_seq)
        return start, end

    def history(self, seconds: float = 0.0, since_seq: int = 0, until_seq: int = 0, tick_s: float = 0.001) -> np.ndarray:
        """Records, oldest first, as an (N, size) uint8 copy; only complete, consistent ones."""
        start, end = self.history_range(seconds, since_seq, until_seq, tick_s)
        return self.copy_range(start, end)

    def copy_range(self, start: int, end: int) -> np.ndarray:
        """Records ``start``..``end`` (inclusive) still in the ring and not overwritten while copying."""
        if end < start:
            return np.zeros((0, LAYOUT.size), dtype=np.uint8)
        idx = np.arange(start, end + 1) % self.capacity
        out = self.ring[idx]
        # a slot the loop overwrote while we copied carries a newer seq: drop it (only the oldest can be)
        ok = record_seqs(out) == np.arange(start, end + 1, dtype=np.uint64)
        return out if ok.all() else out[ok]

    def history_chunks(self, seconds: float = 0.0, since_seq: int = 0, until_seq: int = 0, tick_s: float = 0.001,
                       chunk: int = 256) -> Iterator[np.ndarray]:
        """The same records in chunks of ``chunk`` (an iterator): each copy is short, so the network
        thread that builds a large reply never holds the GIL long enough to delay a tick."""
        start, end = self.history_range(seconds, since_seq, until_seq, tick_s)
        for a in range(start, end + 1, chunk):
            yield self.copy_range(a, min(end, a + chunk - 1))
