"""One commander at a time: the lease, and what happens when a client or the server dies (one host).

Each client that commands here is a process of its own (a second Arm in the same process shares the
process's identity and its lease, as a script's Arm and Sim must). They are killed by their own PIDs.
"""

from __future__ import annotations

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

HOME = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]
AWAY = [0.4, -0.6, 0.2, -2.1, 0.1, 1.7, 0.6]
HOLD_WITHIN_S = 0.5  # the bound: joint velocity below HOLD_DQ this long after the commander died
HOLD_DQ = 0.05  # rad/s

# A commanding client in a process of its own: it starts a slow move (or a stream), says so, then waits
# to be killed.
COMMANDER = """
import sys, time
import numpy as np
from vilc.client import Arm
arm = Arm(connect=sys.argv[1])
if sys.argv[2] == "goto":
    sid = arm.goto_joints(%r, duration=5.0, block=False)
else:
    s = arm.start_impedance_stream(stiffness=[800] * 3 + [50] * 3, timeout_s=30.0)
    sid = s.skill_id
    T = arm.get_pose()
    for i in range(100000):  # drift the target sideways at 5 cm/s, at 100 Hz
        T[1, 3] += 0.0005
        s.send(T)
        if i == 20:
            print(sid, arm.transport.client_id, flush=True)
        time.sleep(0.01)
print(sid, arm.transport.client_id, flush=True)
time.sleep(120)
""" % (AWAY,)


def start_commander(endpoint: str, mode: str) -> tuple[subprocess.Popen, int, str]:
    proc = subprocess.Popen([sys.executable, "-c", COMMANDER, endpoint, mode], stdout=subprocess.PIPE, text=True)
    line = proc.stdout.readline().split()
    assert len(line) == 2, f"the commander did not start (exit {proc.poll()})"
    return proc, int(line[0]), line[1]


def kill(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=10)


@pytest.fixture
def realtime_server():
    with EmbeddedServer(clock="realtime") as server:
        yield server


def _wait(pred, timeout: float, what: str) -> float:
    t0 = time.monotonic()
    while not pred():
        if time.monotonic() - t0 > timeout:
            raise AssertionError(f"{what} did not happen within {timeout} s")
        time.sleep(0.001)
    return time.monotonic() - t0


@pytest.mark.timeout(120)
@pytest.mark.realtime
@pytest.mark.parametrize("mode", ["goto", "stream"])
def test_a_killed_commander_leaves_the_arm_holding_and_the_lease_free(realtime_server, mode):
    server = realtime_server
    proc, skill_id, holder = start_commander(server.endpoint, mode)
    try:
        with Arm(connect=server.endpoint) as watcher:
            # a second client may read but not command while the first holds the lease
            assert watcher.state.skill_id == skill_id
            with pytest.raises(NotInControl, match=rf"pid {proc.pid}\b.*take_control\(force=True\)"):
                watcher.goto_joints(HOME, duration=1.0)
            assert len(watcher.history(seconds=0.5)["seq"]) > 100
            _wait(lambda: np.abs(watcher.state.dq).max() > 2 * HOLD_DQ, 3.0, "the commander's skill moving the arm")

            killed_at = time.time()
            kill(proc)
            took = _wait(lambda: watcher.skill_result(skill_id) is not None and watcher.skill_result(skill_id).finished,
                         5.0, "the dead commander's skill ending")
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
    finally:
        kill(proc)


@pytest.mark.timeout(120)
def test_take_control_with_force_stops_the_holders_skill_and_refuses_it_after(lockstep_server):
    server = lockstep_server(clock="realtime")
    proc, skill_id, holder = start_commander(server.endpoint, "goto")
    try:
        with Arm(connect=server.endpoint) as operator:
            with pytest.raises(NotInControl, match=holder):
                operator.take_control()
            operator.take_control(force=True)
            _wait(lambda: operator.skill_result(skill_id) is not None and operator.skill_result(skill_id).finished,
                  5.0, "the previous holder's skill ending")
            assert "took control from" in operator.skill_result(skill_id).detail
            _wait(lambda: operator.lease is not None and operator.lease.event == lease_pb2.LEASE_TAKEN_OVER, 5.0,
                  "the lease status")
            assert operator.lease.previous.client_id == holder and operator.in_control
            assert operator.goto_joints(HOME, duration=1.0).state == "done"
    finally:
        kill(proc)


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
    server = EmbeddedServer(clock="realtime")
    try:
        arm = Arm(connect=server.endpoint)
        arm.goto_joints(AWAY, duration=20.0, block=False)
        t_kill = [0.0]

        def killer():
            time.sleep(0.5)
            t_kill[0] = time.monotonic()
            server.proc.send_signal(signal.SIGKILL)

        import threading

        threading.Thread(target=killer, daemon=True).start()
        with pytest.raises(ServerGone, match="stopped answering"):
            arm.wait_for_skill(timeout=30.0)
        assert time.monotonic() - t_kill[0] < 1.0
        arm.close()
    finally:
        server.stop()


def test_an_arm_pointed_at_nothing_fails_within_2_s():
    t0 = time.monotonic()
    with pytest.raises(ServerGone, match="nothing answers there.*wait=True"):
        Arm(connect="tcp/127.0.0.1:9")
    assert time.monotonic() - t0 <= 2.3  # 2 s and the session's own teardown
