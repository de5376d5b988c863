"""``vilc router``: the Control PC's Zenoh router as a process of its own, beside ``vilc-server``.

    vilc-server --listen tcp/127.0.0.1:7447 ...                    # unchanged: loopback only
    vilc router --tls-dir lab-certs/server --listen tls/10.0.0.1:7447 --connect tcp/127.0.0.1:7447

The primary deployment is ``vilc-server --router`` (the server's own session is the router; see
:func:`vilc.server.handlers.server_session_config`): one process to start. This one is the alternative
for many viewers. Behind a router of its own, the server publishes each state to one face (the
router's) and not to every workstation's, so the loop thread's cost of a put does not grow with the
number of viewers. Measured (min / p50): 14 / 66 µs with 8 TLS viewers on the server's own router,
3.7 / 21 µs behind this one, 2.1 / 10 µs with none. The fan-out and the encryption run in this process (``vilc bench router`` measures
both). It applies the same mutual TLS, access control and link lease. It connects to the server's
loopback endpoint and keeps retrying, so the two can start in either order and the server can
restart. Scripts on the Control PC connect to the server directly, as before.
"""

from __future__ import annotations

import json
import logging
import signal
import sys
import threading

from vilc.protocol import session


def router_config(tls_dir: str | None, listen: list[str], connect: list[str], robot: str, insecure: bool = False,
                  link_lease_ms: int | None = None) -> dict:
    """The router's Zenoh configuration: ``listen`` (network endpoints), ``connect`` (the server's
    loopback endpoint); with ``tls_dir``, mutual TLS and the roles' access control for ``robot``."""
    if not listen:
        raise ValueError("listen: give the network endpoint the workstations connect to (tls/ADDR:PORT)")
    if not connect:
        raise ValueError("connect: give the server's loopback endpoint (tcp/127.0.0.1:7447)")
    for e in connect:
        if not session.is_loopback(e):
            raise ValueError(f"connect: {e!r} is not on the loopback interface: the router sits beside the "
                             "server on the Control PC")
    tls = session.TlsFiles.from_dir(tls_dir) if tls_dir else None
    conf = session.session_config(listen=listen, connect=connect, mode="router", tls=tls, insecure=insecure,
                                  robot=robot, link_lease_ms=link_lease_ms)
    # a server that (re)starts is joined within a second, not after Zenoh's default back-off of up to 4 s
    conf["connect"]["retry"] = {"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}
    return conf


def run(tls_dir: str | None, listen: list[str], connect: list[str], robot: str, insecure: bool,
        link_lease_ms: int | None) -> int:
    """The ``vilc router`` command: serve until SIGINT / SIGTERM. Returns the exit code."""
    import zenoh

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s: %(message)s")
    try:
        conf = router_config(tls_dir, listen, connect, robot, insecure, link_lease_ms)
    except ValueError as exc:
        print(f"vilc router: {exc}", file=sys.stderr)
        return 2
    zenoh.init_log_from_env_or("error")
    try:
        s = zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))
    except zenoh.ZError as exc:
        print(f"vilc router: cannot open the router: {exc}", file=sys.stderr)
        return 1
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    acl = "mutual TLS, access control by role" if tls_dir else "NO TLS, NO access control"
    print(f"vilc router ready: {', '.join(listen)} ({acl}) → server at {', '.join(connect)}", flush=True)
    while not stop.wait(0.5):
        pass
    s.close()
    return 0
