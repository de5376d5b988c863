"""vilc/<robot>/sim/<op>: the simulator operations, dispatched from the ``SimRequest`` oneof through a
table (one method per operation).

Each method runs on a network thread: it validates (raising Refusal with the field under its
message) and hands the work to the loop thread, where the :class:`SimulatorBackend` is touched only
between ticks. Every query is answered, with the state, a pose, a picture or a Refusal (which the
transport sends as an error reply).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Any

from vilc.protocol import codec, common_pb2, geometry, limits, sim_pb2
from vilc.server.backends.base import Backend, SimulatorBackend
from vilc.server.config import ServerConfig
from vilc.server.description import RobotDescription
from vilc.server.errors import Refusal
from vilc.server.handlers import Reply
from vilc.server.lease import Lease
from vilc.server.loop import Loop
from vilc.server.skills import validate as v
from vilc.server.skills.engine import Engine
from vilc.server.telemetry import Telemetry

log = logging.getLogger("vilc.server")

def refuse_if_full(queued: int, limit: int, what: str) -> None:
    """Refuse a request when ``queued`` of its kind wait already (a flood must not grow the queue)."""
    if queued >= limit:
        raise Refusal("op", f"{queued} {what} are queued (the limit is {limit}); ask again when one has come back")


def guarded(fn: Callable[[], Any], what: str) -> Callable[[], None]:
    """``fn`` with its exceptions logged, for code that runs on the loop thread."""
    def run() -> None:
        try:
            fn()
        except Exception:
            log.exception("%s failed", what)

    return run


class SimOps:
    """The handlers of vilc/<robot>/sim/**, for a server whose backend may or may not simulate."""

    def __init__(self, backend: Backend, engine: Engine, loop: Loop, telemetry: Telemetry, lease: Lease,
                 config: ServerConfig, desc: RobotDescription) -> None:
        self.backend = backend
        self.engine = engine
        self.loop = loop
        self.telemetry = telemetry
        self.lease = lease
        self.config = config
        self.desc = desc
        self._render_slots = threading.BoundedSemaphore(limits.MAX_PENDING_RENDERS)
        self.table: dict[str, Callable[[Any, Reply], None]] = {
            "step": self.step, "release": self.release, "reset": self.reset, "apply_wrench": self.apply_wrench,
            "clear_wrench": self.clear_wrench, "body_pose": self.body_pose, "set_body_pose": self.set_body_pose,
            "render": self.render}

    @property
    def sim(self) -> SimulatorBackend:
        """The backend as a :class:`SimulatorBackend` (the only kind that gets here)."""
        assert isinstance(self.backend, SimulatorBackend)  # handle() refuses sim/** on any other backend
        return self.backend

    def handle(self, op: str, payload: bytes, reply: Reply, client: str | None = None) -> None:
        """Answer one ``sim/<op>`` query (a network thread)."""
        try:
            if op != "body_pose":  # a read (where the objects are): open to viewers, as state is
                self.lease.check(client, f"sim/{op} request")
        except Refusal as r:
            return reply(r)
        if not self.backend.simulated:
            return reply(Refusal("op", f"the server runs the {self.config.backend} backend, not a simulator; "
                                        "vilc/<robot>/sim/** works only with --backend mujoco"))
        try:
            req = codec.decode(sim_pb2.SimRequest, payload, what=f"sim/{op} query")
        except codec.CodecError as exc:
            return reply(Refusal("payload", str(exc)))
        which = req.WhichOneof("op")
        if which is None:
            return reply(Refusal("op", "is not set"))
        if which != op:
            return reply(Refusal("op", f"the message is a {which} request but was sent to sim/{op}"))
        try:
            self.table[which](getattr(req, which), reply)
        except Refusal as r:
            reply(Refusal(f"{which}.{r.field}" if not r.field.startswith(which) else r.field, r.reason))

    # ------------------------------------------------------------------ helpers
    def state_reply(self) -> bytes:
        """A SimReply with the newest state."""
        return codec.sim_state_reply(self.telemetry.record_bytes(self.telemetry.latest))

    def _answering(self, fn: Callable[[], None], op: str, reply: Reply) -> Callable[[], None]:
        """``fn`` with whatever it raises turned into a refusing reply: every query is answered."""
        def run() -> None:
            try:
                fn()
            except Refusal as r:
                reply(r)
            except Exception as exc:
                log.exception("sim/%s", op)
                reply(Refusal(op, f"failed on the server: {type(exc).__name__}: {exc}"))

        return run

    def _on_loop(self, fn: Callable[[], None], op: str, reply: Reply) -> None:
        """Run ``fn`` on the loop thread between ticks, answering whatever it raises."""
        refuse_if_full(self.loop.pending_commands, limits.MAX_LOOP_COMMANDS, "simulator operations")
        self.loop.call_soon(self._answering(fn, op, reply))

    @staticmethod
    def _ok(reply: Reply) -> None:
        reply(codec.encode(sim_pb2.SimReply()))

    # ------------------------------------------------------------------ the operations
    def step(self, m: sim_pb2.Step, reply: Reply) -> None:
        """sim/step: set the optional wrench, run ``m.ticks`` ticks once the named stream messages have
        arrived, then reply with the state (lockstep clock only)."""
        if self.config.clock != "lockstep":
            raise Refusal("ticks", f"stepping needs the lockstep clock; this server runs {self.config.clock}")
        if not 1 <= m.ticks <= limits.MAX_STEP_TICKS:
            raise Refusal("ticks", f"{m.ticks} is outside [1, {limits.MAX_STEP_TICKS}]")
        if len(m.sync) > limits.MAX_STEP_SYNC:
            raise Refusal("sync", f"names {len(m.sync)} stream messages; the limit is {limits.MAX_STEP_SYNC}")
        refuse_if_full(self.loop.gate.pending, limits.MAX_PENDING_STEPS, "steps")
        sync = [(s.sender, s.seq) for s in m.sync]
        before = None
        if m.HasField("apply_wrench"):
            w = v.wrench("apply_wrench.wrench", m.apply_wrench.wrench)
            frame = v.name("apply_wrench.frame", m.apply_wrench.frame) or "ee"
            self.sim.body_id(frame, "apply_wrench.frame")
            duration = v.duration("apply_wrench.duration", m.apply_wrench.duration)
            sim = self.sim
            before = lambda: sim.apply_wrench(w, frame, duration)  # noqa: E731
        # both run on the loop thread inside the clock's gate: whatever they raise stays here
        self.loop.gate.request(m.ticks, sync, guarded(lambda: reply(self.state_reply()), "sim/step reply"),
                               guarded(before, "sim/step wrench") if before is not None else None)

    def release(self, m: sim_pb2.Release, reply: Reply) -> None:
        """sim/release: stop holding the lockstep clock."""
        self.loop.gate.release()
        self._ok(reply)

    def reset(self, m: sim_pb2.SimReset, reply: Reply) -> None:
        """sim/reset: teleport to ``q`` [rad] (7,) (none: home) between ticks; reply with the first state after."""
        q = v.joints("q", m.q, self.desc) if len(m.q) else None

        def do_reset() -> None:
            self.sim.reset(q, keep_objects=m.keep_objects, seed=m.seed)
            self.engine.reset(self.sim.state)
            self.loop.after_next_tick(lambda: reply(self.state_reply()))  # the first state after it

        self._on_loop(do_reset, "reset", reply)

    def apply_wrench(self, m: sim_pb2.ApplyWrench, reply: Reply) -> None:
        """sim/apply_wrench: push body ``frame`` with (f, m) [N, Nm] (6,) for ``duration`` [s] (0: until cleared)."""
        w = v.wrench("wrench", m.wrench)
        duration = v.duration("duration", m.duration)
        frame = v.name("frame", m.frame) or "ee"
        self.sim.body_id(frame, "frame")  # refuse an unknown body now
        def push() -> None:
            self.sim.apply_wrench(w, frame, duration)
            self._ok(reply)

        self._on_loop(push, "apply_wrench", reply)

    def clear_wrench(self, m: sim_pb2.ClearWrench, reply: Reply) -> None:
        """sim/clear_wrench: end the applied wrench."""
        def clear() -> None:
            self.sim.clear_wrench()
            self._ok(reply)

        self._on_loop(clear, "clear_wrench", reply)

    def body_pose(self, m: sim_pb2.BodyPose, reply: Reply) -> None:
        """sim/body_pose: the pose of body ``m.body`` (position [m] (3,), quaternion w-x-y-z), base frame."""
        self.sim.body_id(v.name("body", m.body), "body")

        def do_pose() -> None:
            p, quat = self.sim.body_pose(m.body)
            reply(codec.encode(sim_pb2.SimReply(pose=common_pb2.Pose(position=p, quaternion=quat))))

        self._on_loop(do_pose, "body_pose", reply)

    def set_body_pose(self, m: sim_pb2.SetBodyPose, reply: Reply) -> None:
        """sim/set_body_pose: place a free body at ``m.pose``, at rest."""
        v.name("body", m.body)
        p, R = v.pose("pose", m.pose)
        quat = geometry.matrix_to_quat(R)
        def place() -> None:
            self.sim.set_body_pose(m.body, p, quat)
            self._ok(reply)

        self._on_loop(place, "set_body_pose", reply)

    def render(self, m: sim_pb2.Render, reply: Reply) -> None:
        """sim/render: a PNG of ``width`` x ``height`` pixels (default 960 x 720) from ``camera``, drawn in
        the render worker from a snapshot taken between ticks."""
        width = int(m.width or 960)
        height = int(m.height or 720)
        lo, hi = limits.MIN_RENDER_PIXELS, limits.MAX_RENDER_PIXELS
        if not (lo <= width <= hi and lo <= height <= hi):
            raise Refusal("width", f"{width}x{height} is outside {lo}..{hi} pixels")
        camera = v.name("camera", m.camera)
        if not self._render_slots.acquire(blocking=False):
            raise Refusal("render", f"{limits.MAX_PENDING_RENDERS} pictures are being drawn (the limit); "
                                    "ask again when one has come back")
        taken: list[tuple[Any, ...]] = []
        ready = threading.Event()

        def snapshot() -> None:  # on the loop thread, between ticks: a copy of three small arrays
            taken.append(self.sim.snapshot_for_render())
            ready.set()

        def draw() -> None:
            if not ready.wait(5.0):
                raise Refusal("render", "the loop took no snapshot within 5 s; is the server stopping?")
            png = self.sim.render(width, height, camera, taken[0])
            reply(codec.encode(sim_pb2.SimReply(png=png)))

        def render() -> None:  # this thread only waits; the drawing runs in the render worker process
            try:
                self._answering(draw, "render", reply)()
            finally:
                self._render_slots.release()

        try:
            self._on_loop(snapshot, "render", reply)
        except Refusal:
            self._render_slots.release()
            raise
        threading.Thread(target=render, name="vilc-render", daemon=True).start()
