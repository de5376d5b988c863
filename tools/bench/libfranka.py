"""``vilc bench libfranka``: the FR3 backend against franky-sim, beside raw pylibfranka in the same run."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from vilc.client import Arm
from vilc.tools import franky_launcher as fsim
from vilc.tools.bench.common import _pct, collect, tick_stats
from vilc.tools.embedded import EmbeddedServer


LIBFRANKA_HOST = "127.0.0.2"  # franky-sim's loopback address inside the benchmark's network namespace
ROBOT_CYCLE_S = 0.001  # a Franka arm's control cycle [s]
#: two FR3 postures for the joint-impedance moves: franky-sim's start posture and one near it [rad]
FR3_POSTURES = (
    fsim.START_Q,
    (0.2, -0.2, 0.2, -1.27, 0.2, 1.87, 1.085),
)
_NETNS_ENV = "VILC_BENCH_LIBFRANKA_NETNS"  # set on the re-executed benchmark inside `unshare --net`


def robot_cycle_gaps(robot_time: np.ndarray, wall_time: np.ndarray, consecutive: np.ndarray | None = None) -> dict:
    """Missed robot cycles, from the robot's own time stamps ``robot_time`` [s] of consecutive states.

    The robot paces the loop: each read returns the robot's next state, one cycle (1 ms of robot time)
    after the previous one. A step of ``n`` cycles (a gap > 1.5 ms) means ``n - 1`` cycles passed without
    a command from us. ``consecutive`` masks the steps between ticks that followed each other (telemetry
    rows lost in between would look like misses). ``sim_real_time_factor`` is robot time over wall time
    ``wall_time`` [s]: franky-sim's own pace (a real arm: 1.0).
    """
    steps = np.round(np.diff(robot_time) / ROBOT_CYCLE_S).astype(np.int64)
    if consecutive is not None:
        steps = steps[consecutive]
    lost = steps[steps > 1] - 1
    cycles = int(round((robot_time[-1] - robot_time[0]) / ROBOT_CYCLE_S))
    return {
        "robot_cycles": cycles,
        "missed_cycles": int(lost.sum()),
        "miss_events": int(lost.size),
        "missed_fraction": float(lost.sum() / max(cycles, 1)),
        "longest_step_ms": float(steps.max() * ROBOT_CYCLE_S * 1e3) if steps.size else float("nan"),
        "repeated_states": int(np.sum(steps == 0)),
        "sim_real_time_factor": float((robot_time[-1] - robot_time[0]) / (wall_time[-1] - wall_time[0])),
    }


def _fr3_moves(arm: Arm, stop: threading.Event, outcomes: list) -> None:
    """goto_joints back and forth between FR3_POSTURES until ``stop``; appends each result's state."""
    i = 0
    while not stop.is_set():
        try:
            outcomes.append(arm.goto_joints(FR3_POSTURES[i % 2], duration=1.5).state)
        except Exception as exc:  # reported in the JSON; the benchmark goes on holding
            outcomes.append(f"error: {exc}")
            stop.wait(1.0)
        i += 1


def _count(items: list) -> dict:
    return {k: items.count(k) for k in sorted(set(items))}


def libfranka_server_moves(host: str, seconds: float, log_dir: Path) -> dict:
    """``vilc-server --backend libfranka --robot-model fr3 --robot-ip host`` under joint-impedance moves
    for ``seconds``: the tick statistics and the missed robot cycles of every tick."""
    extra = ["--backend", "libfranka", "--robot-model", "fr3", "--robot-ip", host]
    outcomes: list = []
    with EmbeddedServer(clock="realtime", robot="fr3", extra=extra, log_path=log_dir / "server.log") as server:
        with Arm("fr3", connect=server.endpoint) as arm:
            if arm.info.backend != "libfranka":
                raise RuntimeError(f"the server runs the {arm.info.backend} backend, not libfranka")
            time.sleep(1.0)
            cols = collect(arm, seconds, lambda a, stop: _fr3_moves(a, stop, outcomes))
    seq = cols["seq"].astype(np.int64)
    row = tick_stats(cols)
    period = cols["period_ns"][1:].astype(float) / 1e3
    row["period_jitter_about_median_p99_us"] = float(np.percentile(np.abs(period - np.median(period)), 99))
    row["robot"] = robot_cycle_gaps(cols["time"], cols["wall_time"], np.diff(seq) == 1)
    row["moves"] = _count(outcomes)
    row["server_exit_code"] = server.proc.returncode
    return row


def _connect_pylibfranka(pf, host: str, timeout: float = 30.0):
    """pylibfranka's Robot at ``host``, once franky-sim takes a new client (one at a time) [timeout: s]."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            return pf.Robot(host, pf.RealtimeConfig.kIgnore)
        except Exception as exc:
            if time.monotonic() > deadline:
                raise RuntimeError(f"pylibfranka cannot connect to franky-sim at {host}: {exc}") from None
            time.sleep(0.3)


def raw_pylibfranka_loop(host: str, seconds: float) -> dict:
    """The baseline: pylibfranka's readOnce/writeOnce cycle alone for ``seconds``, holding the arm with a
    numpy joint PD (no vilc: no server, no model, no telemetry). Times in [us]."""
    import pylibfranka as pf

    K = np.array([600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0])
    D = 2 * np.sqrt(K)
    n = int(seconds / ROBOT_CYCLE_S)
    robot_time, wall, blocked, read_end = np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n, dtype=np.int64)
    robot = _connect_pylibfranka(pf, host)
    ctrl = robot.start_torque_control()
    raw, _ = ctrl.readOnce()
    q0 = np.array(raw.q)
    for i in range(n):
        t0 = time.perf_counter_ns()
        raw, _ = ctrl.readOnce()
        t1 = time.perf_counter_ns()
        q, dq = np.array(raw.q), np.array(raw.dq)
        ctrl.writeOnce(pf.Torques((K * (q0 - q) - D * dq).tolist()))
        robot_time[i], wall[i], blocked[i], read_end[i] = raw.time.to_sec(), time.time(), (t1 - t0) / 1e3, t1
    finish = pf.Torques([0.0] * 7)
    finish.motion_finished = True
    ctrl.readOnce()
    ctrl.writeOnce(finish)
    del ctrl, robot
    period = np.diff(read_end) / 1e3
    return {"ticks": n, "blocked_in_readOnce_us": _pct(blocked), "period_us": _pct(period),
            "period_jitter_about_median_p99_us": float(np.percentile(np.abs(period - np.median(period)), 99)),
            "robot": robot_cycle_gaps(robot_time, wall)}


def _bench_libfranka_here(seconds: float) -> dict:
    """Inside a private network namespace: franky-sim on LIBFRANKA_HOST, the server under moves, then the
    raw pylibfranka baseline (franky-sim takes one client at a time). Every process is stopped by PID."""
    fsim.loopback_up()
    log_dir = Path(tempfile.mkdtemp(prefix="vilc-bench-libfranka-"))
    with fsim.FrankySim(LIBFRANKA_HOST, log_dir) as sim:
        out = {"loop": libfranka_server_moves(sim.host, seconds, log_dir),
               "baseline_raw_pylibfranka": raw_pylibfranka_loop(sim.host, min(seconds, 10.0))}
    out["notes"] = ("robot.missed_cycles: steps > 1.5 ms between consecutive robot time stamps (the robot paces "
                    "the loop); backend_us: time blocked in readOnce; deadline_misses is 0 by construction (a "
                    "self-pacing backend runs no server clock); period_jitter_p99_us is about 1000 us, "
                    "period_jitter_about_median_p99_us about franky-sim's own period (sim_real_time_factor < 1)")
    out["logs"] = str(log_dir)
    return out


def _bench_libfranka_in_netns(cmd: list[str], seconds: float) -> dict:
    """Re-run the benchmark as ``python -m vilc.tools.bench libfranka SECONDS`` under ``cmd`` (unshare)
    and return the JSON it prints last."""
    env = dict(os.environ, **{_NETNS_ENV: "1"})
    argv = [*cmd, sys.executable, "-m", "vilc.tools.bench", "libfranka", str(seconds)]
    out = subprocess.run(argv, capture_output=True, text=True, env=env, timeout=seconds + 300)
    lines = out.stdout.strip().splitlines()
    if out.returncode != 0 or not lines:
        raise RuntimeError(f"the libfranka benchmark failed in its network namespace (exit {out.returncode}; "
                           f"command: {' '.join(argv)}); its output:\n{out.stdout[-2000:]}{out.stderr[-4000:]}")
    return json.loads(lines[-1])


def bench_libfranka(seconds: float = 15.0) -> dict:
    """The libfranka backend against franky-sim, an FR3 that speaks libfranka's protocol: tick statistics
    of joint-impedance moves, missed robot cycles, franky-sim's real-time factor, beside a raw pylibfranka
    loop of the same run. libfranka binds 0.0.0.0, so this runs in a private network namespace (it
    re-executes itself under ``unshare --net``); returns {"skipped": why} where that cannot be."""
    missing = fsim.missing_packages()
    if missing:
        return {"skipped": f"needs {' and '.join(missing)}: {fsim.INSTALL_HINT}"}
    if fsim.in_private_netns():
        return _bench_libfranka_here(seconds)
    if os.environ.get(_NETNS_ENV) == "1":
        raise RuntimeError("re-executed under unshare --net but interfaces other than lo are visible; "
                           f"unset {_NETNS_ENV} and run `vilc bench libfranka` again")
    cmd = fsim.unshare_cmd()
    if cmd is None:
        return {"skipped": "libfranka binds its UDP socket to 0.0.0.0, so this benchmark runs in a private network "
                           "namespace, and `unshare --net` is not permitted here (needs root or unprivileged user "
                           "namespaces: sysctl kernel.unprivileged_userns_clone=1); or run `vilc bench libfranka` "
                           "inside a namespace with only a loopback yourself"}
    return _bench_libfranka_in_netns(cmd, seconds)
