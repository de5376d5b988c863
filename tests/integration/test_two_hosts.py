"""Two hosts on one machine (tools/netns.py): the Control PC in namespace A runs ``vilc-server --router`` with
mutual TLS on its veth address; the workstation's scripts run in namespace B (``ip netns exec``) and reach
it only over the veth pair. Nothing leaves the namespaces.

Each client script prints one JSON line, which the test reads and checks.
"""

from __future__ import annotations

import json
import sys
import textwrap
import time

import pytest

from tests.conftest import JOINT_ATOL
from vilc.tools import certs, netns

_WHY = netns.unavailable()
pytestmark = [pytest.mark.skipif(_WHY is not None, reason=f"two network namespaces cannot be made: {_WHY}"),
              pytest.mark.realtime]

PORT = 7447
TARGET = [0.2, -0.6, 0.1, -2.2, 0.1, 1.7, 0.7]

# every client script starts with this: results go out as one JSON line; the query timeout is short so
# that a dropped command shows within seconds
PRELUDE = """
import json, sys, time
import numpy as np
import vilc.client.arm as arm_mod
arm_mod.QUERY_TIMEOUT_S = 3.0
from vilc.client import Arm
from vilc.client.errors import ServerGone, Timeout, VilcError
from vilc.client.stream import ImpedanceStream
out = {}
def done():
    print("RESULT " + json.dumps(out), flush=True)
"""


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """Two hosts, the lab's certificates (server SAN = host A's address), a realtime server with its router on A."""
    folder = tmp_path_factory.mktemp("lab")
    with netns.TwoHosts(log_dir=folder) as hosts:
        certs.make_server(folder, [hosts.addr_a])
        certs.make_client(folder, "commander", "alice")
        certs.make_client(folder, "viewer", "bob")
        rogue = folder / "rogue"
        certs.make_client(rogue, "commander", "mallory")  # the right CN, but signed by another CA
        server = hosts.popen("a", [sys.executable, "-m", "vilc.server.daemon", "--router", "--tls-dir",
                                   str(folder / "server"), "--listen", f"tcp/127.0.0.1:{PORT}", "--listen",
                                   f"tls/{hosts.addr_a}:{PORT}", "--listen", f"quic/{hosts.addr_a}:{PORT + 1}",
                                   "--clock", "realtime", "--log-level", "warning"],
                             log_name="vilc-server")
        hosts.wait_for_line(server, "vilc-server ready", timeout=90)
        yield hosts, folder, server
        assert server.poll() is None, f"the server died; log {server.log_path}"


def client(hosts: netns.TwoHosts, code: str, timeout: float = 90, env: dict | None = None, side: str = "b") -> dict:
    """Run ``code`` (after PRELUDE) in namespace ``side`` (B: the workstation); returns its RESULT."""
    proc = hosts.run(side, [sys.executable, "-c", PRELUDE + textwrap.dedent(code) + "\ndone()\n"], timeout=timeout,
                     env={"VILC_TLS_DIR": "", **(env or {})})
    for line in proc.stdout.splitlines():
        if line.startswith("RESULT "):
            return json.loads(line[len("RESULT "):])
    raise AssertionError(f"the client printed no result (exit {proc.returncode});\nstdout:\n{proc.stdout[-3000:]}\n"
                         f"stderr:\n{proc.stderr[-3000:]}")


def endpoint(hosts: netns.TwoHosts, proto: str = "tls") -> str:
    return f"{proto}/{hosts.addr_a}:{PORT + 1 if proto == 'quic' else PORT}"


@pytest.mark.timeout(180)
@pytest.mark.parametrize("proto", ["tls", "quic"])
def test_a_commander_moves_the_arm_over_mutual_tls(lab, proto):
    hosts, folder, _ = lab
    out = client(hosts, f"""
        with Arm("panda", connect={endpoint(hosts, proto)!r}, tls={str(folder / 'commander-alice')!r}) as arm:
            r = arm.goto_joints({TARGET!r}, duration=1.0)
            out["state"] = r.state
            out["err"] = float(np.abs(arm.get_joints() - {TARGET!r}).max())
            out["backend"] = arm.info.backend
    """)
    assert out["state"] == "done", out
    assert out["err"] < JOINT_ATOL, out
    assert out["backend"] == "mujoco"


@pytest.mark.timeout(180)
def test_a_script_on_the_control_pc_itself_keeps_full_rights_on_loopback(lab):
    hosts, _, _ = lab
    out = client(hosts, f"""
        with Arm("panda", connect="tcp/127.0.0.1:{PORT}") as arm:
            out["state"] = arm.goto_joints({TARGET!r}, duration=0.5).state
            out["history"] = int(arm.history(seconds=0.2)["seq"].size)
    """, side="a")
    assert out["state"] == "done" and out["history"] > 100, out


@pytest.mark.timeout(180)
def test_a_client_without_a_valid_certificate_cannot_open_a_session(lab):
    hosts, folder, _ = lab
    out = client(hosts, f"""
        import json as _json, zenoh
        from vilc.protocol import session
        ep = {endpoint(hosts)!r}
        try:  # vilc's client does not even try a network endpoint without a certificate
            Arm("panda", connect=ep)
            out["client-side check"] = "opened"
        except ValueError as exc:
            out["client-side check"] = str(exc)
        # a Zenoh client that tries anyway: TLS with the lab's CA (it trusts the server) but no certificate of its own
        conf = session.session_config(connect=[ep], mode="client", insecure=True)
        conf["transport"]["link"]["tls"] = {{"root_ca_certificate": {str(folder / 'ca.pem')!r}}}
        t0 = time.monotonic()
        try:
            zenoh.open(zenoh.Config.from_json5(_json.dumps(conf))).close()
            out["raw"] = ["opened", time.monotonic() - t0]
        except zenoh.ZError as exc:
            out["raw"] = ["refused", time.monotonic() - t0]
        cases = {{"another CA's certificate": ({endpoint(hosts)!r}, {str(folder / 'rogue' / 'commander-mallory')!r}, False),
                 "plain tcp, insecure": ({endpoint(hosts, 'tcp')!r}, None, True)}}
        for name, (ep, tls, insecure) in cases.items():
            t0 = time.monotonic()
            try:
                Arm("panda", connect=ep, tls=tls, insecure=insecure, timeout=3.0).close()
                out[name] = ["opened", time.monotonic() - t0, ""]
            except VilcError as exc:
                out[name] = [type(exc).__name__, time.monotonic() - t0, str(exc)]
    """)
    assert "needs the lab's certificates" in out.pop("client-side check")
    assert out.pop("raw")[0] == "refused"
    for name, (what, elapsed, message) in out.items():
        assert what == "ServerGone", (name, what, message)
        assert elapsed < 6.0, (name, elapsed)  # the session fails to open at once (2 s), not after a query timeout
        assert "cannot open a Zenoh session" in message, (name, message)


@pytest.mark.timeout(180)
def test_a_viewer_reads_state_but_its_commands_are_dropped(lab):
    hosts, folder, _ = lab
    out = client(hosts, f"""
        ep = {endpoint(hosts)!r}
        cmd = Arm("panda", connect=ep, tls={str(folder / 'commander-alice')!r})
        view = Arm("panda", connect=ep, tls={str(folder / 'viewer-bob')!r})
        s0 = view.state.seq
        time.sleep(0.5)
        out["viewer_states"] = view.state.seq - s0
        out["viewer_backend"] = view.info.backend
        try:
            view.goto_joints({TARGET!r}, duration=1.0)
            out["viewer_skill"] = "accepted"
        except Timeout as exc:
            out["viewer_skill"] = str(exc)
        # the commander's stream is running; the viewer sends targets into it 5 cm lower: dropped
        T0 = cmd.get_pose()
        T1 = T0.copy(); T1[2, 3] -= 0.05
        s = cmd.start_impedance_stream(timeout_s=3.0)
        s.send(T0)
        time.sleep(0.3)
        vs = ImpedanceStream(view, s.skill_id)
        for _ in range(100):
            vs.send(T1)
            time.sleep(0.01)
        out["dz_viewer"] = float(cmd.get_pose()[2, 3] - T0[2, 3])
        # the same targets from the commander move the arm (the test can see a stream that works)
        for _ in range(150):
            s.send(T1)
            time.sleep(0.01)
        out["dz_commander"] = float(cmd.get_pose()[2, 3] - T0[2, 3])
        s.close()
        view.close(); cmd.close()
    """)
    assert out["viewer_states"] > 100, out  # 1 kHz state, through the router
    assert out["viewer_backend"] == "mujoco"
    assert out["viewer_skill"].startswith("no reply on vilc/panda/skill"), out
    assert "vilc-viewer" in out["viewer_skill"] and "may be a viewer" in out["viewer_skill"], out
    assert abs(out["dz_viewer"]) < 0.002, out
    assert out["dz_commander"] < -0.03, out


@pytest.mark.timeout(180)
def test_the_link_can_be_cut_and_restored(lab):
    hosts, folder, _ = lab
    code = f"""
        t0 = time.monotonic()
        try:
            with Arm("panda", connect={endpoint(hosts)!r}, tls={str(folder / 'commander-alice')!r}, timeout=3.0) as arm:
                out["opened"] = True
                out["state"] = arm.goto_joints({TARGET!r}, duration=0.5).state
        except VilcError as exc:
            out["opened"] = False
            out["error"] = f"{{type(exc).__name__}}: {{exc}}"
        out["elapsed"] = time.monotonic() - t0
    """
    hosts.cut()
    try:
        assert not hosts.link_up("b")
        cut = client(hosts, code)
    finally:
        hosts.restore()
    assert cut["opened"] is False and cut["error"].startswith("ServerGone"), cut
    assert cut["elapsed"] < 6.0, cut
    back = client(hosts, code)
    assert back["opened"] is True and back["state"] == "done", back
