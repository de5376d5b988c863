"""vilc/<robot>/robot: error recovery and the gripper, for any backend.

Recovery runs on the loop thread between ticks (libfranka's Robot is not thread-safe); a gripper
command on a thread of its own (it takes seconds), one at a time. Every query is answered: a
RobotReply when the operation succeeded, else a Refusal naming the field (sent as an error reply).
"""

from __future__ import annotations

import logging
import threading
from vilc.protocol import codec, limits, robot_pb2
from vilc.server import description as description_mod
from vilc.server.backends.base import Backend
from vilc.server.config import ServerConfig
from vilc.server.errors import Refusal
from vilc.server.handlers import Reply
from vilc.server.lease import Lease
from vilc.server.loop import Loop
from vilc.server.skills import validate as v
from vilc.server.skills.engine import Engine

log = logging.getLogger("vilc.server")

def check_gripper(which: str, req: robot_pb2.RobotRequest, desc: description_mod.RobotDescription) -> None:
    """Every gripper number finite and within the hand's range (a NaN speed once broke the simulator)."""
    if which not in ("gripper_move", "gripper_grasp"):
        return
    m = getattr(req, which)
    max_w = desc.gripper_max_width
    v.in_range(f"{which}.width", m.width, 0.0, max_w, " m", name="width")
    v.in_range(f"{which}.speed", m.speed, 0.0, limits.MAX_GRIPPER_SPEED, " m/s", open_lower=True, name="speed")
    if m.speed < limits.MIN_GRIPPER_SPEED:  # so slow the move would outlast the gripper's timeout
        raise Refusal(f"{which}.speed", f"speed {m.speed:g} m/s is below the slowest the hand is driven at, "
                                        f"{limits.MIN_GRIPPER_SPEED:g} m/s")
    if which == "gripper_grasp":
        v.in_range(f"{which}.force", m.force, 0.0, limits.MAX_GRIPPER_FORCE, " N", open_lower=True, name="force")
        for eps in ("epsilon_inner", "epsilon_outer"):
            v.in_range(f"{which}.{eps}", getattr(m, eps), 0.0, max_w, " m", name=eps)


class RobotOps:
    """The handler of vilc/<robot>/robot."""

    def __init__(self, backend: Backend, engine: Engine, loop: Loop, lease: Lease, config: ServerConfig,
                 desc: description_mod.RobotDescription) -> None:
        self.backend = backend
        self.engine = engine
        self.loop = loop
        self.lease = lease
        self.config = config
        self.desc = desc
        self._gripper_busy = threading.Lock()
        self._gripper_op = ""

    def handle(self, payload: bytes, reply: Reply, client: str | None = None) -> None:
        """vilc/<robot>/robot: error recovery runs on the loop thread between ticks (libfranka's Robot is
        not thread-safe), gripper commands on a thread of their own (they take seconds)."""
        def done(width: float = 0.0) -> None:
            reply(codec.encode(robot_pb2.RobotReply(gripper_width=width)))

        def refuse(field: str, reason: str) -> None:
            reply(Refusal(field, reason))

        try:
            self.lease.check(client, "robot request")
            req = codec.decode(robot_pb2.RobotRequest, payload, what="robot query")
        except Refusal as r:
            return reply(r)
        except codec.CodecError as exc:
            return refuse("payload", str(exc))
        which = req.WhichOneof("op")
        if which is None:
            return refuse("op", "is not set; set one of recover, gripper_homing, gripper_move, gripper_grasp")
        backend = self.backend
        if which == "recover":
            def do_recover() -> None:
                try:
                    recover()
                except Exception as exc:  # every query is answered
                    log.exception("recover")
                    refuse("recover", f"failed on the server: {type(exc).__name__}: {exc}")

            def recover() -> None:
                faulted = bool(backend.fault)
                reason = backend.recover()
                if faulted and not reason:
                    self.engine.reset(backend.state)  # hold where the arm is now, not where it was
                refuse("recover", reason) if reason else done()

            if self.loop.pending_commands >= limits.MAX_LOOP_COMMANDS:
                return refuse("recover", f"{limits.MAX_LOOP_COMMANDS} operations are queued for the loop; "
                                                "ask again when one has come back")
            return self.loop.call_soon(do_recover)
        try:
            check_gripper(which, req, self.desc)
        except Refusal as r:
            return reply(r)
        gripper = backend.gripper
        if gripper is None:
            return refuse(which, f"this server has no gripper (the {self.config.backend} backend "
                                        "found none); check that the Franka Hand is connected and configured in Desk")
        m = getattr(req, which)
        # One gripper command at a time, as the Franka Hand takes them: a flood of commands would
        # otherwise queue threads without bound and answer after the clients gave up.
        if not self._gripper_busy.acquire(blocking=False):
            return refuse(which, f"the gripper is busy with {self._gripper_op}; send the next command "
                                        "when it has ended (gripper calls block until then)")
        self._gripper_op = which

        def run() -> None:
            try:
                if which == "gripper_homing":
                    r = gripper.homing()
                elif which == "gripper_move":
                    r = gripper.move(m.width, m.speed)
                else:
                    r = gripper.grasp(m.width, m.speed, m.force, m.epsilon_inner, m.epsilon_outer)
            except Exception as exc:  # every query is answered
                log.exception("gripper %s", which)
                return refuse(which, f"the gripper operation failed on the server: {type(exc).__name__}: {exc}")
            finally:
                self._gripper_busy.release()
            done(r.width) if r.ok else refuse(which, r.reason)

        threading.Thread(target=run, name="vilc-gripper-op", daemon=True).start()
