"""Every vilc Zenoh session's configuration, in one place: mode, endpoints, TLS, link lease, access control.

Three modes:

* ``peer`` — the default, on one machine: the server listens on ``tcp/127.0.0.1:7447`` and clients
  connect to it there (unchanged behaviour).
* ``router`` — ``vilc-server --router``: the server's own session is a Zenoh router. It listens on its
  loopback endpoint (local clients, full rights) and on a network endpoint with mutual TLS, and applies
  the access control of :func:`access_control` to that network side.
* ``client`` — a workstation: connects to the Control PC's router (``tls/10.0.0.1:7447``) with its
  certificate; chosen automatically for a non-loopback or a TLS/QUIC endpoint. A client that cannot
  connect fails within :data:`OPEN_TIMEOUT_MS` instead of retrying in the background.

Scouting (multicast and gossip) is off everywhere: only the fixed endpoints are used, nothing is
discovered or announced.

An endpoint is judged by the addresses its host resolves to (:func:`check_endpoint`), not by its
spelling: it is loopback only if every address it resolves to is. Anything else needs the secured
configuration — ``tls/`` or ``quic/`` with a certificate folder (:class:`TlsFiles`) — or an explicit
``insecure=True`` (``--insecure``; ``VILC_ALLOW_REMOTE=1`` still works as that opt-in), which logs a
warning.
"""

from __future__ import annotations

import ipaddress
import logging
import os
import socket
from dataclasses import dataclass
from pathlib import Path

log = logging.getLogger("vilc.session")

MODES = ("peer", "client", "router")
SECURE_PROTOCOLS = ("tls", "quic")
#: locators whose address is a filesystem path (always local)
LOCAL_PROTOCOLS = ("unixsock-stream", "unixpipe")
#: router and client modes: a reliable message (a query's reply) that cannot be queued toward a peer for this
#: long closes that peer's link [µs]: a dead or stalled workstation must not hold up the router's reliable
#: traffic for long; as long as the link lease, so a live client is cut only when it would lose it anyway
BLOCK_CLOSE_US = 1_000_000

#: Zenoh's link lease (announced to the other side, which judges this side by it) and keep-alives per
#: lease: a silent peer is noticed ≈ LINK_LEASE_MS after its last message (keep-alive every 250 ms)
LINK_LEASE_MS = 1000
KEEP_ALIVE = 4
#: how long a client waits for its link to the router to open (TCP + TLS handshake) before failing
OPEN_TIMEOUT_MS = 1500
#: the certificate folder's files (``vilc certs`` writes them)
TLS_FILES = {"ca": "ca.pem", "cert": "cert.pem", "key": "key.pem"}
#: the client certificate's common name of each role (matched exactly by the router's access control)
ROLE_CN = {"commander": "vilc-commander", "viewer": "vilc-viewer"}
SERVER_CN = "vilc-server"
TLS_DIR_ENV = "VILC_TLS_DIR"
INSECURE_ENV = "VILC_ALLOW_REMOTE"


# =========================================================================== endpoints
@dataclass(frozen=True)
class Locator:
    """A parsed Zenoh locator ``proto/host:port[?metadata][#config]`` (``[v6]:port`` too), or
    ``proto/path`` for the local socket kinds (host is then the path and port 0)."""

    proto: str
    host: str
    port: int
    text: str

    @property
    def local_socket(self) -> bool:
        """Whether the locator is a local socket (``unixsock-stream``, ``unixpipe``), not a network address."""
        return self.proto in LOCAL_PROTOCOLS


def parse_locator(endpoint: str) -> Locator:
    """Split ``endpoint``; raises ``ValueError`` naming what is wrong."""
    if not isinstance(endpoint, str) or "/" not in endpoint:
        raise ValueError(f"endpoint {endpoint!r} is not a Zenoh locator such as tcp/127.0.0.1:7447")
    proto, _, rest = endpoint.partition("/")
    proto = proto.lower()
    address = rest.split("#", 1)[0].split("?", 1)[0]
    if not proto or not address:
        raise ValueError(f"endpoint {endpoint!r} is not a Zenoh locator such as tcp/127.0.0.1:7447")
    if proto in LOCAL_PROTOCOLS:
        return Locator(proto, address, 0, endpoint)
    if address.startswith("["):  # [v6]:port
        host, sep, port = address[1:].partition("]:")
        if not sep:
            raise ValueError(f"endpoint {endpoint!r}: an IPv6 address is written [addr]:port")
    else:
        host, sep, port = address.rpartition(":")
        if not sep:
            raise ValueError(f"endpoint {endpoint!r} has no port (proto/host:port)")
    if not host:
        raise ValueError(f"endpoint {endpoint!r} has no host")
    try:
        port_n = int(port)
    except ValueError:
        port_n = -1
    if not 0 <= port_n <= 65535:
        raise ValueError(f"endpoint {endpoint!r}: port {port!r} is not a number in 0..65535")
    return Locator(proto, host, port_n, endpoint)


def resolve(host: str) -> list[str]:
    """Every address ``host`` resolves to (getaddrinfo), in order, without repeats; ``ValueError`` if none."""
    try:
        infos = socket.getaddrinfo(host, None, proto=socket.IPPROTO_TCP)
    except (socket.gaierror, UnicodeError) as exc:
        raise ValueError(f"host {host!r} does not resolve: {exc}") from None
    out: list[str] = []
    for info in infos:
        addr = str(info[4][0]).split("%", 1)[0]  # fe80::1%eth0: the zone is not part of the address
        if addr not in out:
            out.append(addr)
    if not out:
        raise ValueError(f"host {host!r} resolves to no address")
    return out


def is_loopback(endpoint: str) -> bool:
    """True when ``endpoint`` is a local socket or every address its host resolves to is a loopback address."""
    loc = parse_locator(endpoint)
    if loc.local_socket:
        return True
    return all(ipaddress.ip_address(a).is_loopback for a in resolve(loc.host))


def insecure_from_env() -> bool:
    """``VILC_ALLOW_REMOTE=1``: the old opt-in for unsecured remote endpoints (now warned about)."""
    return os.environ.get(INSECURE_ENV) == "1"


def check_endpoint(endpoint: str, *, secured: bool = False, insecure: bool = False, allow_remote: bool = False) -> str:
    """Return ``endpoint`` if a vilc session may use it, else raise ``ValueError`` saying why.

    Loopback (by resolved address) is always allowed. Anything else needs ``secured`` (the session has
    its certificates and the endpoint is ``tls/`` or ``quic/``) or ``insecure`` (``allow_remote`` is
    its old name), which logs a warning."""
    loc = parse_locator(endpoint)
    if is_loopback(endpoint):
        return endpoint
    if secured and loc.proto in SECURE_PROTOCOLS:
        return endpoint
    if insecure or allow_remote:
        log.warning("INSECURE: endpoint %s is not on the loopback interface and is used without TLS and "
                    "access control: anyone who reaches it can command the arm", endpoint)
        return endpoint
    addrs = ", ".join(resolve(loc.host))
    if loc.proto in SECURE_PROTOCOLS:
        why = "it needs the lab's certificates (a --tls-dir / tls= folder made by `vilc certs`)"
    else:
        why = (f"{loc.proto}/ is not encrypted; use tls/{loc.host}:{loc.port} with the lab's certificates "
               "(`vilc certs`)")
    raise ValueError(f"endpoint {endpoint!r} is not on the loopback interface (it resolves to {addrs}); {why}, "
                     f"or pass --insecure (insecure=True, {INSECURE_ENV}=1) to use it unsecured")


# =========================================================================== certificates
@dataclass(frozen=True)
class TlsFiles:
    """A certificate folder: ``ca.pem`` (the lab's CA), ``cert.pem`` and ``key.pem`` (this machine's)."""

    folder: Path

    @classmethod
    def from_dir(cls, folder: str | os.PathLike) -> "TlsFiles":
        """Check that the three files are there; ``ValueError`` names a missing one."""
        path = Path(folder).expanduser()
        if not path.is_dir():
            raise ValueError(f"tls: {path} is not a folder (make one with `vilc certs`)")
        for name in TLS_FILES.values():
            if not (path / name).is_file():
                raise ValueError(f"tls: {path / name} is missing (a `vilc certs` folder has "
                                 f"{', '.join(TLS_FILES.values())})")
        return cls(path.resolve())

    @classmethod
    def from_env_or(cls, folder: str | os.PathLike | None) -> "TlsFiles | None":
        """``folder`` if given, else ``$VILC_TLS_DIR`` if set, else None."""
        chosen = folder if folder is not None else os.environ.get(TLS_DIR_ENV) or None
        return None if chosen is None else cls.from_dir(chosen)

    def path(self, which: str) -> str:
        """The path of one of the folder's files, ``which`` a key of ``TLS_FILES`` (``ca``, ``cert``, ``key``)."""
        return str(self.folder / TLS_FILES[which])

    def common_name(self) -> str:
        """The common name of ``cert.pem`` (its role: vilc-commander, vilc-viewer, vilc-server)."""
        from cryptography import x509
        from cryptography.x509.oid import NameOID

        cert = x509.load_pem_x509_certificate(Path(self.path("cert")).read_bytes())
        cn = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
        return str(cn[0].value) if cn else ""


def tls_config(tls: TlsFiles, listen: bool, connect: bool) -> dict:
    """``transport.link.tls``: mutual TLS with the lab's CA; the listening side requires client certificates
    and the connecting side checks the server's name against its certificate's SAN."""
    # enable_mtls on both sides: the listener requires a client certificate, the connector sends its own
    out: dict = {"root_ca_certificate": tls.path("ca"), "enable_mtls": True}
    if listen:
        out.update(listen_certificate=tls.path("cert"), listen_private_key=tls.path("key"))
    if connect:
        out.update(connect_certificate=tls.path("cert"), connect_private_key=tls.path("key"),
                   verify_name_on_connect=True)
    return out


# =========================================================================== access control
def access_control(robot: str) -> dict:
    """The router's ``access_control``: default deny; local loopback TCP clients may do anything; a
    certificate whose CN is ``vilc-viewer`` may read (subscribe to state, status and stream — a recorder
    keeps what was streamed —, query history, info and sim/body_pose, watch the alive and lease tokens);
    ``vilc-commander`` may also command (query skill, sim/**, robot and lease; put on stream; hold a lease
    token under ``lease/**``). A command a viewer sends is dropped by the router: the query gets no reply, the
    put reaches no one.

    Both directions are listed: a query must be allowed in (from the caller) and its reply out, and a
    declaration the client needs to see (the server's queryables, its stream subscriber, the tokens)
    must be allowed out toward it."""
    from vilc.protocol.keys import Keys

    k = Keys(robot)

    def rule(rid: str, flow: str, messages: list[str], keys: list[str]) -> dict:
        return {"id": rid, "permission": "allow", "flows": [flow], "messages": messages, "key_exprs": keys}

    tokens = [k.alive, k.lease_all]
    rules = [
        rule("local-all", "ingress", ALL_MESSAGES, ["**"]),
        rule("local-all-out", "egress", ALL_MESSAGES, ["**"]),
        # read: state and status samples out, and the commanders' stream messages (a recorder keeps them);
        # history and info queries in, replies out; tokens watched
        rule("read-sub", "ingress", ["declare_subscriber"], [k.state, k.status, k.stream]),
        rule("read-samples", "egress", ["put"], [k.state, k.status, k.stream]),
        rule("read-query", "ingress", ["query"], [k.history, k.info, k.sim("body_pose")]),
        rule("read-reply", "egress", ["reply", "declare_queryable"], [k.history, k.info, k.sim("body_pose")]),
        rule("read-tokens", "ingress", ["declare_liveliness_subscriber", "liveliness_query"], tokens),
        rule("read-tokens-out", "egress", ["liveliness_token", "reply"], tokens),
        # command: skill, sim, robot and lease queries, stream puts, a lease token
        rule("command-query", "ingress", ["query"], [k.skill, k.sim_all, k.robot_ops, k.lease]),
        rule("command-reply", "egress", ["reply", "declare_queryable"], [k.skill, k.sim_all, k.robot_ops, k.lease]),
        rule("command-stream", "ingress", ["put"], [k.stream]),
        rule("command-stream-out", "egress", ["declare_subscriber"], [k.stream]),
        rule("command-lease", "ingress", ["liveliness_token"], [k.lease_all]),
    ]
    read = [r["id"] for r in rules if r["id"].startswith("read-")]
    command = [r["id"] for r in rules if r["id"].startswith("command-")]
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": [
            # TCP arrives only through the loopback listener (the network side is TLS/QUIC only); "lo" is
            # Linux's loopback interface (the Control PC runs Linux for libfranka)
            {"id": "local", "interfaces": ["lo"], "link_protocols": ["tcp"]},
            {"id": "viewer", "cert_common_names": [ROLE_CN["viewer"]]},
            {"id": "commander", "cert_common_names": [ROLE_CN["commander"]]},
        ],
        "policies": [
            {"id": "local", "rules": ["local-all", "local-all-out"], "subjects": ["local"]},
            {"id": "viewer", "rules": read, "subjects": ["viewer"]},
            {"id": "commander", "rules": read + command, "subjects": ["commander"]},
        ],
    }


#: every message kind Zenoh's access control filters
ALL_MESSAGES = ["put", "delete", "declare_subscriber", "query", "declare_queryable", "reply", "liveliness_token",
                "declare_liveliness_subscriber", "liveliness_query"]


# =========================================================================== the configuration
def session_config(listen: list[str] | tuple[str, ...] = (), connect: list[str] | tuple[str, ...] = (), *,
                   mode: str | None = None, tls: TlsFiles | None = None, insecure: bool = False,
                   robot: str | None = None, link_lease_ms: int | None = None,
                   open_timeout_ms: int = OPEN_TIMEOUT_MS, allow_remote: bool = False) -> dict:
    """The Zenoh configuration of a vilc session (a dict for ``zenoh.Config.from_json5(json.dumps(...))``).

    ``mode``: ``peer``, ``client`` or ``router``; None picks ``peer`` for a listening session or one that
    connects to plain loopback endpoints only, and ``client`` for one that connects to another machine
    or over ``tls/`` / ``quic/`` (a router's network endpoint). ``tls``: this machine's certificate folder (mutual TLS; with ``router``
    and ``robot``, the access control of :func:`access_control` is applied). ``insecure`` (or
    ``VILC_ALLOW_REMOTE=1``; ``allow_remote`` is its old name) allows non-loopback endpoints without TLS,
    with a warning. ``link_lease_ms``: Zenoh's link lease [ms] announced to the other side, with
    :data:`KEEP_ALIVE` keep-alives per lease; None keeps Zenoh's default (10 s) in peer mode and uses
    :data:`LINK_LEASE_MS` in client and router modes. ``open_timeout_ms``: how long a client waits for
    its link to open; a client that cannot connect fails at once instead of retrying in the background.
    Raises ``ValueError`` naming the endpoint or setting that is refused."""
    insecure = insecure or allow_remote or insecure_from_env()
    listen, connect = list(listen), list(connect)
    if mode is None:  # a listening session (a server) is a peer; one that connects off this machine or over
        # TLS/QUIC (to a router, then) is a client
        plain_local = all(is_loopback(e) and parse_locator(e).proto not in SECURE_PROTOCOLS for e in connect)
        mode = "peer" if listen or plain_local else "client"
    if mode not in MODES:
        raise ValueError(f"mode {mode!r} is not one of {', '.join(MODES)}")
    if mode == "client" and listen:
        raise ValueError("a client-mode session does not listen; it connects to the router")
    secured = tls is not None
    conf: dict = {
        "mode": mode,
        "listen": {"endpoints": [check_endpoint(e, secured=secured, insecure=insecure) for e in listen]},
        "connect": {"endpoints": [check_endpoint(e, secured=secured, insecure=insecure) for e in connect]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        # Room for bursts on the real-time priority (states, streams) when the network thread is
        # late, and never hold a dropping publisher (the server's loop thread) for more than 50 us.
        "transport": {"link": {"tx": {"queue": {
            "size": {"control": 2, "real_time": 16, "interactive_high": 2, "interactive_low": 2, "data_high": 2,
                     "data": 4, "data_low": 2, "background": 2},
            "congestion_control": {"drop": {"wait_before_drop": 50, "max_wait_before_drop_fragments": 50000}},
        }}}},
    }
    link = conf["transport"]["link"]
    if link_lease_ms is None and mode != "peer":
        link_lease_ms = LINK_LEASE_MS
    if link_lease_ms is not None:
        if not 100 <= int(link_lease_ms) <= 600_000:
            raise ValueError(f"link_lease_ms: {link_lease_ms} is outside [100, 600000] ms")
        link["tx"].update(lease=int(link_lease_ms), keep_alive=KEEP_ALIVE)
    if mode != "peer":  # across machines: a dead peer's full queue must not hold reliable traffic for long
        link["tx"]["queue"]["congestion_control"]["block"] = {"wait_before_close": BLOCK_CLOSE_US}
    if mode == "client":
        # one attempt, bounded: a client pointed at nothing fails in open_timeout_ms, not 10 s later
        conf["connect"].update(timeout_ms=int(open_timeout_ms), exit_on_failure=True)
        conf["transport"]["unicast"] = {"open_timeout": int(open_timeout_ms)}
    if tls is not None:
        link["tls"] = tls_config(tls, listen=bool(listen), connect=bool(connect))
    if mode == "router":
        if tls is not None:
            if robot is None:
                raise ValueError("a router with certificates needs the robot's name for its access control")
            conf["access_control"] = access_control(robot)
        elif not all(is_loopback(e) for e in listen):
            log.warning("INSECURE: a router on the network without certificates applies no access control")
    return conf
