"""The only Zenoh code of the client. One session per endpoint and process, shared by every
:class:`~vilc.client.Arm`, :class:`~vilc.client.Sim` and recorder that uses it."""

from __future__ import annotations

import json
import os
import threading
import weakref
from collections.abc import Callable

import zenoh

from vilc.client.errors import ProtocolError, Refused, ServerGone, Timeout
from vilc.protocol import codec, common_pb2
from vilc.protocol import keys as keys_mod

_lock = threading.Lock()
_sessions: dict[str, list] = {}  # endpoint → [session, users]
_transports: "weakref.WeakSet[ClientTransport]" = weakref.WeakSet()


def _close_all() -> None:
    """At interpreter exit, before threads are joined: close what scripts forgot to close."""
    for t in list(_transports):
        t.close()


try:  # runs before the interpreter waits for non-daemon threads (unlike atexit)
    threading._register_atexit(_close_all)  # type: ignore[attr-defined]
except AttributeError:  # pragma: no cover - other Python implementations
    import atexit

    atexit.register(_close_all)


def raise_refusal(key: str, err: bytes) -> None:
    """An error reply on ``key``: raise the Refused it carries (ProtocolError when it is not a Refusal)."""
    try:
        refusal = codec.decode(common_pb2.Refusal, err, what=f"error reply on {key}")
    except codec.CodecError:
        raise ProtocolError(f"{key}: the server answered with an error that is not a vilc Refusal: {err[:200]!r}") from None
    raise Refused(refusal.reason, refusal.field)


class ClientTransport:
    def __init__(self, connect: str, robot: str) -> None:
        self.endpoint = connect
        self.keys = keys_mod.Keys(robot)
        allow_remote = os.environ.get("VILC_ALLOW_REMOTE") == "1"
        conf = keys_mod.session_config(connect=[connect], allow_remote=allow_remote)
        with _lock:
            entry = _sessions.get(connect)
            if entry is None:
                zenoh.init_log_from_env_or("error")
                try:
                    session = zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))
                except zenoh.ZError as exc:
                    raise ServerGone(f"cannot open a Zenoh session to {connect}: {exc}") from None
                entry = _sessions[connect] = [session, 0]
            entry[1] += 1
        self.session: zenoh.Session = entry[0]
        # names this client to the server's per-sender rate limits (not an authentication)
        self._sender = str(self.session.zid()).encode()
        self._declared: list = []
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._closed = False
        _transports.add(self)

    def subscribe(self, key: str, callback: Callable[[bytes], None]):
        def on_sample(sample: zenoh.Sample) -> None:
            callback(sample.payload.to_bytes())

        # run on Zenoh's network thread (no extra Python thread that would hold up interpreter exit)
        sub = self.session.declare_subscriber(key, zenoh.handlers.Callback(on_sample, indirect=False))
        self._declared.append(sub)
        return sub

    def unsubscribe(self, sub) -> None:
        if sub in self._declared:
            self._declared.remove(sub)
            try:
                sub.undeclare()
            except zenoh.ZError:
                pass

    def watch_alive(self, callback: Callable[[bool], None]) -> None:
        """``callback(True/False)`` when the server's liveliness token appears / disappears."""

        def on_token(sample: zenoh.Sample) -> None:
            callback(sample.kind == zenoh.SampleKind.PUT)

        self._declared.append(self.session.liveliness().declare_subscriber(
            self.keys.alive, zenoh.handlers.Callback(on_token, indirect=False), history=True))

    def server_alive(self, timeout: float = 1.0) -> bool:
        replies = self.session.liveliness().get(self.keys.alive, timeout=timeout)
        return any(r.ok is not None for r in replies)

    def put(self, key: str, payload: bytes) -> None:
        pub = self._publishers.get(key)
        if pub is None:
            pub = self._publishers[key] = self.session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.DROP, priority=zenoh.Priority.REAL_TIME, express=True)
        pub.put(payload)

    def query(self, key: str, payload: bytes | None, timeout: float) -> bytes:
        """One reply's bytes. An error reply raises the Refused it carries; no reply raises Timeout."""
        replies = self.session.get(key, payload=payload, timeout=timeout, attachment=self._sender)
        for reply in replies:
            if reply.ok is not None:
                return reply.ok.payload.to_bytes()
            raise_refusal(key, reply.err.payload.to_bytes())
        raise Timeout(f"no reply on {key} within {timeout:g} s; is vilc-server running for robot "
                      f"'{self.keys.robot}' on {self.endpoint}?")

    def query_start(self, key: str, payload: bytes | None, timeout: float) -> "PendingQuery":
        """Send a query and return at once; :meth:`PendingQuery.poll` gives its reply when it is there
        (for a client that must keep stepping a lockstep simulation while it waits)."""
        return PendingQuery(self, key, self.session.get(key, payload=payload, timeout=timeout,
                                                        attachment=self._sender), timeout)

    def query_all(self, key: str, payload: bytes | None, timeout: float) -> list[bytes]:
        """Every reply's bytes (a reply split in parts), in arrival order; an error reply raises Refused."""
        replies = self.session.get(key, payload=payload, timeout=timeout, attachment=self._sender,
                                   consolidation=zenoh.QueryConsolidation(zenoh.ConsolidationMode.NONE))
        out = []
        got_final = False
        for reply in replies:
            got_final = True
            if reply.ok is not None:
                out.append(reply.ok.payload.to_bytes())
                continue
            raise_refusal(key, reply.err.payload.to_bytes())
        if not got_final and not self.server_alive(1.0):
            raise Timeout(f"no reply on {key} within {timeout:g} s; is vilc-server running for robot "
                          f"'{self.keys.robot}' on {self.endpoint}?")
        return out

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for d in self._declared:
            try:
                d.undeclare()
            except zenoh.ZError:
                pass
        for p in self._publishers.values():
            try:
                p.undeclare()
            except zenoh.ZError:
                pass
        with _lock:
            entry = _sessions.get(self.endpoint)
            if entry is not None:
                entry[1] -= 1
                if entry[1] <= 0:
                    del _sessions[self.endpoint]
                    entry[0].close()


class PendingQuery:
    def __init__(self, transport: ClientTransport, key: str, handler, timeout: float) -> None:
        import time

        self._t, self.key, self._h = transport, key, handler
        self._deadline = time.monotonic() + timeout
        self._timeout = timeout

    def poll(self) -> bytes | None:
        """The reply's bytes, or None while none came; raises Refused (error reply) or Timeout."""
        import time

        try:
            reply = self._h.try_recv()
        except zenoh.ZError:
            reply = None
        if reply is None:
            if time.monotonic() > self._deadline:
                raise Timeout(f"no reply on {self.key} within {self._timeout:g} s")
            return None
        if reply.ok is not None:
            return reply.ok.payload.to_bytes()
        raise_refusal(self.key, reply.err.payload.to_bytes())
