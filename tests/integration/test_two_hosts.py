"""Two hosts on one machine (tools/netns.py): the Control PC in namespace A runs ``vilc-server --router`` with
mutual TLS on its veth address; the workstation's scripts run in namespace B (``ip netns exec``) and reach
it only over the veth pair. Nothing leaves the namespaces.

Each client script reports a JSON result (tools/netns.py's RouterLab.python), which the test checks.
"""

from __future__ import annotations

import textwrap

import pytest

from tests.conftest import JOINT_ATOL
from vilc.tools import certs, netns

_WHY = netns.unavailable()
pytestmark = [pytest.mark.skipif(_WHY is not None, reason=f"two network namespaces cannot be made: {_WHY}"),
              pytest.mark.realtime]

TARGET = [0.2, -0.6, 0.1, -2.2, 0.1, 1.7, 0.7]

# every client script starts with this; the query timeout is short so that a dropped command shows in seconds
PRELUDE = """
import time
import numpy as np
import vilc.client.link as arm_mod  # the connection: its query timeout
arm_mod.QUERY_TIMEOUT_S = 3.0
from vilc.client import Arm
from vilc.client.errors import ServerGone, Timeout, VilcError
from vilc.client.stream import ImpedanceStream
out = {}
"""


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """Two hosts, the lab's certificates, a realtime server with its router on host A."""
    with netns.RouterLab(tmp_path_factory.mktemp("lab"), clock="realtime") as lab:
        yield lab
        assert lab.server_alive(), f"the server died; log {lab.server.log_path}"


def client(lab: netns.RouterLab, code: str, side: str = "b") -> dict:
    """Run ``code`` (after PRELUDE) on host ``side`` (B: the workstation); returns its ``out``."""
    return lab.python(PRELUDE + textwrap.dedent(code) + "\nresult(out)\n", side=side)


@pytest.mark.timeout(180)
@pytest.mark.parametrize("proto", ["tls", "quic"])
def test_a_commander_moves_the_arm_over_mutual_tls(lab, proto):
    out = client(lab, f"""
        with Arm("panda", connect={lab.endpoint(proto)!r}, tls={str(lab.tls_dir('commander-alice'))!r}) as arm:
            r = arm.goto_joints({TARGET!r}, duration=1.0)
            out["state"] = r.state
            out["err"] = float(np.abs(arm.get_joints() - {TARGET!r}).max())
            out["backend"] = arm.info.backend
    """)
    assert out["state"] == "done", out
    assert out["err"] < JOINT_ATOL, out
    assert out["backend"] == "mujoco"


@pytest.mark.timeout(180)
def test_a_second_commander_is_refused_while_the_first_holds_the_lease(lab):
    """Two commanders on the workstation (two sessions, over TLS and over QUIC, the same role): the second is
    refused by the server's lease, naming the first, until the first closes its Arm."""
    out = client(lab, f"""
        from vilc.client.errors import NotInControl
        first = Arm("panda", connect={lab.endpoint('tls')!r}, tls={str(lab.tls_dir('commander-alice'))!r})
        second = Arm("panda", connect={lab.endpoint('quic')!r}, tls={str(lab.tls_dir('commander-alice'))!r})
        sid = first.goto_joints({TARGET!r}, duration=2.0, block=False)
        try:
            second.goto_joints({TARGET!r}, duration=1.0)
            out["refused"] = ""
        except NotInControl as exc:
            out["refused"] = str(exc)
        out["first_id"] = first.transport.client_id
        out["first_state"] = first.wait_for_skill(timeout=30.0, skill_id=sid).state
        first.close()
        out["second_after_close"] = second.goto_joints({TARGET!r}, duration=0.5).state
        second.close()
    """)
    assert out["first_id"] in out["refused"] and "take_control(force=True)" in out["refused"], out
    assert out["first_state"] == "done", out  # the refusal did not disturb the holder's move
    assert out["second_after_close"] == "done", out


@pytest.mark.timeout(180)
def test_a_script_on_the_control_pc_itself_keeps_full_rights_on_loopback(lab):
    out = client(lab, f"""
        with Arm("panda", connect={lab.local_endpoint!r}) as arm:
            out["state"] = arm.goto_joints({TARGET!r}, duration=0.5).state
            out["history"] = int(arm.history(seconds=0.2)["seq"].size)
    """, side="a")
    assert out["state"] == "done" and out["history"] > 100, out


@pytest.mark.timeout(180)
def test_a_client_without_a_valid_certificate_cannot_open_a_session(lab):
    rogue = certs.make_client(lab.folder / "rogue", "commander", "mallory", force=True)  # the right CN, another CA
    out = client(lab, f"""
        import json as _json, zenoh
        from vilc.protocol import session
        ep = {lab.endpoint()!r}
        try:  # vilc's client does not even try a network endpoint without a certificate
            Arm("panda", connect=ep)
            out["client-side check"] = "opened"
        except ValueError as exc:
            out["client-side check"] = str(exc)
        # a Zenoh client that tries anyway: TLS with the lab's CA (it trusts the server) but no certificate of its own
        conf = session.session_config(connect=[ep], mode="client", insecure=True)
        conf["transport"]["link"]["tls"] = {{"root_ca_certificate": {str(lab.folder / 'ca.pem')!r}}}
        t0 = time.monotonic()
        try:
            zenoh.open(zenoh.Config.from_json5(_json.dumps(conf))).close()
            out["raw"] = ["opened", time.monotonic() - t0]
        except zenoh.ZError as exc:
            out["raw"] = ["refused", time.monotonic() - t0]
        cases = {{"another CA's certificate": ({lab.endpoint()!r}, {str(rogue)!r}, False),
                 "plain tcp, insecure": ({lab.endpoint('tcp')!r}, None, True)}}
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
        assert elapsed < 6.0, (name, elapsed)  # the session fails to open at once (1.5 s), not after a query timeout
        assert "cannot open a Zenoh session" in message, (name, message)


@pytest.mark.timeout(180)
def test_a_viewer_reads_state_but_its_commands_are_dropped(lab):
    out = client(lab, f"""
        ep = {lab.endpoint()!r}
        cmd = Arm("panda", connect=ep, tls={str(lab.tls_dir('commander-alice'))!r})
        view = Arm("panda", connect=ep, tls={str(lab.tls_dir('viewer-bob'))!r})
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
        # lease tokens: a commander's reaches the viewer; a viewer's is dropped by the router
        seen = {{"cmd": [], "view": []}}
        lease = cmd.keys.lease
        for who, arm in (("cmd", cmd), ("view", view)):
            arm.transport.session.liveliness().declare_subscriber(  # history: also tokens declared before it
                lease + "/**", lambda sample, who=who: seen[who].append(str(sample.key_expr)), history=True)
        tokens = [cmd.transport.session.liveliness().declare_token(lease + "/alice"),
                  view.transport.session.liveliness().declare_token(lease + "/bob")]
        time.sleep(1.0)
        out["tokens_seen_by_commander"] = seen["cmd"]
        out["tokens_seen_by_viewer"] = seen["view"]
        for t in tokens:
            t.undeclare()
        view.close(); cmd.close()
    """)
    assert out["viewer_states"] > 100, out  # 1 kHz state, through the router
    assert out["viewer_backend"] == "mujoco"
    assert out["viewer_skill"].startswith("no reply on vilc/panda/skill"), out
    assert "vilc-viewer" in out["viewer_skill"] and "may be a viewer" in out["viewer_skill"], out
    assert abs(out["dz_viewer"]) < 0.002, out
    assert out["dz_commander"] < -0.03, out
    assert "vilc/panda/lease/alice" in out["tokens_seen_by_viewer"], out  # (its own it sees inside its session)
    assert "vilc/panda/lease/bob" not in out["tokens_seen_by_commander"], out


@pytest.mark.timeout(180)
@pytest.mark.parametrize("fault", ["cut", "silence"])
def test_the_link_can_be_cut_or_silenced_and_restored(lab, fault):
    """``cut``: the veth link goes down; ``silence``: the link stays up but host A's packets go nowhere."""
    hosts = lab.hosts
    code = f"""
        t0 = time.monotonic()
        try:
            with Arm("panda", connect={lab.endpoint()!r}, tls={str(lab.tls_dir('commander-alice'))!r}, timeout=3.0) as arm:
                out["opened"] = True
                out["state"] = arm.goto_joints({TARGET!r}, duration=0.5).state
        except VilcError as exc:
            out["opened"] = False
            out["error"] = f"{{type(exc).__name__}}: {{exc}}"
        out["elapsed"] = time.monotonic() - t0
    """
    (hosts.cut if fault == "cut" else hosts.silence)()
    try:
        assert hosts.link_up("b") is (fault == "silence")
        broken = client(lab, code)
    finally:
        (hosts.restore if fault == "cut" else hosts.unsilence)()
    assert broken["opened"] is False and broken["error"].startswith("ServerGone"), broken
    assert broken["elapsed"] < 6.0, broken
    back = client(lab, code)
    assert back["opened"] is True and back["state"] == "done", back


@pytest.mark.timeout(240)
@pytest.mark.parametrize("fault", ["cut", "silence"])
def test_when_the_commanders_link_fails_the_arm_holds_the_client_raises_and_both_recover(lab, fault):
    """The commander on host B moves the arm; its cable is cut (or its host goes silent): the server stops the
    skill and holds the arm, the commander's blocked call raises ServerGone, and once the link is back the
    same session reconnects and commands again (the next trial's move)."""
    from vilc.tools.faults import link_faults

    out = link_faults(lab, trials=2, fault=fault)
    # Zenoh's link lease is 1 s on both sides: ≈1.0-1.3 s here; bounds with room for a loaded CI machine
    # (`vilc bench faults` measures p50 and max)
    assert max(out["server"]) < 3.0 and max(out["client"]) < 3.5, out
    assert min(out["server"]) > 0.5, out  # it took the lease's expiry, not something else
    assert all(d.startswith("stopped: the commander") and "is gone" in d for d in out["details"]), out
    assert max(out["dq_after"]) < 0.05, out  # rad/s: holding 0.5 s after the stop
    assert max(out["reconnect"]) < 10.0, out
