"""What the server's transport is wired to: the daemon's handler of each key (:class:`Handlers`) and
the server's Zenoh configuration (no Zenoh here: :mod:`.transport` opens the session)."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

from vilc.protocol import keys as keys_mod
from vilc.protocol import session as session_mod
from vilc.server.config import NetworkConfig
from vilc.server.errors import Refusal

#: how a handler that answers later (sim, robot) answers: the reply's bytes, or a Refusal, which the
#: transport sends as an error reply (the one shape of every refusal)
Reply = Callable[[bytes | Refusal], None]


@dataclass
class Handlers:
    """What the daemon does with each request. A query's handler returns the reply's bytes or raises
    :class:`~vilc.server.errors.Refusal` (sent as an error reply carrying a ``Refusal``); ``sim`` and
    ``robot`` answer later through the :data:`Reply` they are given.

    The commanding handlers also get the sender's client id (the attachment of its message; None when
    it sent none or not a valid one), which the daemon checks against the commander lease.
    """

    skill: Callable[[bytes, str | None], bytes]
    stream: Callable[[bytes, str | None], None]
    history: Callable[[bytes, bytes], Iterable[bytes]]  # (payload, sender) → one reply per item
    info: Callable[[], bytes]
    sim: Callable[[str, bytes, Reply, str | None], None]
    lease: Callable[[bytes, str | None], bytes]  # take / release the commander lease
    token: Callable[[str, bool], None]  # a lease token (client id) appeared / went away
    link_gone: Callable[[str], None]  # the last link to a Zenoh session (its zid) closed
    robot: Callable[[bytes, Reply, str | None], None] | None = None  # recover, gripper (replies later)


def server_session_config(keys: keys_mod.Keys, listen: str, network: NetworkConfig | None = None) -> dict[str, Any]:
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
