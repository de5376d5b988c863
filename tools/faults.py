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
T = arm.get_pose().copy()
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
    """Detection time of each fault, p50 and max over ``trials`` [ms]: on one host, and on two (network
    namespaces, mutual TLS through the server's router; skipped with the reason where they cannot be made)."""
    out: dict = {}
    with EmbeddedServer(clock="realtime") as server:
        for mode in ("goto", "stream"):
            out[f"commander_killed_{mode}"] = _stats([commander_killed(server.endpoint, mode) for _ in range(trials)])
    out["server_killed"] = _stats([server_killed() for _ in range(trials)])
    from vilc.tools import netns

    why = netns.unavailable()
    if why is not None:
        out["two_hosts_skipped"] = why
        return out
    import tempfile

    with netns.RouterLab(tempfile.mkdtemp(prefix="vilc-bench-faults-"), clock="realtime") as lab:
        for fault, name in (("cut", "link_cut"), ("silence", "host_silent")):
            r = link_faults(lab, trials=trials, fault=fault)
            out[f"{name}_server"] = _stats(r["server"])
            out[f"{name}_client"] = _stats(r["client"])
            out[f"{name}_reconnect"] = _stats(r["reconnect"])
    return out


ROWS = (  # key, what, target [ms] (None: no target)
    ("commander_killed_goto", "commander SIGKILLed mid-goto_joints → its skill stopped, arm holding", 50.0),
    ("commander_killed_stream", "commander SIGKILLed mid-stream → its skill stopped, arm holding", 50.0),
    ("server_killed", "server SIGKILLed → a blocked wait_for_skill raises ServerGone", 50.0),
    ("link_cut_server", "link cut (two hosts) → the server stops the commander's skill, arm holding", 1200.0),
    ("link_cut_client", "link cut (two hosts) → the commander's blocked call raises ServerGone", 1500.0),
    ("link_cut_reconnect", "link restored (two hosts) → the commander's session is back", None),
    ("host_silent_server", "commander's host silent (two hosts) → the server stops its skill, arm holding", 1200.0),
    ("host_silent_client", "commander's host silent (two hosts) → its blocked call raises ServerGone", 1500.0),
    ("host_silent_reconnect", "host heard again (two hosts) → the commander's session is back", None),
)


def markdown_rows(results: dict, row: Callable[[str, str, str, bool | None], str]) -> list[str]:
    rows = []
    for key, what, target in ROWS:
        if key in results:
            r = results[key]
            rows.append(row(f"detection: {what} (p50 / max, {r['trials']} trials)",
                            f"{r['p50_ms']:.0f} / {r['max_ms']:.0f} ms", "" if target is None else f"≤ {target:.0f} ms",
                            None if target is None else r["max_ms"] <= target))
    if "two_hosts_skipped" in results:
        rows.append(row("detection on two hosts", "skipped: " + results["two_hosts_skipped"], "", None))
    return rows


# --------------------------------------------------------------------------- two hosts (tools/netns.py)
class Lines:
    """A process whose stdout lines are read by a thread; :meth:`expect` waits for one starting with a word."""

    def __init__(self, argv: list[str], env: dict | None = None) -> None:
        import queue

        self.proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
        self._q: "queue.Queue[str]" = queue.Queue()
        self.seen: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self._q.put(line.rstrip("\n"))

    def expect(self, word: str, timeout: float) -> list[str]:
        """The words of the next line that starts with ``word`` (lines before it are kept in :attr:`seen`)."""
        import queue

        deadline = time.monotonic() + timeout
        while True:
            try:
                line = self._q.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                raise AssertionError(f"no '{word}' line within {timeout:g} s (exit {self.proc.poll()}); the "
                                     "process said:\n" + "\n".join(self.seen[-40:])) from None
            self.seen.append(line)
            if line.split(" ", 1)[0] == word:
                return line.split()[1:]

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(timeout=10)


# The commander on host B: for each trial a slow move (back and forth), then a blocked wait until the link
# fails ("gone <monotonic time>"), then the wait for the session to come back ("back <time>").
REMOTE_COMMANDER = """
import sys, time
from vilc.client import Arm
from vilc.client.errors import ServerGone, VilcError
ep, tls, trials = sys.argv[1], sys.argv[2], int(sys.argv[3])
arm = Arm("panda", connect=ep, tls=tls, timeout=10.0, wait=True)
for trial in range(trials):
    while True:  # right after a reconnection the server may not see this client's token yet
        try:
            sid = arm.goto_joints(%r if trial %% 2 == 0 else %r, duration=20.0, block=False)
            break
        except VilcError as exc:
            print("retry", type(exc).__name__, flush=True)
            time.sleep(0.1)
    print("moving", sid, flush=True)
    try:
        arm.wait_for_skill(timeout=120.0, skill_id=sid)
        print("ended", flush=True)
    except ServerGone:
        print("gone", time.monotonic(), flush=True)
    while not arm._alive:
        time.sleep(0.005)
    print("back", time.monotonic(), flush=True)
arm.close()
print("done", flush=True)
""" % (AWAY, HOME)

# A watcher on host A (the Control PC, loopback): when the commander's skill ends, "held <time> <max |dq|
# from 0.5 s after that on> <detail>".
LOCAL_WATCHER = """
import sys, time
import numpy as np
from vilc.client import Arm
arm = Arm("panda", connect=sys.argv[1])
for trial in range(int(sys.argv[2])):
    while arm.state.skill_id == 0:
        time.sleep(0.001)
    sid = arm.state.skill_id
    print("running", sid, flush=True)
    while (r := arm.skill_result(sid)) is None or not r.finished:
        time.sleep(0.001)
    t, wall = time.monotonic(), time.time()
    time.sleep(0.8)
    h = arm.history(seconds=1.0)
    late = h["wall_time"] >= wall + 0.5
    print("held", t, float(np.abs(h["dq"][late]).max()), r.state, r.detail.replace(" ", "_"), flush=True)
"""


def link_faults(lab, trials: int = 1, fault: str = "cut", settle_s: float = 0.5) -> dict:
    """On a :class:`vilc.tools.netns.RouterLab`: a commander on host B moves the arm; the link is cut (or
    host B goes silent), and is restored once both sides noticed. Per trial, seconds from the fault until
    the server stopped the commander's skill (``server``) and until the commander's blocked call raised
    ServerGone (``client``); ``dq_after``: the largest joint speed [rad/s] from 0.5 s after the stop on;
    ``reconnect``: seconds from the restoration until the commander's session was back."""
    hosts = lab.hosts
    cmd = Lines(hosts.command("b", [sys.executable, "-c", REMOTE_COMMANDER, lab.endpoint("tls"),
                                    str(lab.tls_dir("commander-alice")), str(trials)]),
                env={**__import__("os").environ, "VILC_TLS_DIR": ""})
    watch = Lines(hosts.command("a", [sys.executable, "-c", LOCAL_WATCHER, lab.local_endpoint, str(trials)]))
    out: dict = {"server": [], "client": [], "dq_after": [], "reconnect": [], "details": []}
    try:
        for _ in range(trials):
            cmd.expect("moving", 60.0)
            watch.expect("running", 30.0)
            time.sleep(settle_s)  # the arm is on its way
            t0 = time.monotonic()
            hosts.cut("b") if fault == "cut" else hosts.silence("b")
            try:
                held = watch.expect("held", 30.0)
                gone = cmd.expect("gone", 30.0)
            finally:
                t1 = time.monotonic()
                hosts.restore("b") if fault == "cut" else hosts.unsilence("b")
            back = cmd.expect("back", 60.0)
            out["server"].append(float(held[0]) - t0)
            out["client"].append(float(gone[0]) - t0)
            out["dq_after"].append(float(held[1]))
            out["details"].append(f"{held[2]}: {held[3].replace('_', ' ')}")
            out["reconnect"].append(float(back[0]) - t1)
        cmd.expect("done", 30.0)
    finally:
        cmd.kill()
        watch.kill()
    return out
