"""``vilc-server --viewer``: MuJoCo's window is synced between ticks at most 60 times a second, and a
server without a display says so and runs."""

from __future__ import annotations

import os
import time

import pytest

from vilc.server.passive_viewer import MAX_RATE_HZ, PassiveViewer


class FakeHandle:
    def __init__(self) -> None:
        self.syncs = 0
        self.running = True

    def is_running(self) -> bool:
        return self.running

    def sync(self) -> None:
        self.syncs += 1

    def close(self) -> None:
        self.running = False


def test_sync_at_most_60_hz_however_often_the_loop_asks():
    h = FakeHandle()
    v = PassiveViewer(h, rate_hz=1000.0)  # asked for more: a screen shows no more than 60
    t_end = time.perf_counter() + 0.5
    calls = 0
    while time.perf_counter() < t_end:
        v.maybe_sync()  # the loop calls it once between every two ticks (here: as fast as it can)
        calls += 1
    assert calls > 1000
    assert 1 <= h.syncs <= 0.5 * MAX_RATE_HZ + 1


def test_a_closed_window_is_no_longer_synced():
    h = FakeHandle()
    v = PassiveViewer(h)
    v.maybe_sync()
    h.running = False  # the user closed it
    v._next = 0
    v.maybe_sync()
    assert v.closed and h.syncs == 1


def test_without_a_display_the_server_says_so_and_runs(lockstep_server, monkeypatch):
    from vilc.client import Arm

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    server = lockstep_server(extra=["--viewer", "--log-level", "info"])
    with Arm(connect=server.endpoint) as arm:
        arm.goto_joints([0.2, -0.6, 0.0, -2.2, 0.0, 1.6, 0.8], duration=0.5)
        assert arm.get_joints()[0] == pytest.approx(0.2, abs=1e-3)
    assert "--viewer: no display here" in server.log()
    assert server.alive()


def test_with_a_display_the_window_opens_and_the_server_runs(lockstep_server, monkeypatch):
    """On a virtual display (Xvfb, started and stopped here by its PID): MuJoCo's window opens and the
    loop runs on with it, syncing it between ticks."""
    import shutil
    import subprocess

    from vilc.client import Arm

    xvfb = shutil.which("Xvfb")
    assert xvfb, "this test needs Xvfb (Debian's xvfb package; .ci/run installs it)"
    display = f":{100 + os.getpid() % 800}"
    proc = subprocess.Popen([xvfb, display, "-screen", "0", "1024x768x24", "-nolisten", "tcp"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        time.sleep(1.0)
        assert proc.poll() is None, "Xvfb did not start"
        monkeypatch.setenv("DISPLAY", display)
        server = lockstep_server(extra=["--viewer", "--log-level", "info"])
        with Arm(connect=server.endpoint) as arm:
            arm.goto_joints([0.2, -0.6, 0.0, -2.2, 0.0, 1.6, 0.8], duration=0.5)
            assert arm.get_joints()[0] == pytest.approx(0.2, abs=1e-3)
            seq = arm.state.seq
            arm.wait_for_state(seq + 500, timeout=30.0)  # the loop keeps ticking with the window open
        assert f"MuJoCo's window is open on display {display}" in server.log(), server.log()[-2000:]
        assert server.alive()
    finally:
        proc.terminate()
        proc.wait(10)
