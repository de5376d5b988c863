"""One commander at a time: the lease, and what happens when a client or the server dies (one host).

Each client that commands here is a process of its own (a second Arm in the same process shares the
process's identity and its lease, as a script's Arm and Sim must). They are killed by their own PIDs.
"""

from __future__ import annotations

import logging
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from vilc.client import Arm
from vilc.client.errors import NotInControl, ServerGone
from vilc.protocol import lease_pb2
from vilc.tools.embedded import EmbeddedServer
from vilc.tools.faults import AWAY, HOME, Commander, server_killed, skill_ended
from vilc.tools.faults import wait_until as _wait

HOLD_WITHIN_S = 0.5  # the bound: joint velocity below HOLD_DQ this long after the commander died
HOLD_DQ = 0.05  # rad/s


@pytest.fixture
def realtime_server():
    with EmbeddedServer(clock="realtime") as server:
        yield server


@pytest.mark.timeout(120)
@pytest.mark.realtime
@pytest.mark.parametrize("mode", ["goto", "stream"])
def test_a_killed_commander_leaves_the_arm_holding_and_the_lease_free(realtime_server, mode):
    server = realtime_server
    with Commander(server.endpoint, mode) as proc, Arm(connect=server.endpoint) as watcher:
        skill_id, holder = proc.skill_id, proc.client_id
        # a second client may read but not command while the first holds the lease
        assert watcher.state.skill_id == skill_id
        with pytest.raises(NotInControl, match=rf"pid {proc.pid}\b.*take_control\(force=True\)"):
            watcher.goto_joints(HOME, duration=1.0)
        assert len(watcher.history(seconds=0.5)["seq"]) > 100
        _wait(lambda: np.abs(watcher.state.dq).max() > 2 * HOLD_DQ, 3.0, "the commander's skill moving the arm")

        killed_at = time.time()
        proc.kill()
        took = _wait(skill_ended(watcher, skill_id), 5.0, "the dead commander's skill ending")
        result = watcher.skill_result(skill_id)
        assert result.state == "stopped" and "is gone" in result.detail and holder in result.detail
        assert took < HOLD_WITHIN_S
        time.sleep(HOLD_WITHIN_S + 0.2)
        h = watcher.history(seconds=1.5)
        after = h["wall_time"] >= killed_at + HOLD_WITHIN_S
        assert after.sum() > 100
        assert np.abs(h["dq"][after]).max() < HOLD_DQ, "the arm still moves 0.5 s after its commander died"
        assert (h["skill_id"][after] == 0).all()  # the idle hold commands it: never uncommanded
        # the lease is free: this client commands now
        assert watcher.goto_joints(HOME, duration=1.0).state == "done"
        assert watcher.in_control


@pytest.mark.timeout(120)
def test_take_control_with_force_stops_the_holders_skill_and_hands_over(lockstep_server):
    server = lockstep_server(clock="realtime")
    with Commander(server.endpoint, "goto") as proc, Arm(connect=server.endpoint) as operator:
        skill_id, holder = proc.skill_id, proc.client_id
        with pytest.raises(NotInControl, match=holder):
            operator.take_control()
        operator.take_control(force=True)
        _wait(skill_ended(operator, skill_id), 5.0, "the previous holder's skill ending")
        assert "took control from" in operator.skill_result(skill_id).detail
        _wait(lambda: operator.lease is not None and operator.lease.event == lease_pb2.LEASE_TAKEN_OVER, 5.0,
              "the lease status")
        assert operator.lease.previous.client_id == holder and operator.in_control
        assert operator.goto_joints(HOME, duration=1.0).state == "done"


@pytest.mark.timeout(120)
def test_close_gives_the_lease_back_at_once(lockstep_server):
    server = lockstep_server()
    first = Arm(connect=server.endpoint)
    first.goto_joints(AWAY, duration=0.5)
    assert first.in_control
    first.close()
    script = ("import sys\nfrom vilc.client import Arm\nwith Arm(connect=sys.argv[1]) as a:\n"
              f"    print(a.goto_joints({HOME!r}, duration=0.5).state)\n")
    out = subprocess.run([sys.executable, "-c", script, server.endpoint], capture_output=True, text=True, timeout=60)
    assert out.stdout.strip() == "done", out.stderr[-2000:]


@pytest.mark.timeout(60)
def test_a_blocked_call_raises_server_gone_soon_after_the_server_is_killed():
    assert server_killed() < 1.0  # a sanity bound; `vilc bench faults` measures it (tens of ms)


def test_an_arm_pointed_at_nothing_fails_within_2_s():
    t0 = time.monotonic()
    with pytest.raises(ServerGone, match="nothing answers there.*wait=True"):
        Arm(connect="tcp/127.0.0.1:9")
    assert time.monotonic() - t0 <= 2.3  # 2 s and the session's own teardown


@pytest.mark.timeout(120)
def test_an_arm_reconnects_to_a_restarted_server_says_so_and_commands_again(caplog):
    caplog.set_level(logging.WARNING, logger="vilc.client")
    first = EmbeddedServer(clock="lockstep")
    with Arm(connect=first.endpoint) as arm:
        arm.goto_joints(AWAY, duration=0.5)
        first.proc.send_signal(signal.SIGKILL)
        first.stop()
        _wait(lambda: not arm._alive, 5.0, "the client noticing the server's death")
        assert "is gone" in caplog.text
        args = [sys.executable, "-m", "vilc.server.daemon", "--clock", "lockstep", "--listen", first.endpoint,
                "--log-level", "warning"]
        restarted_at = time.time()
        second = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            _wait(lambda: arm._alive, 60.0, "the client reconnecting", poll_s=0.05)
            assert "is back; reconnected" in caplog.text
            assert arm.goto_joints(HOME, duration=0.5).state == "done"  # the new server grants the lease again
            assert arm.state.wall_time > restarted_at and arm.in_control  # the state is the new server's
            assert np.abs(arm.get_joints() - HOME).max() < 1e-3
        finally:
            second.send_signal(signal.SIGTERM)
            second.wait(timeout=10)


@pytest.mark.timeout(120)
@pytest.mark.realtime
def test_with_on_loss_finish_a_dead_commanders_move_runs_to_its_end(lockstep_server):
    server = lockstep_server(clock="realtime", extra=["--set", "lease.on_loss=finish"])
    with Commander(server.endpoint, "goto") as proc, Arm(connect=server.endpoint) as watcher:
        proc.kill()
        _wait(skill_ended(watcher, proc.skill_id), 15.0, "the move ending")
        assert watcher.skill_result(proc.skill_id).state == "done"
        assert np.abs(watcher.get_joints() - AWAY).max() < 1e-3


def test_an_embedded_servers_log_and_exit_code_outlive_it(tmp_path):
    """What a failing test reports after the server stopped: its exit code and its log (the file is
    closed by then, and reading it must not raise)."""
    server = EmbeddedServer(clock="lockstep", log_path=tmp_path / "server.log")
    assert server.stop() == 0 and server.proc.returncode == 0
    assert "vilc-server ready" in server.log() and server.log() == (tmp_path / "server.log").read_text()
