"""``vilc-server``: command line, configuration, wiring; runs the loop until SIGINT/SIGTERM.

    vilc-server --robot panda --backend mujoco --clock realtime --listen tcp/127.0.0.1:7447

The request handlers below run on Zenoh's threads: they decode and validate (refusing with the
field and the reason) and hand validated work to the engine or, for simulator operations, to the
loop thread. Nothing a client sends can raise into the loop.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
import time

import numpy as np

from vilc.protocol import codec, common_pb2, lease_pb2, limits, skill_pb2, state_pb2, stream_pb2
from vilc.protocol.keys import Keys
from vilc.server import config as config_mod
from vilc.server import kernels
from vilc.server import description as description_mod
from vilc.server.backends.base import SimulatorBackend
from vilc.server.backends.registry import make_backend
from vilc.server.config import ServerConfig
from vilc.server.errors import ConfigError, Refusal
from vilc.server.lease import Holder, Lease
from vilc.server.clock import RealtimeClock
from vilc.server.loop import FREE_RUN_PUBLISH_NS, Loop
from vilc.server.provenance import git_revision, package_version
from vilc.server.robot_ops import RobotOps
from vilc.server.sim_ops import SimOps
from vilc.server.skills import build as build_mod
from vilc.server.skills import validate as v
from vilc.server.skills.engine import Engine
from vilc.server.skills.registry import load_plugins
from vilc.server.streams import NoticeLimiter, StreamGate, notice_key, to_sample
from vilc.server.telemetry import Telemetry
from vilc.server.transport import Handlers, ServerTransport

log = logging.getLogger("vilc.server")

HISTORY_CHUNK = 256  # states per history reply


class Server:
    """Everything of one robot's server, wired; :meth:`run` blocks in the loop."""

    def __init__(self, config: ServerConfig) -> None:
        if config.backend == "mujoco" and config.mujoco.scene == "duplo":
            from vilc.server.backends.duplo import GEOMETRY

            # the hand holds the brick: model and simulator lock/drive the fingers at its width
            config.mujoco.gripper_width = min(config.mujoco.gripper_width, GEOMETRY.grip_width)
        self.config = config
        # the tick's numeric path, chosen before anything of the tick is built; compiled kernels are loaded
        # from numba's cache (or compiled, the first time) here, not in a tick
        kernels.configure(config.kernels)
        if kernels.compiled():
            t0 = time.perf_counter()
            kernels.warm_up(freeze=True)
            log.info("compiled kernels ready in %.2f s (cache %s)", time.perf_counter() - t0,
                     os.environ.get("NUMBA_CACHE_DIR"))
        self.keys = Keys(config.robot)
        self.desc = description_mod.load(config.robot_model)
        self.backend = make_backend(self.desc, config)
        self.model = self.backend.make_model(config.mujoco.gripper_width)  # a real arm: its identified dynamics
        self.telemetry = Telemetry(config.history_s, config.tick_s)
        self.build_ctx = build_mod.BuildContext(self.desc, config)
        self.notices = NoticeLimiter()
        self.stream_gate = StreamGate(config.stream_gate, lambda: (self.model.position.copy(), self.model.rotation.copy()))
        self.transport: ServerTransport | None = None
        self.engine = Engine(self.desc, self.model, config, self.telemetry, self._publish_status)
        backend = self.backend
        busy = (lambda: backend.wrench_active) if isinstance(backend, SimulatorBackend) else (lambda: False)
        self.loop = Loop(self.backend, self.engine, config.clock, RealtimeClock.from_config(config),
                         config.step_lease_s, notify=self._notify, busy=busy, nice=config.loop_nice,
                         rt_priority=config.loop_rt_priority)
        self.lease = Lease(config.robot, self._on_lease_change, config.lease.token_grace_s)
        self.robot_ops = RobotOps(self.backend, self.engine, self.loop, self.lease, config, self.desc)
        self.sim_ops = SimOps(self.backend, self.engine, self.loop, self.telemetry, self.lease, config, self.desc)
        # realtime on a simulator: the loop takes stream messages itself while it spins towards its slot
        # (a robot that paces the loop has no spin: a thread takes them, after each tick)
        streams_on_loop = config.clock == "realtime" and not self.backend.paces_itself
        self.transport = ServerTransport(self.keys, config.listen, self.telemetry, Handlers(
            skill=self.on_skill, stream=self.on_stream, history=self.on_history, info=self.on_info, sim=self.sim_ops.handle,
            lease=self.on_lease, token=self.lease.token, link_gone=self.lease.link_gone, robot=self.robot_ops.handle),
            network=config.network, slack=self.loop.slack if config.clock == "realtime" else None,
            streams_on_loop=streams_on_loop, prioritise=self.loop.raise_helper)
        if streams_on_loop:
            self.loop.clock.idle = self.transport.poll_stream
        self.transport.reply_here = config.clock == "lockstep"
        self.info = common_pb2.ServerInfo(robot=config.robot, backend=config.backend, clock=config.clock,
                                          version=package_version(), git_revision=git_revision(),
                                          config_json=json.dumps(config.to_dict()), tick_s=config.tick_s)

    def _notify(self) -> None:
        if self.transport is not None:
            t0 = time.perf_counter_ns()
            # Inside a held lockstep step only its first and last states go out, and a free-running
            # lockstep clock publishes at most one a millisecond of wall time, as the realtime one: a
            # put and each subscriber's wake-up cost ~45 us of CPU per tick, more than the physics
            # (the rest are in the history, where a recorder fetches them).
            loop = self.loop
            self.transport.publish_states(skip=loop.gate.inside_step,
                                          min_interval_ns=FREE_RUN_PUBLISH_NS if loop.free_running else 0)
            self.engine.record.publish_ns = time.perf_counter_ns() - t0

    def _publish_status(self, status: skill_pb2.SkillStatus) -> None:
        """From the loop thread, inside a tick: encoded and sent by the outbox thread after the tick."""
        if self.transport is not None:
            self.transport.send_status(lambda: codec.encode(skill_pb2.StatusUpdate(skill=status)), wake=False)

    def _on_lease_change(self, event: lease_pb2.LeaseEvent, previous: Holder | None, new: Holder | None) -> None:
        """The lease changed hands (a network thread): report it; a commander that is gone or was taken over
        leaves no skill running behind it (unless lease.on_loss = "finish"): no skill runs without a commander."""
        detail = ""
        if event != lease_pb2.LEASE_ACQUIRED and previous is not None:
            why = {lease_pb2.LEASE_LOST: f"the commander {previous.describe()} is gone",
                   lease_pb2.LEASE_RELEASED: f"the commander {previous.describe()} gave control back",
                   }.get(event, f"{new.describe() if new else 'another client'} took control from {previous.describe()}")
            if self.config.lease.on_loss == "hold":
                self.engine.request_stop(0, f"{why}; holding")
                self.loop.gate.release()  # a held lockstep clock runs on (idling) without its holder
                detail = "the running skill stopped; the arm holds"
            else:
                detail = "the running skill runs to its end (lease.on_loss = finish), then the arm holds"
            log.warning("%s: %s", why, detail)
        if self.transport is not None:
            msg = lease_pb2.LeaseStatus(event=event, detail=detail)
            if previous is not None:
                msg.previous.CopyFrom(previous.to_proto())
            if new is not None:
                msg.holder.CopyFrom(new.to_proto())
            self.transport.send_status(codec.encode(skill_pb2.StatusUpdate(lease=msg)))

    def run(self) -> None:
        """Run the loop until :meth:`stop` (the calling thread becomes the 1 kHz loop), then close."""
        sys.setswitchinterval(self.config.gil_switch_us * 1e-6)
        log.info("vilc-server %s: robot %s (%s, %s backend, %s clock) on %s", package_version(), self.config.robot,
                 self.desc.name, self.config.backend, self.config.clock, self.config.listen)
        try:
            self.loop.run()
        finally:
            self.close()

    def stop(self) -> None:
        """Ask the loop to end after its tick (from any thread)."""
        self.loop.stop()

    def close(self) -> None:
        """Close the transport (the session, its queryables and tokens)."""
        if self.transport is not None:
            self.transport.close()
            self.transport = None

    # ------------------------------------------------------------------ handlers (network threads)
    def on_lease(self, payload: bytes, client: str | None) -> bytes:
        """vilc/<robot>/lease: take or release the commander lease; a LeaseReply with the holder after
        it, or raises Refusal (field ``lease`` when another client holds it, so the client raises
        NotInControl)."""
        try:
            req = codec.decode(lease_pb2.LeaseRequest, payload, what="lease query")
        except codec.CodecError as exc:
            raise Refusal("payload", str(exc)) from None
        which = req.WhichOneof("op")
        if which == "take":
            ok, reason, holder = self.lease.take(client, req.take.force)
            field = "lease"
        elif which == "release":
            ok, reason = self.lease.release(client)
            holder, field = self.lease.holder, "release"
        else:
            raise Refusal("op", "set take or release")
        if not ok:
            raise Refusal(field, reason)
        reply = lease_pb2.LeaseReply()
        if holder is not None:
            reply.holder.CopyFrom(holder.to_proto())
        return codec.encode(reply)

    def on_skill(self, payload: bytes, client: str | None = None) -> bytes:
        """vilc/<robot>/skill: start or stop a skill; a SkillReply with its id, or raises Refusal naming
        the request's field at fault."""
        self.lease.check(client, "skill command")
        try:
            cmd = codec.decode(skill_pb2.SkillCommand, payload, what="skill query")
        except codec.CodecError as exc:
            raise Refusal("payload", str(exc)) from None
        which = cmd.WhichOneof("command")
        if which == "start":
            fault = self.backend.fault
            if fault:  # not under torque control: a skill would command nothing
                raise Refusal("start", f"the robot is not under control: {fault}")
            spec = build_mod.build(cmd.start, self.build_ctx)
            reply: list[bytes] = []

            def before_start(skill_id: int) -> None:  # this thread's work, done before the tick that starts it
                if self.transport is not None:  # for recorders: what was asked, under which id
                    self.transport.send_status(codec.encode(skill_pb2.StatusUpdate(accepted=skill_pb2.SkillAccepted(
                        skill_id=skill_id, request=cmd.start, wall_time=time.time()))), wake=False)
                reply.append(codec.encode(skill_pb2.SkillReply(skill_id=skill_id)))

            self.engine.submit(spec, before_start)
            return reply[0]
        if which == "stop":
            ok, reason = self.engine.request_stop(cmd.stop.skill_id)
            if not ok:
                raise Refusal("stop.skill_id", reason)
            return codec.encode(skill_pb2.SkillReply(skill_id=cmd.stop.skill_id))
        raise Refusal("command", "set start or stop")

    def on_stream(self, payload: bytes, client: str | None = None) -> None:
        """vilc/<robot>/stream: validate one StreamTarget and hand it to the running skill (newest wins);
        a refused one is counted and told on the status key (a StreamNotice, rate-limited per reason)."""
        msg = None
        try:
            self.lease.check(client, "stream message")
        except Refusal as r:  # before decoding: a stranger's flood costs a string compare per message
            self.engine.inbox.refused += 1
            if self.transport is not None and self.notices.allow("lease"):
                notice = skill_pb2.StreamNotice(field=r.field, reason=r.reason,
                                                refused_total=self.engine.inbox.refused & limits.UINT32_MAX)
                self.transport.send_status(codec.encode(skill_pb2.StatusUpdate(stream=notice)))
            return
        try:
            msg = codec.decode(stream_pb2.StreamTarget, payload, what="stream message")
            sample = to_sample(msg, self.engine.stream_target(msg.skill_id), self.desc, self.engine.inbox,
                               self.stream_gate)
        except (Refusal, codec.CodecError) as exc:
            self.engine.inbox.refused += 1
            field, reason = (exc.field, exc.reason) if isinstance(exc, Refusal) else ("payload", str(exc))
            if self.transport is not None and self.notices.allow(notice_key(field, reason)):
                notice = skill_pb2.StreamNotice(skill_id=msg.skill_id if msg else 0, sender=msg.sender if msg else 0,
                                                seq=msg.seq if msg else 0, field=field, reason=reason,
                                                refused_total=self.engine.inbox.refused & limits.UINT32_MAX)
                # wake=False: the outbox sends it after the next tick, not by taking the GIL mid-tick
                self.transport.send_status(codec.encode(skill_pb2.StatusUpdate(stream=notice)), wake=False)
            if msg is not None:  # counted first: a lockstep step waiting for it sees the count in its ticks
                self.engine.inbox.arrived(msg.sender, msg.seq)
            return
        self.engine.inbox.offer(sample)
        # only now "arrived": a lockstep step that waits for this message must find it offered
        self.engine.inbox.arrived(msg.sender, msg.seq)

    def on_history(self, payload: bytes, sender: bytes = b""):
        """StateBatch replies of at most HISTORY_CHUNK states each, oldest first (an iterator); ``sender``
        (the query's, see vilc.server.ratelimit) pays for the states from its share of the budget."""
        try:
            req = codec.decode(state_pb2.HistoryRequest, payload, what="history query")
        except codec.CodecError as exc:
            raise Refusal("payload", str(exc)) from None
        seconds = v.non_negative("seconds", req.seconds)  # beyond what is kept (even 1e308): all of it
        start, end = self.telemetry.history_range(seconds, req.since_seq, req.until_seq, self.config.tick_s)
        if end < start:  # nothing kept in that range: one empty batch, so that the query has its answer
            return iter([codec.state_batch(np.zeros((0, codec.LAYOUT.size), dtype=np.uint8))])
        if self.transport is not None:  # a budget of states per second: a query costs what it asks for
            self.transport.admission.charge("history", end - start + 1, sender)
        chunks = self.telemetry.history_chunks(seconds, req.since_seq, req.until_seq, self.config.tick_s,
                                               HISTORY_CHUNK)
        return (codec.state_batch(records) for records in chunks)

    def on_info(self) -> bytes:
        """vilc/<robot>/info: the encoded ServerInfo (robot, backend, clock, version, configuration)."""
        return codec.encode(codec.copy(self.info))


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    """The command line of ``vilc-server``."""
    p = argparse.ArgumentParser(prog="vilc-server", description="The vilc Control-PC daemon: runs skills at 1 kHz.")
    p.add_argument("--robot", help="robot name in the keys vilc/<robot>/... (default panda)")
    p.add_argument("--robot-model", choices=config_mod.ROBOT_MODELS, help="which arm (default panda)")
    p.add_argument("--backend", help="mujoco (simulated, default), libfranka, or one a --plugin registered")
    p.add_argument("--clock", choices=config_mod.CLOCKS, help="realtime (default) or lockstep (simulation only)")
    p.add_argument("--listen", action="append", default=[],
                   help="Zenoh endpoint to listen on (default tcp/127.0.0.1:7447); repeatable: a loopback tcp/ endpoint "
                        "is the local one, others (tls/ADDR:PORT with --router --tls-dir) are network endpoints")
    p.add_argument("--router", action="store_true",
                   help="the server's session is a Zenoh router that workstations connect to (docs/two_machines.md)")
    p.add_argument("--tls-dir", help="this server's certificate folder (vilc certs DIR --host ...: DIR/server): mutual "
                                     "TLS and role-based access control on the network endpoints")
    p.add_argument("--insecure", action="store_true",
                   help="allow a network endpoint without TLS or access control (logged as a warning)")
    p.add_argument("--link-lease-ms", type=int, help="router mode: Zenoh's link lease [ms] (default 1000)")
    p.add_argument("--robot-ip", help="the robot's address (libfranka backend)")
    p.add_argument("--scene", choices=config_mod.SCENES, help="simulated scene (default table)")
    p.add_argument("--kernels", choices=config_mod.KERNELS,
                   help="the tick's numbers: compiled (numba kernels, default) or reference (the numpy code)")
    p.add_argument("--seed", type=int, help="simulator seed (noise, mismatch)")
    p.add_argument("--config", help="a TOML or JSON file with any of the settings")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override one setting, e.g. --set mujoco.noise.tau_J_std=0.1 (repeatable)")
    p.add_argument("--plugin", action="append", default=[], metavar="MODULE",
                   help="import MODULE first: the skill parts it registers become available (docs/adding_a_controller.md)")
    p.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])
    p.add_argument("--viewer", action="store_true", help="open MuJoCo's own window on the simulation where a display "
                   "exists (synced between ticks at <= 60 Hz); without one, say so and run without it")
    p.add_argument("--print-config", action="store_true", help="print the resulting configuration and exit")
    p.add_argument("--benchmark-empty-loop", type=float, metavar="SECONDS",
                   help="run the realtime clock with no work for SECONDS, print its statistics as JSON, exit")
    return p.parse_args(argv)


def config_from_args(args: argparse.Namespace) -> ServerConfig:
    """The validated ServerConfig of the command line (the ``--config`` file, then each ``--set``, then the
    other flags, a later one winning)."""
    flags: dict = {}
    for key in ("robot", "robot_model", "backend", "clock", "kernels"):
        if getattr(args, key) is not None:
            flags[key] = getattr(args, key)
    net = _network_flags(args)
    if net:
        flags["network"] = net
    local = [e for e in args.listen if _is_local_endpoint(e)]
    if len(local) > 1:
        raise ConfigError(f"--listen: {', '.join(local)}: give one loopback tcp/ endpoint")
    if local:
        flags["listen"] = local[0]
    if args.robot_ip is not None:
        flags.setdefault("libfranka", {})["robot_ip"] = args.robot_ip
    if args.scene is not None:
        flags.setdefault("mujoco", {})["scene"] = args.scene
    if args.seed is not None:
        flags.setdefault("mujoco", {})["seed"] = args.seed
    overrides = [config_mod.parse_override(s) for s in args.set] + [flags]
    return config_mod.load(args.config, overrides)


def _is_local_endpoint(endpoint: str) -> bool:
    """A plain loopback endpoint (the server's local one); TLS/QUIC or another address is a network endpoint."""
    from vilc.protocol import session

    try:
        return session.parse_locator(endpoint).proto not in session.SECURE_PROTOCOLS and session.is_loopback(endpoint)
    except ValueError as exc:
        raise ConfigError(f"--listen: {exc}") from None


def _network_flags(args: argparse.Namespace) -> dict:
    net: dict = {}
    remote = [e for e in args.listen if not _is_local_endpoint(e)]
    if remote:
        net["listen"] = remote
    if args.router:
        net["router"] = True
    if args.tls_dir is not None:
        net["tls_dir"] = args.tls_dir
    if args.insecure:
        net["insecure"] = True
    if args.link_lease_ms is not None:
        net["link_lease_ms"] = args.link_lease_ms
    return net


def main(argv: list[str] | None = None) -> int:
    """``vilc-server``: build the server from the command line and run it; the exit status."""
    os.environ.setdefault("MUJOCO_GL", "egl")  # offscreen rendering without a display
    args = parse_args(argv)
    if args.benchmark_empty_loop:
        from vilc.server.clock import empty_loop_benchmark

        print(json.dumps(empty_loop_benchmark(args.benchmark_empty_loop, config_from_args(args))))
        return 0
    logging.basicConfig(level=args.log_level.upper(), format="%(asctime)s %(name)s %(levelname)s: %(message)s")
    logging.getLogger("OpenGL").setLevel(logging.WARNING)
    try:
        load_plugins(args.plugin)
        config = config_from_args(args)
        if args.print_config:
            print(json.dumps(config.to_dict(), indent=2))
            return 0
        server = Server(config)
    except (ConfigError, ValueError) as exc:
        print(f"vilc-server: {exc}", file=sys.stderr)
        return 2
    if args.viewer:  # MuJoCo's window, where a display exists; synced by the loop thread between ticks
        from vilc.server.passive_viewer import PassiveViewer

        viewer = PassiveViewer.open(server.backend)
        if viewer is not None:
            server.loop.between_ticks = viewer.maybe_sync
    signal.signal(signal.SIGTERM, lambda *_: server.stop())
    signal.signal(signal.SIGINT, lambda *_: server.stop())
    where = ", ".join([config.listen, *config.network.listen]) + (" (router)" if config.network.router else "")
    print(f"vilc-server ready: robot {config.robot} ({config.backend}, {config.clock}) on {where}", flush=True)
    server.run()
    return 0


if __name__ == "__main__":
    sys.exit(main())
