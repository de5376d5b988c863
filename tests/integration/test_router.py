"""The router's mutual TLS and access control on one host (loopback addresses, no root needed); the same on
two hosts is tests/integration/test_two_hosts.py."""

from __future__ import annotations

import time

import numpy as np
import pytest

import vilc.client.link as arm_mod  # the connection: its query timeout
from tests.conftest import JOINT_ATOL
from vilc.client import Arm
from vilc.client.errors import ServerGone, Timeout
from vilc.tools import certs
from vilc.tools.embedded import EmbeddedServer, free_port

TARGET = [0.2, -0.6, 0.1, -2.2, 0.1, 1.7, 0.7]
HOME = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]


@pytest.fixture(scope="module")
def router(tmp_path_factory):
    lab = tmp_path_factory.mktemp("lab")
    certs.make_server(lab, ["127.0.0.1"])
    certs.make_client(lab, "commander", "alice")
    certs.make_client(lab, "viewer", "bob")
    tls = f"tls/127.0.0.1:{free_port()}"
    with EmbeddedServer(clock="lockstep", extra=["--router", "--tls-dir", str(lab / "server"), "--listen", tls]) as server:
        yield server, tls, lab


@pytest.mark.timeout(120)
def test_commander_viewer_and_local_script_through_the_router(router, monkeypatch):
    server, tls, lab = router
    monkeypatch.setattr(arm_mod, "QUERY_TIMEOUT_S", 3.0)
    with Arm(connect=server.endpoint) as local:  # loopback tcp: the Control PC's own scripts
        assert local.goto_joints(HOME, duration=0.5).state == "done"
    with Arm(connect=tls, tls=lab / "commander-alice") as cmd:
        assert cmd.goto_joints(TARGET, duration=0.5).state == "done"
        assert np.abs(cmd.get_joints() - TARGET).max() < JOINT_ATOL
    with Arm(connect=tls, tls=lab / "viewer-bob") as view:
        assert view.info.robot == "panda"
        assert view.history(seconds=0.1)["seq"].size > 0  # reads are open to viewers
        with pytest.raises(Timeout, match=r"no reply on vilc/panda/skill.*CN vilc-viewer.*may be a viewer"):
            view.goto_joints(TARGET, duration=0.5)


@pytest.mark.timeout(60)
def test_a_client_with_another_cas_certificate_cannot_open_a_session(router, tmp_path):
    _, tls, _ = router
    rogue = certs.make_client(tmp_path, "commander", "mallory")
    t0 = time.monotonic()
    with pytest.raises(ServerGone, match="cannot open a Zenoh session"):
        Arm(connect=tls, tls=rogue, timeout=3.0)
    assert time.monotonic() - t0 < 5.0



@pytest.mark.timeout(120)
def test_a_viewer_records_a_commanders_stream_through_the_router(router, tmp_path):
    _, tls, lab = router
    from vilc.client.recording import load

    with Arm(connect=tls, tls=lab / "commander-alice") as cmd, Arm(connect=tls, tls=lab / "viewer-bob") as view:
        path = tmp_path / "viewer.mcap"
        with view.record(path):
            time.sleep(0.3)
            with cmd.start_impedance_stream(timeout_s=1.0) as s:
                T = cmd.get_pose()
                for _ in range(20):
                    s.send(T)
                    time.sleep(0.01)
                sender = s.sender
            time.sleep(0.3)
    rec = load(path)
    mine = rec.stream["seq"][rec.stream["sender"] == sender]
    # stream messages are best effort (dropped rather than queued under load, newest wins): most of them, in order
    assert len(mine) >= 10 and set(mine) <= set(range(1, 21)) and list(mine) == sorted(set(mine)), list(mine)


@pytest.mark.timeout(120)
def test_vilc_router_beside_the_server(tmp_path, monkeypatch):
    """The alternative layout: ``vilc router`` in a process of its own, connected to a plain loopback server."""
    import subprocess
    import sys

    monkeypatch.setattr(arm_mod, "QUERY_TIMEOUT_S", 3.0)
    certs.make_server(tmp_path, ["127.0.0.1"])
    certs.make_client(tmp_path, "commander", "alice")
    certs.make_client(tmp_path, "viewer", "bob")
    tls = f"tls/127.0.0.1:{free_port()}"
    with EmbeddedServer(clock="lockstep") as server:
        router = subprocess.Popen([sys.executable, "-m", "vilc.tools.cli", "router", "--tls-dir", str(tmp_path / "server"),
                                   "--listen", tls, "--connect", server.endpoint], stdout=subprocess.PIPE,
                                  stderr=subprocess.STDOUT, text=True)
        try:
            assert router.stdout.readline().startswith("vilc router ready")
            with Arm(connect=tls, tls=tmp_path / "commander-alice") as cmd:
                assert cmd.goto_joints(TARGET, duration=0.5).state == "done"
            with Arm(connect=tls, tls=tmp_path / "viewer-bob") as view:
                with pytest.raises(Timeout, match="may be a viewer"):
                    view.goto_joints(HOME, duration=0.5)
        finally:
            router.terminate()
            router.wait(10)
        assert router.returncode == 0


def test_vilc_router_refuses_what_it_cannot_serve(tmp_path):
    from vilc.tools import router

    with pytest.raises(ValueError, match="listen"):
        router.router_config(None, [], ["tcp/127.0.0.1:7447"], "panda")
    with pytest.raises(ValueError, match="not on the loopback interface: the router sits beside"):
        router.router_config(None, ["tls/127.0.0.1:7448"], ["tcp/10.0.0.1:7447"], "panda")
    with pytest.raises(ValueError, match="needs the lab's certificates"):
        router.router_config(None, ["tls/10.0.0.1:7448"], ["tcp/127.0.0.1:7447"], "panda")
    certs.make_server(tmp_path, ["10.0.0.1"])
    conf = router.router_config(str(tmp_path / "server"), ["tls/10.0.0.1:7448"], ["tcp/127.0.0.1:7447"], "panda")
    assert conf["mode"] == "router" and conf["access_control"]["default_permission"] == "deny"
    assert conf["connect"]["retry"]["period_max_ms"] == 1000
