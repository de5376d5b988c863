"""Faults on purpose: a commanding client or a server killed, a host gone silent — and how long each
takes to be noticed. Used by the tests (which assert the bounds) and by ``vilc bench faults`` (which
measures p50 and max over many trials).

Every process started here is killed by its own PID.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence

import numpy as np

from vilc.client import Arm
from vilc.client.errors import ServerGone
from vilc.tools.embedded import EmbeddedServer

HOME = (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785)
AWAY = (0.4, -0.6, 0.2, -2.1, 0.1, 1.7, 0.6)

# A commanding client in a process of its own: a slow move ("goto") or a swinging impedance stream
# ("stream"); it prints "<skill id> <client id>" once it commands, then waits to be killed.
COMMANDER = """
import math, sys, time
from vilc.client import Arm
arm = Arm(connect=sys.argv[1], timeout=float(sys.argv[3]), wait=True)
if sys.argv[2] == "goto":
    sid = arm.goto_joints(%r, duration=5.0, block=False)
    print(sid, arm.transport.client_id, flush=True)
    time.sleep(120)
s = arm.start_impedance_stream(stiffness=[800] * 3 + [50] * 3, timeout_s=30.0)
T = arm.get_pose()
y0 = T[1, 3]
for i in range(12000):  # the target swings sideways, ±5 cm at 0.5 Hz, sent at 100 Hz, for at most 2 minutes
    T[1, 3] = y0 + 0.05 * math.sin(math.pi * i * 0.01)
    s.send(T)
    if i == 20:
        print(s.skill_id, arm.transport.client_id, flush=True)
    time.sleep(0.01)
""" % (AWAY,)


class Commander:
    """A commanding client process (``prefix``: e.g. ``ip netns exec NAME`` to run it on another host)."""

    def __init__(self, endpoint: str, mode: str = "goto", prefix: Sequence[str] = (), timeout: float = 10.0,
                 env: dict | None = None) -> None:
        self.proc = subprocess.Popen([*prefix, sys.executable, "-c", COMMANDER, endpoint, mode, str(timeout)],
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        line = self.proc.stdout.readline().split()
        if len(line) != 2:
            self.kill()
            raise RuntimeError(f"the commander did not start (exit {self.proc.returncode}): "
                               f"{self.proc.stderr.read()[-2000:]}")
        self.skill_id, self.client_id = int(line[0]), line[1]

    @property
    def pid(self) -> int:
        return self.proc.pid

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(timeout=10)

    def __enter__(self) -> "Commander":
        return self

    def __exit__(self, *exc) -> None:
        self.kill()


def wait_until(pred: Callable[[], bool], timeout: float, what: str, poll_s: float = 0.001) -> float:
    """Seconds until ``pred()``; AssertionError naming ``what`` after ``timeout`` [s]."""
    t0 = time.monotonic()
    while not pred():
        if time.monotonic() - t0 > timeout:
            raise AssertionError(f"{what} did not happen within {timeout:g} s")
        time.sleep(poll_s)
    return time.monotonic() - t0


def skill_ended(arm: Arm, skill_id: int) -> Callable[[], bool]:
    return lambda: (r := arm.skill_result(skill_id)) is not None and r.finished


def commander_killed(endpoint: str, mode: str) -> float:
    """SIGKILL a commanding client; seconds until a watching client sees its skill stopped (the arm holds)."""
    with Arm(connect=endpoint) as watcher, Commander(endpoint, mode) as cmd:
        wait_until(lambda: np.abs(watcher.state.dq).max() > 0.05, 5.0, "the commander's skill moving the arm")
        t0 = time.monotonic()
        cmd.kill()
        wait_until(skill_ended(watcher, cmd.skill_id), 5.0, "the dead commander's skill ending")
        took = time.monotonic() - t0
        watcher.goto_joints(HOME, duration=0.5)  # the lease is free again; back home for the next trial
        watcher.release_control()
        return took


def server_killed() -> float:
    """SIGKILL the server while a client waits in a blocking call; seconds until it raises ServerGone."""
    server = EmbeddedServer(clock="realtime")
    try:
        arm = Arm(connect=server.endpoint)
        arm.goto_joints(AWAY, duration=30.0, block=False)
        killed = [0.0]

        def kill() -> None:
            time.sleep(0.3)
            killed[0] = time.monotonic()
            server.proc.send_signal(signal.SIGKILL)

        threading.Thread(target=kill, daemon=True).start()
        try:
            arm.wait_for_skill(timeout=30.0)
        except ServerGone:
            return time.monotonic() - killed[0]
        finally:
            arm.close()
        raise AssertionError("wait_for_skill returned although the server was killed")
    finally:
        server.stop()


def _stats(x: list[float]) -> dict:
    a = np.asarray(x) * 1e3
    return {"trials": len(x), "p50_ms": float(np.median(a)), "max_ms": float(a.max())}


def bench_faults(trials: int = 10) -> dict:
    """Detection time of each one-host fault, p50 and max over ``trials`` [ms]."""
    out = {}
    with EmbeddedServer(clock="realtime") as server:
        for mode in ("goto", "stream"):
            out[f"commander_killed_{mode}"] = _stats([commander_killed(server.endpoint, mode) for _ in range(trials)])
    out["server_killed"] = _stats([server_killed() for _ in range(trials)])
    return out


ROWS = (  # key, what, target [ms]
    ("commander_killed_goto", "commander SIGKILLed mid-goto_joints → its skill stopped, arm holding", 50.0),
    ("commander_killed_stream", "commander SIGKILLed mid-stream → its skill stopped, arm holding", 50.0),
    ("server_killed", "server SIGKILLed → a blocked wait_for_skill raises ServerGone", 50.0),
    ("link_cut_server", "link cut (two hosts) → the server stops the commander's skill", 1200.0),
    ("link_cut_client", "link cut (two hosts) → the client's blocked call raises ServerGone", 1500.0),
    ("host_silent_server", "commander's host silent (two hosts) → the server holds", 1200.0),
)


def markdown_rows(results: dict, row: Callable[[str, str, str, bool | None], str]) -> list[str]:
    rows = []
    for key, what, target in ROWS:
        if key in results:
            r = results[key]
            rows.append(row(f"detection: {what} (p50 / max, {r['trials']} trials)",
                            f"{r['p50_ms']:.0f} / {r['max_ms']:.0f} ms", f"≤ {target:.0f} ms", r["max_ms"] <= target))
    return rows
