"""The only Zenoh code of the client. One session per endpoint, certificate folder and process, shared by every
:class:`~vilc.client.Arm`, :class:`~vilc.client.Sim` and recorder that uses it."""

from __future__ import annotations

import json
import logging
import os
import socket
import threading
import weakref
from collections.abc import Callable
from typing import TypeVar

import zenoh
from google.protobuf.message import Message

from vilc.client import errors
from vilc.client.errors import ProtocolError, ServerGone, Timeout
from vilc.protocol import codec, common_pb2, lease_pb2
from vilc.protocol import keys as keys_mod
from vilc.protocol import session as session_mod

#: how long close() waits for the server to acknowledge the lease's release [s]
RELEASE_TIMEOUT_S = 0.5

_lock = threading.Lock()

log = logging.getLogger("vilc.client.transport")


class _Shared:
    """One Zenoh session per endpoint and process, and this process's identity on it: its client id (the
    attachment of every message it sends) and, once it has commanded a robot, that robot's lease token."""

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session
        self.users = 0
        self.client_id = keys_mod.make_client_id(socket.gethostname(), os.getpid(), str(session.zid()))
        self.attachment = self.client_id.encode("ascii")
        self.tokens: dict[str, zenoh.LivelinessToken] = {}  # robot → its lease token
        self.users_of: dict[str, int] = {}  # robot → transports open on it


_sessions: dict[tuple[str, str], _Shared] = {}  # (endpoint, certificate folder) → its session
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


M = TypeVar("M", bound=Message)


def decode_reply(cls: type[M], data: bytes, what: str) -> M:
    """A server's reply of type ``cls``; raises Refused (its field and reason) when it refuses,
    ProtocolError when the bytes are not such a message. Every reply shape goes through here."""
    try:
        reply = codec.decode(cls, data, what=what)
    except codec.CodecError as exc:
        raise ProtocolError(str(exc)) from None
    refused = codec.refusal_of(reply)
    if refused is not None:
        raise errors.refusal(*refused)
    return reply


def raise_refusal(key: str, err: bytes) -> None:
    """An error reply on ``key``: raise the Refused it carries (ProtocolError when it is not a Refusal)."""
    try:
        refusal = codec.decode(common_pb2.Refusal, err, what=f"error reply on {key}")
    except codec.CodecError:
        raise ProtocolError(f"{key}: the server answered with an error that is not a vilc Refusal: {err[:200]!r}") from None
    raise errors.refusal(refusal.field, refusal.reason)


class ClientTransport:
    def __init__(self, connect: str, robot: str, tls: str | os.PathLike | None = None, insecure: bool = False) -> None:
        """``tls``: this client's certificate folder (``vilc certs``), else ``$VILC_TLS_DIR``; needed for an
        endpoint off this machine (``tls/10.0.0.1:7447``), which is then reached in client mode through
        the Control PC's router. ``insecure``: allow such an endpoint without TLS (warned)."""
        self.endpoint = connect
        self.keys = keys_mod.Keys(robot)
        try:
            self.tls = session_mod.TlsFiles.from_env_or(tls)
            conf = session_mod.session_config(connect=[connect], tls=self.tls, insecure=insecure)
        except ValueError as exc:
            raise ValueError(f"connect: {exc}") from None
        # the role matters only where the router checks certificates: on a tls/ or quic/ link
        secure = session_mod.parse_locator(connect).proto in session_mod.SECURE_PROTOCOLS
        self._tls_cn = self.tls.common_name() if self.tls is not None and secure else ""
        self._session_key = (connect, str(self.tls.folder) if self.tls else "")
        with _lock:
            entry = _sessions.get(self._session_key)
            if entry is None:
                zenoh.init_log_from_env_or("error")
                try:
                    session = zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))
                except zenoh.ZError as exc:
                    raise ServerGone(self._cannot_open(conf["mode"], exc)) from None
                entry = _sessions[self._session_key] = _Shared(session)
            entry.users += 1
            entry.users_of[robot] = entry.users_of.get(robot, 0) + 1
        self._shared = entry
        self.session: zenoh.Session = entry.session
        self.client_id = entry.client_id
        self._attachment = entry.attachment
        root = self.keys.root
        self._commands = (self.keys.skill, self.keys.stream, self.keys.robot_ops, self.keys.lease, f"{root}/sim/")
        self._reads = (self.keys.sim("body_pose"),)  # under sim/ but a read: no lease (a viewer asks for it)
        self._declared: list = []
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._closed = False
        _transports.add(self)

    def _cannot_open(self, mode: str, exc: Exception) -> str:
        msg = f"cannot open a Zenoh session to {self.endpoint}: {exc}"
        if mode == "client":
            msg += ("; is vilc-server --router listening there and reachable from this machine? Over TLS the "
                    "router refuses a client without a certificate of the lab's CA "
                    + (f"(this one: {self.tls.folder}, CN {self._tls_cn})" if self.tls else "(none given: tls= or "
                       f"${session_mod.TLS_DIR_ENV})"))
        return msg

    def no_reply(self, key: str, timeout: float) -> str:
        """The Timeout message of a query on ``key`` that got no reply, naming the likely cause."""
        commands = (self.keys.skill, self.keys.robot_ops, f"{self.keys.root}/sim/")
        if self._tls_cn and key.startswith(commands) and self._tls_cn != session_mod.ROLE_CN["commander"]:
            return (f"no reply on {key} within {timeout:g} s: this client's certificate (CN {self._tls_cn}, "
                    f"{self.tls.folder}) may be a viewer, which the router's access control does not allow to "
                    "command (it drops the request); connect with a commander's certificate (vilc certs DIR "
                    "--commander NAME)")
        return (f"no reply on {key} within {timeout:g} s; is vilc-server running for robot "
                f"'{self.keys.robot}' on {self.endpoint}?")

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

    def connected(self) -> bool:
        """Whether this session reaches anything (a server in peer mode, a router in client mode)."""
        info = self.session.info
        return bool(list(info.peers_zid()) or list(info.routers_zid()))

    def server_alive(self, timeout: float = 1.0) -> bool:
        replies = self.session.liveliness().get(self.keys.alive, timeout=timeout)
        return any(r.ok is not None for r in replies)

    # ------------------------------------------------------------------ the commander lease
    def _commanding(self, key: str) -> None:
        """Before a command: hold this robot's lease token (the server grants the lease on the first command
        of a client whose token it sees, and frees it when the token goes)."""
        if key.startswith(self._commands) and key not in self._reads and self.keys.robot not in self._shared.tokens:
            with _lock:
                if self.keys.robot not in self._shared.tokens:
                    self._shared.tokens[self.keys.robot] = self.session.liveliness().declare_token(
                        self.keys.lease_token(self.client_id))

    def lease(self, take: bool, force: bool = False, timeout: float = 5.0) -> lease_pb2.LeaseReply:
        """Take (``force``: from another holder) or release the commander lease; the server's reply."""
        req = lease_pb2.LeaseRequest(take=lease_pb2.TakeControl(force=force)) if take else \
            lease_pb2.LeaseRequest(release=lease_pb2.ReleaseControl())
        data = self.query(self.keys.lease, codec.encode(req), timeout, command=take)
        try:
            return codec.decode(lease_pb2.LeaseReply, data, what="lease reply")
        except codec.CodecError as exc:
            raise ProtocolError(str(exc)) from None

    def _release_lease(self) -> None:
        """The last user of this robot on this session closes: give the lease back, drop the token."""
        token = self._shared.tokens.pop(self.keys.robot, None)
        if token is None:
            return
        try:
            self.lease(take=False, timeout=RELEASE_TIMEOUT_S)
        except (errors.VilcError, zenoh.ZError):
            pass  # the server is gone, or never granted it; the token's end tells it anyway
        try:
            token.undeclare()
        except zenoh.ZError:
            pass

    # ------------------------------------------------------------------ messages
    def put(self, key: str, payload: bytes) -> None:
        pub = self._publishers.get(key)
        if pub is None:
            self._commanding(key)
            pub = self._publishers[key] = self.session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.DROP, priority=zenoh.Priority.REAL_TIME, express=True)
        pub.put(payload, attachment=self._attachment)

    def _get(self, key: str, payload: bytes | None, timeout: float, command: bool = True, **kw):
        if command:
            self._commanding(key)
        return self.session.get(key, payload=payload, timeout=timeout, attachment=self._attachment, **kw)

    def query(self, key: str, payload: bytes | None, timeout: float, command: bool = True) -> bytes:
        """One reply's bytes. An error reply raises the Refused it carries; no reply raises Timeout.
        A command (``key`` a skill, stream, sim, robot or lease key) first declares this robot's lease token."""
        replies = self._get(key, payload, timeout, command)
        for reply in replies:
            if reply.ok is not None:
                return reply.ok.payload.to_bytes()
            raise_refusal(key, reply.err.payload.to_bytes())
        raise Timeout(self.no_reply(key, timeout))

    def query_start(self, key: str, payload: bytes | None, timeout: float) -> "PendingQuery":
        """Send a query and return at once; :meth:`PendingQuery.poll` gives its reply when it is there
        (for a client that must keep stepping a lockstep simulation while it waits)."""
        return PendingQuery(self, key, self._get(key, payload, timeout), timeout)

    def query_all(self, key: str, payload: bytes | None, timeout: float) -> list[bytes]:
        """Every reply's bytes (a reply split in parts), in arrival order; an error reply raises Refused."""
        replies = self._get(key, payload, timeout, consolidation=zenoh.QueryConsolidation(zenoh.ConsolidationMode.NONE))
        out = []
        got_final = False
        for reply in replies:
            got_final = True
            if reply.ok is not None:
                out.append(reply.ok.payload.to_bytes())
                continue
            raise_refusal(key, reply.err.payload.to_bytes())
        if not got_final and not self.server_alive(1.0):
            raise Timeout(self.no_reply(key, timeout))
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
        shared = self._shared
        with _lock:
            shared.users_of[self.keys.robot] -= 1
            last_on_robot = shared.users_of[self.keys.robot] <= 0
        if last_on_robot:
            self._release_lease()
        with _lock:
            shared.users -= 1
            if shared.users <= 0:
                if _sessions.get(self._session_key) is shared:
                    del _sessions[self._session_key]
                try:
                    shared.session.close()
                except zenoh.ZError as exc:  # "close operation timed out" on a loaded machine: nothing is left to do
                    log.warning("closing the Zenoh session: %s", exc)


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
                raise Timeout(self._t.no_reply(self.key, self._timeout))
            return None
        if reply.ok is not None:
            return reply.ok.payload.to_bytes()
        raise_refusal(self.key, reply.err.payload.to_bytes())
