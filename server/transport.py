"""The only Zenoh code of the server.

* Callbacks run on Zenoh's threads; they decode, validate and hand over — they never block and
  never wait for the loop (a blocked callback would hold up every other message on the link).
* Each tick's state record is published by the loop thread itself, *after* the tick's command was
  written, in the slack before the next slot (:meth:`ServerTransport.publish_states`): a Zenoh put
  costs tens of microseconds, which the tick does not pay, and no other thread has to take the GIL
  from the loop a thousand times a second. Status updates and the replies the loop produces (sim
  operations) go through one *outbox* thread.
* The state publisher drops rather than blocks when a subscriber is slow; a client that misses
  states can fetch them from the history queryable (the ring buffer keeps every tick).
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import zenoh

from vilc.protocol import codec, common_pb2
from vilc.protocol import keys as keys_mod
from vilc.protocol import session as session_mod
from vilc.server.config import NetworkConfig
from vilc.server.errors import Refusal
from vilc.server.telemetry import Telemetry

log = logging.getLogger("vilc.server.transport")

#: the outbox publishes states one by one; further behind than this, it skips to the newest
MAX_PUBLISH_BACKLOG = 100
#: stream messages kept between two takes (newest wins), and the shortest interval between takes
STREAM_RING = 16
STREAM_MIN_INTERVAL_S = 2e-4


@dataclass
class Handlers:
    """What the daemon does with each request. Each returns the reply's bytes (or None when it
    replies later through :meth:`ServerTransport.reply_later`)."""

    skill: Callable[[bytes], bytes]
    stream: Callable[[bytes], None]
    history: Callable[[bytes], Iterable[bytes]]  # one reply per item
    info: Callable[[], bytes]
    sim: Callable[[str, bytes, Callable[[bytes], None]], None]
    robot: Callable[[bytes, Callable[[bytes], None]], None] | None = None  # recover, gripper (replies later)


def server_session_config(keys: keys_mod.Keys, listen: str, network: NetworkConfig | None = None) -> dict:
    """The server's Zenoh configuration: a peer on its loopback endpoint, or (``network.router``) a router
    that also listens on the network endpoints, with mutual TLS and the roles' access control when
    ``network.tls_dir`` is set.

    The router is the server's own session, not a process beside it: one process to start, the access
    control guards the very session that hosts the queryables (the server's own traffic is local to the
    router, never filtered, never one hop further), and the routing itself runs on Zenoh's threads, not
    the loop's. Each state put is routed to every subscriber's link, though: with many viewers run
    ``vilc router`` beside a plain loopback server instead (vilc.tools.router; ``vilc bench router``
    measures both)."""
    net = network or NetworkConfig()
    tls = session_mod.TlsFiles.from_dir(net.tls_dir) if net.tls_dir else None
    return session_mod.session_config(
        listen=[listen, *net.listen], mode="router" if net.router else "peer", tls=tls, insecure=net.insecure,
        robot=keys.robot, link_lease_ms=net.link_lease_ms if net.router else None)


class ServerTransport:
    def __init__(self, keys: keys_mod.Keys, listen: str, telemetry: Telemetry, handlers: Handlers,
                 network: NetworkConfig | None = None) -> None:
        self.keys = keys
        self.telemetry = telemetry
        self.handlers = handlers
        zenoh.init_log_from_env_or("error")
        self.session = zenoh.open(zenoh.Config.from_json5(json.dumps(server_session_config(keys, listen, network))))
        self._outbox: deque[Callable[[], None]] = deque()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self.published = 0
        self.publish_skipped = 0
        self._next_seq = 0
        s = self.session
        self.pub_state = s.declare_publisher(keys.state, congestion_control=zenoh.CongestionControl.DROP,
                                             priority=zenoh.Priority.REAL_TIME, express=True)
        self.pub_status = s.declare_publisher(keys.status, congestion_control=zenoh.CongestionControl.BLOCK,
                                              reliability=zenoh.Reliability.RELIABLE)
        # indirect=False: callbacks run on Zenoh's own network thread — one hop less for stream
        # messages, and no extra Python threads (they only decode and hand over, never block)
        direct = lambda fn: zenoh.handlers.Callback(fn, indirect=False)  # noqa: E731
        # Stream messages go into a Rust-side ring (newest kept) and are taken by one thread: no GIL
        # per message, so a flood cannot hold up the tick; messages dropped in the ring are older
        # than one the server does take (newest wins) and are counted by their sequence numbers.
        self._stream_sub = s.declare_subscriber(keys.stream, zenoh.handlers.RingChannel(STREAM_RING))
        self._stream_thread = threading.Thread(target=self._run_streams, name="vilc-streams", daemon=True)
        self._subs = [
            s.declare_queryable(keys.skill, direct(self._on_skill)),
            s.declare_queryable(keys.history, direct(self._on_history)),
            s.declare_queryable(keys.info, direct(self._on_info)),
            s.declare_queryable(keys.sim_all, direct(self._on_sim)),
        ]
        if handlers.robot is not None:
            self._subs.append(s.declare_queryable(keys.robot_ops, direct(self._on_robot)))
        self._alive = s.liveliness().declare_token(keys.alive)
        self._thread = threading.Thread(target=self._run_outbox, name="vilc-outbox", daemon=True)
        self._thread.start()
        self._stream_thread.start()

    # ------------------------------------------------------------------ from the loop thread
    def publish_states(self) -> None:
        """Publish the state records written since the last call (the loop calls this between ticks),
        and wake the outbox for what the tick queued."""
        self._publish_states()
        if self._outbox:
            self._wake.set()

    def send_status(self, payload: bytes | Callable[[], bytes], wake: bool = True) -> None:
        """Publish on the status key from the outbox thread. ``payload`` may be a function that makes the
        bytes there. The loop passes ``wake=False``: waking the outbox thread mid-tick would hand it the
        GIL inside the tick; :meth:`publish_states` wakes it between ticks."""
        make = payload if callable(payload) else (lambda: payload)
        self._outbox.append(lambda: self.pub_status.put(make()))
        if wake:
            self._wake.set()

    def later(self, fn: Callable[[], None]) -> None:
        """Run ``fn`` on the outbox thread (replies produced by the loop)."""
        self._outbox.append(fn)
        self._wake.set()

    # ------------------------------------------------------------------ outbox thread
    def _run_outbox(self) -> None:
        while not self._stop.is_set():
            self._wake.wait(0.05)
            self._wake.clear()
            try:
                while self._outbox:
                    self._outbox.popleft()()
            except Exception:
                log.exception("outbox")

    def _publish_states(self) -> None:
        latest = self.telemetry.latest
        if latest < self._next_seq:
            return
        if latest - self._next_seq >= MAX_PUBLISH_BACKLOG:
            self.publish_skipped += latest - self._next_seq
            self._next_seq = latest
        while self._next_seq <= latest:
            rec = self.telemetry.record_bytes(self._next_seq)
            self._next_seq += 1
            if rec is not None:
                self.pub_state.put(rec)
                self.published += 1

    # ------------------------------------------------------------------ Zenoh callbacks
    @staticmethod
    def _payload(obj) -> bytes:
        p = obj.payload
        return b"" if p is None else p.to_bytes()

    def _reply(self, query: zenoh.Query, data: bytes) -> None:
        try:
            query.reply(query.key_expr, data)
        finally:
            query.drop()

    def _reply_or_refuse(self, query: zenoh.Query, produce: Callable[[], bytes]) -> None:
        """Reply with ``produce()``, or with an error reply carrying the Refusal it raised."""
        try:
            data = produce()
        except Refusal as r:
            try:
                query.reply_err(codec.encode(common_pb2.Refusal(field=r.field, reason=r.reason)))
            finally:
                query.drop()
            return
        self._reply(query, data)

    def _guard(self, what: str, fn: Callable[[], None]) -> None:
        try:
            fn()
        except Exception:  # a bug in a handler must not take the session down
            log.exception("handling %s", what)

    def _run_streams(self) -> None:
        ring = self._stream_sub.handler
        last = 0.0
        while not self._stop.is_set():
            try:
                sample = ring.recv()  # blocks in Rust with the GIL released
                while (newer := ring.try_recv()) is not None:
                    sample = newer
            except zenoh.ZError:  # the subscriber was undeclared: shutting down
                return
            payload = self._payload(sample)
            self._guard("stream", lambda p=payload: self.handlers.stream(p))
            # at most one message per STREAM_MIN_INTERVAL_S: under a flood the ring fills meanwhile
            # and only its newest message is taken
            now = time.perf_counter()
            wait = STREAM_MIN_INTERVAL_S - (now - last)
            last = now
            if wait > 0:
                time.sleep(wait)

    def _on_skill(self, query: zenoh.Query) -> None:
        self._guard("skill", lambda: self._reply(query, self.handlers.skill(self._payload(query))))

    def _on_history(self, query: zenoh.Query) -> None:
        def replies() -> None:
            try:
                parts = self.handlers.history(self._payload(query))
                for data in parts:
                    query.reply(query.key_expr, data)
            except Refusal as r:
                query.reply_err(codec.encode(common_pb2.Refusal(field=r.field, reason=r.reason)))
            finally:
                query.drop()

        self._guard("history", replies)

    def _on_info(self, query: zenoh.Query) -> None:
        self._guard("info", lambda: self._reply_or_refuse(query, self.handlers.info))

    def _on_sim(self, query: zenoh.Query) -> None:
        key = str(query.key_expr)
        op = key.rsplit("/", 1)[-1]
        payload = self._payload(query)

        def reply(data: bytes) -> None:
            self.later(lambda: self._reply(query, data))

        self._guard("sim", lambda: self.handlers.sim(op, payload, reply))

    def _on_robot(self, query: zenoh.Query) -> None:
        payload = self._payload(query)

        def reply(data: bytes) -> None:
            self.later(lambda: self._reply(query, data))

        self._guard("robot", lambda: self.handlers.robot(payload, reply))

    def close(self) -> None:
        self._stop.set()
        self._wake.set()
        self._thread.join(timeout=2.0)
        try:
            self._stream_sub.undeclare()
        except zenoh.ZError:
            pass
        self._stream_thread.join(timeout=2.0)
        try:
            self._alive.undeclare()
        except zenoh.ZError:
            pass
        self.session.close()
