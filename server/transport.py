"""The only Zenoh code of the server.

* Callbacks run on Zenoh's threads; they decode, validate and hand over — they never block on the
  loop's work, and wait at most for the current tick to end (a blocked callback would hold up every
  other message on the link). On the realtime clock, queries wait in Zenoh-side rings (no GIL taken
  when they arrive) and one thread answers them after each tick; stream messages wait in a ring too,
  and the loop thread itself takes the newest while it spins towards its next slot (poll_stream).
* Every query passes :class:`~vilc.server.ratelimit.Admission` first (size, rate per key and sender):
  what it refuses is answered at once with a Refusal naming the limit.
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
from collections.abc import Callable, Iterator

import zenoh

from vilc.protocol import codec
from vilc.protocol import keys as keys_mod
from vilc.server.config import NetworkConfig
from vilc.server.errors import Refusal
from vilc.server.handlers import Handlers, Reply, server_session_config
from vilc.server.ratelimit import Admission, QueryPump, sender_of
from vilc.server.telemetry import Telemetry

__all__ = ["Handlers", "ServerTransport", "server_session_config"]

log = logging.getLogger("vilc.server.transport")

#: the outbox publishes states one by one; further behind than this, it skips to the newest
MAX_PUBLISH_BACKLOG = 100
#: stream messages kept between two takes (newest wins), and the shortest interval between takes
STREAM_RING = 16
STREAM_MIN_INTERVAL_S = 5e-4  # two per tick at most: the tick takes one (newest wins)
#: the longest a handler waits for the loop to be between ticks (a stalled loop must not stall replies)
SLACK_WAIT_S = 0.005


class ServerTransport:
    def __init__(self, keys: keys_mod.Keys, listen: str, telemetry: Telemetry, handlers: Handlers,
                 network: NetworkConfig | None = None, slack: threading.Event | None = None,
                 streams_on_loop: bool = False, prioritise: Callable[[], object] = lambda: None) -> None:
        """``prioritise``: called first on each thread this starts (realtime: raised, see the daemon)."""
        self.keys = keys
        self._prioritise = prioritise
        self._slack = slack  # set between the loop's ticks: handlers run Python only then
        self.telemetry = telemetry
        self.handlers = handlers
        self.admission = Admission(keys.root)
        zenoh.init_log_from_env_or("error")
        self.session = zenoh.open(zenoh.Config.from_json5(json.dumps(server_session_config(keys, listen, network))))
        self._outbox: deque[Callable[[], None]] = deque()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self.published, self.unpublished = 0, 0  # states put; states left in the history (lockstep)
        # Deferred replies sent by the thread that makes them instead of the outbox thread: under the
        # lockstep clock the loop has nothing else to do while its client waits for a step's reply, and
        # the hand-over to the outbox costs a thread switch per step (milliseconds on a loaded machine).
        self.reply_here = False
        self.publish_skipped, self._next_seq, self._last_put_ns = 0, 0, 0
        s = self.session
        self.pub_state = s.declare_publisher(keys.state, congestion_control=zenoh.CongestionControl.DROP,
                                             priority=zenoh.Priority.REAL_TIME, express=True)
        # Statuses are reliable but never block (a put that waits for a dead client's full queue stalls the
        # router and every other client's link); their own priority keeps bulk replies (history) and state
        # bursts out of their queue: only a client that reads nothing at all misses one.
        self.pub_status = s.declare_publisher(keys.status, congestion_control=zenoh.CongestionControl.DROP,
                                              priority=zenoh.Priority.DATA_HIGH, reliability=zenoh.Reliability.RELIABLE)
        # indirect=False: callbacks run on Zenoh's own network thread (one hop less, no extra Python threads)
        direct = lambda fn: zenoh.handlers.Callback(fn, indirect=False)  # noqa: E731
        # realtime: queries wait in Zenoh-side rings, answered after each tick (lockstep: at once)
        self._pump = QueryPump(prioritise) if slack is not None else None

        def queryable(key: str, fn: Callable[[zenoh.Query], None]):
            if self._pump is None:
                return s.declare_queryable(key, direct(fn))
            return self._pump.add(s, key, fn)
        # Stream messages go into a Rust-side ring (newest kept), taken by the loop (realtime on a simulator)
        # or by one thread: no GIL per message, so a flood cannot hold up the tick; messages dropped in the
        # ring are older than one the server takes (newest wins), counted by their sequence numbers.
        self._stream_sub = s.declare_subscriber(keys.stream, zenoh.handlers.RingChannel(STREAM_RING))
        self._stream_thread = threading.Thread(target=self._run_streams, name="vilc-streams", daemon=True)
        self._subs = [
            queryable(keys.skill, self._on_skill),
            queryable(keys.history, self._on_history),
            queryable(keys.info, self._on_info),
            queryable(keys.sim_all, self._on_sim),
            queryable(keys.lease, self._on_lease),
            s.liveliness().declare_subscriber(keys.lease_all, direct(self._on_token), history=True),
            s.info.declare_link_events_listener(direct(self._on_link)),
        ]
        if handlers.robot is not None:
            self._subs.append(queryable(keys.robot_ops, self._on_robot))
        self._alive = s.liveliness().declare_token(keys.alive)
        self._thread = threading.Thread(target=self._run_outbox, name="vilc-outbox", daemon=True)
        self._thread.start()
        self._last_stream = 0.0
        if not streams_on_loop:  # else the loop takes them in its slack (poll_stream)
            self._stream_thread.start()
        if self._pump is not None:
            self._pump.start()

    # ------------------------------------------------------------------ from the loop thread
    def publish_states(self, skip: bool = False, min_interval_ns: int = 0) -> None:
        """Publish the state records written since the last call (the loop calls this between ticks),
        and wake the outbox for what the tick queued. ``skip``: leave them in the history unpublished
        (the inside of a lockstep step; a recorder fetches them from the history); so too while less
        than ``min_interval_ns`` [ns] has passed since the last put."""
        skip = skip or bool(min_interval_ns and time.perf_counter_ns() - self._last_put_ns < min_interval_ns)
        if skip:
            self.unpublished += max(0, self.telemetry.latest + 1 - self._next_seq)
            self._next_seq = max(self._next_seq, self.telemetry.latest + 1)
        else:
            self._publish_states()
        if self._pump is not None:
            self._pump.tick_done.set()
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
        self._prioritise()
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
        self._last_put_ns = time.perf_counter_ns()

    # ------------------------------------------------------------------ Zenoh callbacks
    @staticmethod
    def _payload(obj) -> bytes:
        p = obj.payload
        return b"" if p is None else p.to_bytes()

    @staticmethod
    def _client(obj) -> str | None:
        """The sender's client id: its message's attachment, when that is a valid id."""
        a = obj.attachment
        if a is None:
            return None
        raw = a.to_bytes()
        if len(raw) > 96:
            return None
        try:
            return keys_mod.check_client_id(raw.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            return None

    def _reply(self, query: zenoh.Query, data: bytes) -> None:
        try:
            query.reply(query.key_expr, data)
        finally:
            query.drop()

    @staticmethod
    def _refuse(query: zenoh.Query, r: Refusal) -> None:
        """The one way a refusal goes out: an error reply carrying a ``Refusal`` (field, then reason)."""
        try:
            query.reply_err(codec.refusal_bytes(r.field, r.reason))
        finally:
            query.drop()

    def _answer(self, query: zenoh.Query, data: bytes | Refusal) -> None:
        self._refuse(query, data) if isinstance(data, Refusal) else self._reply(query, data)

    def _reply_or_refuse(self, query: zenoh.Query, produce: Callable[[], bytes]) -> None:
        """Reply with ``produce()``, or with an error reply carrying the Refusal it raised."""
        try:
            data: bytes | Refusal = produce()
        except Refusal as r:
            data = r
        self._answer(query, data)

    def _between_ticks(self) -> None:
        """Wait (the GIL released) until the loop is between two ticks; at most a few ticks' time
        (a stream message that arrived mid-tick is validated after it, for the next tick)."""
        if self._slack is not None:
            self._slack.wait(SLACK_WAIT_S)

    def _admit(self, name: str, query: zenoh.Query) -> bool:
        """Size and rate checks before anything is decoded; a refused query is answered here."""
        p = query.payload
        refusal = self.admission.check(name, 0 if p is None else len(p), sender_of(query))
        if refusal is None:
            return True
        try:
            query.reply_err(refusal)
        finally:
            query.drop()
        return False

    def _guard(self, what: str, fn: Callable[[], None], query: zenoh.Query | None = None,
               answered: Callable[[], bool] = lambda: False) -> None:
        """Run a handler; a Refusal it raises before it answered goes back as one; anything else is
        logged and — for a query not ``answered()`` yet — answered with a Refusal naming the failure:
        every query gets an answer, a handler's bug included."""
        try:
            fn()
        except Refusal as r:
            if query is not None and not answered():
                self._refuse(query, r)
        except Exception as exc:  # a bug in a handler must not take the session down
            log.exception("handling %s", what)
            if query is not None and not answered():
                self._reply_error(query, what, exc)

    @staticmethod
    def _reply_error(query: zenoh.Query, what: str, exc: BaseException) -> None:
        reason = (f"the server failed on this {what} request ({type(exc).__name__}: {exc}); "
                  "the server keeps running — this is a bug, please report it with the request")
        try:
            query.reply_err(codec.refusal_bytes(what, reason[:2000]))
        except Exception:  # the query may be gone already (its reply raced the error)
            log.exception("replying to a failed %s request", what)
        finally:
            try:
                query.drop()
            except Exception:
                pass

    def poll_stream(self, at_slot: bool = False) -> None:
        """From the loop thread, in the slack before its next slot: hand the newest stream message
        waiting, if any, to the handler — no other thread takes the GIL for it, and it is used at the
        next tick. At most one every STREAM_MIN_INTERVAL_S while spinning (newest wins meanwhile);
        ``at_slot``: the last look before the tick, whatever the interval."""
        now = time.perf_counter()
        if not at_slot and now - self._last_stream < STREAM_MIN_INTERVAL_S:
            return
        ring = self._stream_sub.handler
        try:
            sample = ring.try_recv()
            if sample is None:
                return
            while (newer := ring.try_recv()) is not None:
                sample = newer
        except zenoh.ZError:  # undeclared: shutting down
            return
        self._last_stream = now
        payload, client = self._payload(sample), self._client(sample)
        self._guard("stream", lambda: self.handlers.stream(payload, client))

    def _run_streams(self) -> None:
        self._prioritise()
        ring = self._stream_sub.handler
        last = 0.0
        while not self._stop.is_set():
            try:
                sample = ring.recv()  # blocks in Rust with the GIL released
                while (newer := ring.try_recv()) is not None:
                    sample = newer
            except zenoh.ZError:  # the subscriber was undeclared: shutting down
                return
            self._between_ticks()
            payload, client = self._payload(sample), self._client(sample)
            self._guard("stream", lambda: self.handlers.stream(payload, client))
            # at most one message per STREAM_MIN_INTERVAL_S: under a flood the ring fills meanwhile
            # and only its newest message is taken
            now = time.perf_counter()
            wait = STREAM_MIN_INTERVAL_S - (now - last)
            last = now
            if wait > 0:
                time.sleep(wait)

    def _on_skill(self, query: zenoh.Query) -> None:
        if self._admit("skill", query):
            self._guard("skill", lambda: self._reply_or_refuse(
                query, lambda: self.handlers.skill(self._payload(query), self._client(query))), query)

    def _on_lease(self, query: zenoh.Query) -> None:
        if self._admit("lease", query):
            self._guard("lease", lambda: self._reply_or_refuse(
                query, lambda: self.handlers.lease(self._payload(query), self._client(query))), query)

    def _on_link(self, event) -> None:
        if event.kind != zenoh.SampleKind.DELETE:
            return
        zid = str(event.link.zid)
        if not any(str(link.zid) == zid for link in self.session.info.links()):
            self._guard("link event", lambda: self.handlers.link_gone(zid))

    def _on_token(self, sample: zenoh.Sample) -> None:
        client = self.keys.client_of_token(str(sample.key_expr))
        if client is not None:
            self._guard("lease token", lambda: self.handlers.token(client, sample.kind == zenoh.SampleKind.PUT))

    def _history_reply(self, query: zenoh.Query) -> Iterator[None]:
        """Answer a history query, one chunk per step (a generator that never raises)."""
        try:
            for data in self.handlers.history(self._payload(query), sender_of(query)):
                query.reply(query.key_expr, data)
                yield
        except Refusal as r:
            query.reply_err(codec.refusal_bytes(r.field, r.reason))  # dropped below, with the others
        except Exception as exc:  # answered, even after some chunks: the client sees the error
            log.exception("handling history")
            self._reply_error(query, "history", exc)
        finally:
            query.drop()

    def _on_history(self, query: zenoh.Query) -> None:
        if not self._admit("history", query):
            return
        job = self._history_reply(query)
        if self._pump is not None:  # realtime: the query thread sends a chunk after each tick
            self._pump.jobs.append(job)
        else:
            for _ in job:
                pass

    def _on_info(self, query: zenoh.Query) -> None:
        if self._admit("info", query):
            self._guard("info", lambda: self._reply_or_refuse(query, self.handlers.info), query)

    def _answer_later(self, name: str, query: zenoh.Query, handler: Callable[[bytes, Reply, str | None], None]) -> None:
        """Hand a query to a handler that answers later (from the outbox) through a :data:`Reply`."""
        if not self._admit(name, query):
            return
        payload, client = self._payload(query), self._client(query)
        sent = []

        def reply(data: bytes | Refusal) -> None:
            sent.append(True)
            if self.reply_here:
                self._answer(query, data)
            else:
                self.later(lambda: self._answer(query, data))

        self._guard(name.split("/")[0], lambda: handler(payload, reply, client), query, lambda: bool(sent))

    def _on_sim(self, query: zenoh.Query) -> None:
        op = str(query.key_expr).rsplit("/", 1)[-1]
        self._answer_later(f"sim/{op}", query, lambda p, reply, c: self.handlers.sim(op, p, reply, c))

    def _on_robot(self, query: zenoh.Query) -> None:
        assert self.handlers.robot is not None  # declared only with a robot handler
        self._answer_later("robot", query, self.handlers.robot)

    def close(self) -> None:
        """Stop the threads, undeclare the stream subscriber and the liveliness token, close the session."""
        self._stop.set()
        self._wake.set()
        self._thread.join(timeout=2.0)
        try:
            self._stream_sub.undeclare()
        except zenoh.ZError:
            pass
        if self._stream_thread.is_alive():
            self._stream_thread.join(timeout=2.0)
        if self._pump is not None:
            self._pump.stop()
        try:
            self._alive.undeclare()
        except zenoh.ZError:
            pass
        self.session.close()
