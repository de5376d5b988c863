"""``vilc bench``: timings of the running system, each beside a baseline measured in the same run.

Machines are shared and noisy; the figures are for the README's benchmark section, not for tests.
"""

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
from vilc.tools.embedded import EmbeddedServer

POSTURES = (
    (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785),
    (0.35, -0.55, 0.25, -2.2, 0.15, 1.75, 0.6),
)


def _pct(x: np.ndarray) -> dict:
    if x.size == 0:
        return {"p50": float("nan"), "p99": float("nan"), "max": float("nan")}
    return {"p50": float(np.percentile(x, 50)), "p99": float(np.percentile(x, 99)), "max": float(x.max())}


def empty_loop(seconds: float) -> dict:
    """The realtime clock with no work, in its own process (the same clock code as the server's)."""
    out = subprocess.run([sys.executable, "-m", "vilc.server.daemon", "--benchmark-empty-loop", str(seconds)],
                         capture_output=True, text=True, timeout=seconds + 60)
    if out.returncode != 0:
        raise RuntimeError(f"empty-loop benchmark failed: {out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def collect(arm: Arm, seconds: float, work) -> dict[str, np.ndarray]:
    """Run ``work(arm, stop_event)`` for ``seconds`` while fetching every tick from the history."""
    stop = threading.Event()
    worker = threading.Thread(target=work, args=(arm, stop), daemon=True)
    seq0 = arm.state.seq + 1
    worker.start()
    chunks = []
    next_seq = seq0
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        time.sleep(min(5.0, max(0.0, t_end - time.monotonic())))
        cols = arm.history(since_seq=next_seq)
        if cols["seq"].size:
            chunks.append(cols)
            next_seq = int(cols["seq"][-1]) + 1
    stop.set()
    worker.join(timeout=30)
    return {k: np.concatenate([c[k] for c in chunks]) for k in chunks[0]}


def tick_stats(cols: dict[str, np.ndarray]) -> dict:
    seq = cols["seq"].astype(np.int64)
    compute = cols["compute_ns"].astype(float) / 1e3
    period = cols["period_ns"][1:].astype(float) / 1e3
    misses = int(cols["deadline_misses"][-1] - cols["deadline_misses"][0])
    wall = cols["wall_time"]
    return {
        "ticks": int(seq.size),
        "seconds": float(wall[-1] - wall[0]),
        "missing_seqs": int(seq[-1] - seq[0] + 1 - seq.size),
        "compute_us": _pct(compute),
        "backend_us": _pct(cols["backend_ns"].astype(float) / 1e3),
        "period_us": _pct(period),
        "period_jitter_p99_us": float(np.percentile(np.abs(period - 1000.0), 99)),
        "deadline_misses": misses,
        "rate_hz": float((seq.size - 1) / (wall[-1] - wall[0])),
    }


def _moves(arm: Arm, stop: threading.Event) -> None:
    i = 0
    while not stop.is_set():
        arm.goto_joints(POSTURES[i % 2], duration=1.5)
        i += 1


def bench_loop(seconds: float = 20.0) -> dict:
    """Tick compute, period jitter and deadline misses in realtime with joint impedance moves,
    beside the empty loop's figures measured right after, in the same run."""
    with EmbeddedServer(clock="realtime") as server:
        arm = Arm(connect=server.endpoint)
        time.sleep(1.0)
        loop = tick_stats(collect(arm, seconds, _moves))
        arm.close()
    base = empty_loop(seconds)
    ratio = (loop["deadline_misses"] / base["deadline_misses"]) if base["deadline_misses"] else (
        0.0 if loop["deadline_misses"] == 0 else float("inf"))
    return {"loop": loop, "empty_loop": base, "deadline_miss_ratio": ratio,
            "period_jitter_ratio": loop["period_jitter_p99_us"] / max(base["period_jitter_p99_us"], 1e-9)}


def _cartesian_moves(arm: Arm, stop: threading.Event) -> None:
    T = arm.get_pose()
    i = 0
    while not stop.is_set():
        target = T.copy()
        target[1, 3] += 0.08 if i % 2 == 0 else 0.0
        arm.goto_pose(target, 1.0, stiffness=[1500] * 3 + [100] * 3)
        i += 1


def _variable_stream(arm: Arm, stop: threading.Event, sent: list, rate_hz: float = 500.0) -> None:
    """A pose and stiffness stream at ``rate_hz``; records (seq, sent UNIX time) of each message."""
    T = arm.get_pose()
    with arm.start_impedance_stream(stiffness=[800] * 3 + [50] * 3, timeout_s=0.5) as stream:
        k, t0 = 0, time.perf_counter()
        while not stop.is_set():
            target = T.copy()
            target[1, 3] += 0.05 * np.sin(2 * np.pi * 0.5 * k / rate_hz)
            kz = 600.0 + 400.0 * np.sin(2 * np.pi * 0.2 * k / rate_hz)
            seq = stream.send(target, stiffness=[800, 800, kz, 50, 50, 50])
            sent.append((seq, time.time()))
            k += 1
            delay = t0 + k / rate_hz - time.perf_counter()
            if delay > 0:
                time.sleep(delay)


def stream_latencies(cols: dict[str, np.ndarray], sent: list) -> np.ndarray:
    """Send → first tick that used the message: that tick's wall time minus the send time [us], per message used."""
    seqs = cols["stream_seq"].astype(np.int64)
    first = {}
    for i in np.flatnonzero(np.diff(seqs, prepend=-1) != 0):
        first.setdefault(int(seqs[i]), float(cols["wall_time"][i]))
    return np.array([(first[s] - t) * 1e6 for s, t in sent if s in first])


def stream_latency(cols: dict[str, np.ndarray], sent: list) -> dict:
    lat = stream_latencies(cols, sent)
    return {"messages": len(sent), "used": int(lat.size), "latency_us": _pct(lat)}


def bench_skills(seconds: float = 10.0) -> dict:
    """Cartesian and variable impedance ticks, stream latency, skill replacement, a stream flood."""
    out: dict = {}
    with EmbeddedServer(clock="realtime") as server:
        arm = Arm(connect=server.endpoint)
        time.sleep(0.5)
        out["cartesian_impedance"] = tick_stats(collect(arm, seconds, _cartesian_moves))
        sent: list = []
        cols = collect(arm, seconds, lambda a, stop: _variable_stream(a, stop, sent))
        out["variable_impedance"] = tick_stats(cols)
        out["stream"] = stream_latency(cols, sent)
        out["replacement"] = replacement_gap(arm)
        arm.close()
    return out


def replacement_gap(arm: Arm, n: int = 30) -> dict:
    """Submit ``n`` skills, each replacing the running one; look at the ticks around each switch."""
    T = arm.get_pose()
    seq0 = arm.state.seq
    ids = []
    for i in range(n):
        target = T.copy()
        target[2, 3] += 0.02 * (i % 2)
        ids.append(arm.goto_pose(target, 2.0, block=False))
        time.sleep(0.1)
    arm.stop_skill()
    time.sleep(0.2)
    cols = arm.history(since_seq=seq0)
    sid = cols["skill_id"]
    switches = np.flatnonzero(np.diff(sid.astype(np.int64)) != 0) + 1
    switches = switches[np.isin(sid[switches], ids)]
    seq = cols["seq"].astype(np.int64)
    return {
        "replacements": int(switches.size),
        "missing_ticks": int(seq[-1] - seq[0] + 1 - seq.size),
        "switch_period_us": _pct(cols["period_ns"][switches].astype(float) / 1e3),
        "switch_compute_us": _pct(cols["compute_ns"][switches].astype(float) / 1e3),
        "deadline_misses_at_switches": int(np.sum(np.diff(cols["deadline_misses"].astype(np.int64))[switches - 1] > 0)),
    }


def _hold(arm: Arm, stop: threading.Event) -> None:
    stop.wait()


def bench_record(seconds: float = 60.0, baseline_s: float = 20.0, out_dir: str | None = None) -> dict:
    """A recorder in its own process for ``seconds`` at 1 kHz: loss, bytes/s, tick compute beside a
    window without it, publishing cost per tick, and the time to fetch 10 s of history."""
    import tempfile

    from vilc.client.recording import load

    folder = Path(out_dir or tempfile.mkdtemp(prefix="vilc-bench-"))
    path = folder / "bench.mcap"
    with EmbeddedServer(clock="realtime") as server:
        arm = Arm(connect=server.endpoint)
        time.sleep(1.0)
        without = collect(arm, baseline_s, _hold)
        rec = subprocess.Popen([sys.executable, "-m", "vilc.tools.cli", "record", "--out", str(path), "--connect",
                                server.endpoint, "--duration", str(seconds)], stdout=subprocess.PIPE,
                               stderr=subprocess.STDOUT, text=True)
        rec.stdout.readline()
        time.sleep(1.0)
        with_rec = collect(arm, min(seconds - 2.0, 28.0), _hold)
        out_text = rec.communicate(timeout=seconds + 120)[0]
        t0 = time.perf_counter()
        hist = arm.history(seconds=10.0)
        fetch_s = time.perf_counter() - t0
        arm.close()
    recording = load(path)
    summary = recording.summary or {}
    size = path.stat().st_size
    dur = float(recording.state["wall_time"][-1] - recording.state["wall_time"][0])
    a, b = tick_stats(without), tick_stats(with_rec)
    pub_a = without["publish_ns"].astype(float) / 1e3
    pub_b = with_rec["publish_ns"].astype(float) / 1e3
    return {
        "recorded_ticks": recording.ticks,
        "recorded_seconds": dur,
        "rate_hz": (recording.ticks - 1) / dur,
        "live_gaps": len(summary.get("gaps", [])),
        "backfilled": summary.get("backfilled"),
        "lost": summary.get("lost"),
        "gaps_in_file": len(recording.gaps()),
        "bytes_per_s": size / dur,
        "file_mb": size / 1e6,
        "tick_compute_us": {"without_recorder": a["compute_us"], "with_recorder": b["compute_us"],
                            "p99_added_us": b["compute_us"]["p99"] - a["compute_us"]["p99"]},
        "deadline_misses": {"without_recorder": a["deadline_misses"], "with_recorder": b["deadline_misses"],
                            "windows_s": [a["seconds"], b["seconds"]]},
        "publish_us_per_tick": {"one_subscriber": _pct(pub_a), "two_subscribers": _pct(pub_b)},
        "history_fetch_10s_s": fetch_s,
        "history_fetch_ticks": int(hist["seq"].size),
        "recorder_output": out_text.strip().splitlines()[-1] if out_text.strip() else "",
    }


def bench_model(seconds: float = 20.0) -> dict:
    """The learned impedance (both thesis networks) in the realtime loop: model evaluation per tick,
    tick compute, deadline misses — beside the plain loop and the empty loop of the same run."""
    import torch

    from vilc.client.learning import export
    from vilc.client.learning import models as M

    torch.manual_seed(0)
    out: dict = {}
    with EmbeddedServer(clock="realtime") as server:
        arm = Arm(connect=server.endpoint)
        time.sleep(1.0)
        T = arm.get_pose()
        n = int(seconds * 100)
        path = np.repeat(T[None], n, axis=0)
        path[:, 1, 3] += 0.04 * np.sin(np.linspace(0, 4 * np.pi, n))
        for name in ("constant", "32x16", "256x128x64"):
            kw = {}
            if name != "constant":
                net = M.StiffnessNet(M.architecture(name), np.zeros(18), np.ones(18), z_clip=4.0)
                kw["learned_model"] = export.to_proto(net)
            r = arm.execute_pose_trajectory(path, 100.0, **kw)
            cols = arm.history(since_seq=r.start_seq, until_seq=r.end_seq - 1) if seconds <= 28 else None
            if cols is None:
                raise ValueError("bench model: keep --seconds at most 28 (the history ring holds 30 s)")
            row = tick_stats(cols)
            if name != "constant":
                row["model_us"] = _pct(cols["model_ns"].astype(float) / 1e3)
            out[name] = row
        arm.close()
    out["empty_loop"] = empty_loop(seconds)
    base = max(out["empty_loop"]["deadline_misses"], 1)
    out["deadline_miss_ratio"] = {k: out[k]["deadline_misses"] / base for k in ("constant", "32x16", "256x128x64")}
    return out


# =========================================================================== libfranka against franky-sim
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


def _stream_latency_rounds(arms: dict[str, Arm], seconds: float, rounds: int = 3) -> dict[str, dict]:
    """A variable-impedance stream from each of ``arms`` in turn, ``rounds`` times, ``seconds`` in all per arm
    (alternating, so that the machine's drifting load falls on each alike): each one's send → first-use latency."""
    lat: dict[str, list] = {name: [] for name in arms}
    sent_n = dict.fromkeys(arms, 0)
    for _ in range(rounds):
        for name, arm in arms.items():
            sent: list = []
            arm.take_control(force=True)  # each arm is a client of its own (its own session): one commands at a time
            cols = collect(arm, seconds / rounds, lambda a, stop: _variable_stream(a, stop, sent))
            lat[name].append(stream_latencies(cols, sent))
            sent_n[name] += len(sent)
    out = {}
    for name, parts in lat.items():
        x = np.concatenate(parts)
        out[name] = {"messages": sent_n[name], "used": int(x.size), "latency_us": _pct(x)}
    return out


def bench_router(seconds: float = 10.0, viewers: int = 8) -> dict:
    """The server as the Control PC's router (``--router --tls-dir``), on loopback addresses: stream latency
    from a commander through the router over mutual TLS against the direct loopback link to the same
    server, and tick compute / deadline misses during joint moves with ``viewers`` viewer sessions
    subscribed to the state over TLS against none (the mean of a run before and one after) — all in the
    same run.

    The viewers are Zenoh client sessions in one separate process at the lowest priority (nice 19: they
    stand in for other machines), each counting its states in a trivial callback, so that what is
    measured is the router's fan-out and encryption, not the viewers' decoding. ``publish_us`` is the
    loop thread's own cost of publishing a state (in the slack after the tick, not in its compute). The
    same viewers are measured once more through ``vilc router`` beside the server (the alternative
    layout), where the server publishes to one face whatever the number of viewers."""
    from vilc.tools import certs

    out: dict = {"viewers": viewers}
    with tempfile.TemporaryDirectory(prefix="vilc-bench-router-") as d:
        lab = Path(d)
        certs.make_server(lab, ["127.0.0.1"])
        certs.make_client(lab, "commander", "bench")
        certs.make_client(lab, "viewer", "bench")
        from vilc.tools.embedded import free_port

        out["put_cost_us"] = router_put_cost(lab, viewers)
        tls_ep = f"tls/127.0.0.1:{free_port()}"
        with EmbeddedServer(clock="realtime", extra=["--router", "--tls-dir", str(lab / "server"), "--listen", tls_ep]) as server:
            direct = Arm(connect=server.endpoint)
            routed = Arm(connect=tls_ep, tls=lab / "commander-bench")
            time.sleep(0.5)
            lat = _stream_latency_rounds({"stream_direct": direct, "stream_router_tls": routed}, seconds)
            out.update(lat)
            routed.close()
            pid = server.proc.pid
            out["ticks_no_viewers"] = _ticks_and_publish(direct, seconds, pid)
            out["ticks_with_viewers"], out["viewer_states_per_s"] = _with_viewers(
                direct, seconds, pid, tls_ep, lab / "viewer-bench", viewers)
            # the same viewers through a router of its own beside the server (vilc router)
            side_ep = f"tls/127.0.0.1:{free_port()}"
            router = subprocess.Popen([sys.executable, "-m", "vilc.tools.cli", "router", "--tls-dir", str(lab / "server"),
                                       "--listen", side_ep, "--connect", server.endpoint], stdout=subprocess.PIPE,
                                      stderr=subprocess.STDOUT, text=True)
            try:
                if not router.stdout.readline().startswith("vilc router ready"):
                    raise RuntimeError("vilc router did not start")
                out["ticks_with_viewers_standalone_router"], out["viewer_states_per_s_standalone_router"] = (
                    _with_viewers(direct, seconds, pid, side_ep, lab / "viewer-bench", viewers))
            finally:
                router.terminate()
                router.wait(10)
            out["ticks_no_viewers_after"] = _ticks_and_publish(direct, seconds, pid)
            direct.close()
    # the baseline is the mean of the runs before and after the viewers: the machine's load drifts
    before, busy, after = out["ticks_no_viewers"], out["ticks_with_viewers"], out["ticks_no_viewers_after"]
    base_p99 = (before["compute_us"]["p99"] + after["compute_us"]["p99"]) / 2
    base_misses = (before["deadline_misses"] + after["deadline_misses"]) / 2
    out["compute_p99_ratio"] = busy["compute_us"]["p99"] / max(base_p99, 1e-9)
    out["deadline_miss_ratio"] = (busy["deadline_misses"] / base_misses) if base_misses else (
        0.0 if busy["deadline_misses"] == 0 else float("inf"))
    return out


def router_put_cost(lab: Path, viewers: int = 8, n: int = 3000) -> dict:
    """What one state put costs the publishing thread [us] (min / p50 / p90 of ``n`` puts of 600 bytes, one
    every 0.5 ms — a min-of-N figure the machine's load hardly moves): on a router session with no
    subscriber and with ``viewers`` TLS viewers, and on a peer session behind ``vilc router`` with the same
    viewers. ``lab``: a ``vilc certs`` folder whose server certificate names 127.0.0.1."""
    import zenoh

    from vilc.protocol import session
    from vilc.protocol.keys import Keys
    from vilc.tools.embedded import free_port

    key = Keys("panda").state
    payload = bytes(600)  # about one state record

    def cost(pub) -> dict:
        ts = []
        for _ in range(n):
            t0 = time.perf_counter_ns()
            pub.put(payload)
            ts.append(time.perf_counter_ns() - t0)
            time.sleep(0.0005)
        x = np.sort(np.array(ts, dtype=float)) / 1e3
        return {"min": float(x[0]), "p50": float(np.percentile(x, 50)), "p90": float(np.percentile(x, 90))}

    def publisher(conf: dict):
        s = zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))
        return s, s.declare_publisher(key, congestion_control=zenoh.CongestionControl.DROP,
                                      priority=zenoh.Priority.REAL_TIME, express=True)

    def viewers_on(endpoint: str) -> subprocess.Popen:
        proc = subprocess.Popen([sys.executable, "-m", "vilc.tools.bench", "viewers", endpoint, str(lab / "viewer-bench"),
                                 str(viewers)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        if not proc.stdout.readline().startswith("ready"):
            raise RuntimeError("the viewer sessions did not open")
        time.sleep(1.0)  # their subscriptions reach the publisher
        return proc

    out: dict = {}
    tls_ep = f"tls/127.0.0.1:{free_port()}"
    s, pub = publisher(session.session_config(listen=[f"tcp/127.0.0.1:{free_port()}", tls_ep], mode="router",
                                              tls=session.TlsFiles.from_dir(lab / "server"), robot="panda"))
    out["router_no_viewers"] = cost(pub)
    proc = viewers_on(tls_ep)
    out["router_viewers"] = cost(pub)
    proc.communicate("\n", timeout=30)
    s.close()
    local, tls_ep = f"tcp/127.0.0.1:{free_port()}", f"tls/127.0.0.1:{free_port()}"
    s, pub = publisher(session.session_config(listen=[local]))
    router = subprocess.Popen([sys.executable, "-m", "vilc.tools.cli", "router", "--tls-dir", str(lab / "server"),
                               "--listen", tls_ep, "--connect", local], stdout=subprocess.PIPE, text=True)
    try:
        if not router.stdout.readline().startswith("vilc router ready"):
            raise RuntimeError("vilc router did not start")
        proc = viewers_on(tls_ep)
        out["beside_router_viewers"] = cost(pub)
        proc.communicate("\n", timeout=30)
    finally:
        router.terminate()
        router.wait(10)
        s.close()
    return out


def _with_viewers(arm: Arm, seconds: float, pid: int, endpoint: str, tls_dir: Path, n: int) -> tuple[dict, list]:
    """:func:`_ticks_and_publish` while ``n`` viewer sessions (another process) subscribe through ``endpoint``;
    also returns the states per second each viewer got."""
    proc = subprocess.Popen([sys.executable, "-m", "vilc.tools.bench", "viewers", endpoint, str(tls_dir), str(n)],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        ready = proc.stdout.readline()
        if not ready.startswith("ready"):
            raise RuntimeError(f"the viewer sessions did not open: {ready!r}")
        time.sleep(0.5)
        ticks = _ticks_and_publish(arm, seconds, pid)
    finally:
        counts, _ = proc.communicate("\n", timeout=30)  # stdin closed: the viewers print their counts
    return ticks, json.loads(counts.strip().splitlines()[-1])["states_per_s"]


def _ticks_and_publish(arm: Arm, seconds: float, pid: int) -> dict:
    """Joint moves for ``seconds``: the tick statistics, the loop thread's cost of publishing each state, and
    the server process's CPU time per second of wall time (all its threads: the loop, Zenoh's routing and
    encryption) — a figure the machine's other load hardly changes."""
    cpu0, t0 = _cpu_seconds(pid), time.monotonic()
    cols = collect(arm, seconds, _moves)
    cpu = (_cpu_seconds(pid) - cpu0) / (time.monotonic() - t0)
    return {**tick_stats(cols), "publish_us": _pct(cols["publish_ns"].astype(float) / 1e3), "server_cpu": cpu}


def _cpu_seconds(pid: int) -> float:
    """User + system CPU time of process ``pid`` so far [s] (/proc/<pid>/stat, Linux)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _viewers_main(endpoint: str, tls_dir: str, n: int) -> int:
    """``n`` viewer sessions on ``endpoint`` counting state samples until stdin closes; prints their rates."""
    import zenoh

    from vilc.protocol import session
    from vilc.protocol.keys import Keys

    # the viewers stand in for other machines: on this one they take only the CPU the server leaves
    os.nice(19)
    conf = json.dumps(session.session_config(connect=[endpoint], tls=session.TlsFiles.from_dir(tls_dir), mode="client"))
    counts = [0] * n
    sessions = []
    for i in range(n):
        s = zenoh.open(zenoh.Config.from_json5(conf))

        def count(_sample, i=i) -> None:
            counts[i] += 1

        s.declare_subscriber(Keys("panda").state, zenoh.handlers.Callback(count, indirect=False))
        sessions.append(s)
    t0 = time.monotonic()
    print("ready", flush=True)
    sys.stdin.readline()
    elapsed = time.monotonic() - t0
    print(json.dumps({"states_per_s": [c / elapsed for c in counts]}), flush=True)
    for s in sessions:
        s.close()
    return 0


def _row(what: str, measured: str, target: str, met: bool | None) -> str:
    verdict = "—" if met is None else ("met" if met else "**gap**")
    return f"| {what} | {measured} | {target} | {verdict} |"


def markdown(results: dict) -> str:
    """The issues' targets beside what ``results`` (this module's JSON) measured, as a Markdown table."""
    rows = ["| what | measured | target | |", "|---|---|---|---|"]
    if "loop" in results:
        r = results["loop"]
        lp, base = r["loop"], r["empty_loop"]
        rows.append(_row("tick compute, joint impedance + model (p50 / p99)",
                         f"{lp['compute_us']['p50']:.0f} / {lp['compute_us']['p99']:.0f} µs", "p99 ≤ 150 µs",
                         lp["compute_us"]["p99"] <= 150))
        rows.append(_row("tick period (p50 / p99)", f"{lp['period_us']['p50']:.0f} / {lp['period_us']['p99']:.0f} µs",
                         "p99 ≤ 1050 µs", lp["period_us"]["p99"] <= 1050))
        rows.append(_row("deadline misses, loop vs empty loop", f"{lp['deadline_misses']} vs {base['deadline_misses']} "
                         f"({r['deadline_miss_ratio']:.2f}×) in {lp['seconds']:.0f} s each", "≤ 1.5×",
                         r["deadline_miss_ratio"] <= 1.5))
    if "skills" in results:
        r = results["skills"]
        for name, label in (("cartesian_impedance", "Cartesian impedance"), ("variable_impedance", "variable impedance (streamed)")):
            c = r[name]["compute_us"]
            rows.append(_row(f"tick compute, {label} (p50 / p99)", f"{c['p50']:.0f} / {c['p99']:.0f} µs",
                             "p99 ≤ 200 µs", c["p99"] <= 200))
        lat = r["stream"]["latency_us"]
        rows.append(_row("stream latency, send → first tick that uses it (p50 / p99)",
                         f"{lat['p50'] / 1e3:.2f} / {lat['p99'] / 1e3:.2f} ms", "p99 ≤ 1.5 ms", lat["p99"] <= 1500))
        rp = r["replacement"]
        rows.append(_row("skill replacement", f"{rp['replacements']} switches, {rp['missing_ticks']} ticks missing, "
                         f"{rp['deadline_misses_at_switches']} deadline misses, switch tick {rp['switch_compute_us']['p50']:.0f} µs "
                         "(p50)", "no missed tick", rp["missing_ticks"] == 0))
    if "model" in results:
        r = results["model"]
        for name, bound in (("32x16", 20.0), ("256x128x64", 60.0)):
            m = r[name]["model_us"]
            rows.append(_row(f"model evaluation in the tick, {name} (p50 / p99)", f"{m['p50']:.1f} / {m['p99']:.1f} µs",
                             f"p99 ≤ {bound:.0f} µs", m["p99"] <= bound))
            ratio = r["deadline_miss_ratio"][name]
            rows.append(_row(f"deadline misses with {name} vs empty loop",
                             f"{r[name]['deadline_misses']} vs {r['empty_loop']['deadline_misses']} ({ratio:.2f}×)", "≤ 1.5×",
                             ratio <= 1.5))
    if "record" in results:
        r = results["record"]
        rows.append(_row("recording at 1 kHz", f"{r['recorded_ticks']} ticks in {r['recorded_seconds']:.0f} s, "
                         f"{r['lost']} lost, {r['live_gaps']} live gaps, {r['bytes_per_s'] / 1e3:.0f} kB/s",
                         "0 lost in 60 s", r["lost"] == 0 and r["recorded_seconds"] >= 59.5))
        t = r["tick_compute_us"]
        rows.append(_row("recorder's cost on tick p99", f"{t['without_recorder']['p99']:.0f} → {t['with_recorder']['p99']:.0f} µs "
                         f"({t['p99_added_us']:+.1f})", "≤ +10 µs", t["p99_added_us"] <= 10))
        rows.append(_row("history fetch, 10 s (10 000 states)", f"{r['history_fetch_10s_s'] * 1e3:.0f} ms", "", None))
    if "router" in results:
        r = results["router"]
        d, t = r["stream_direct"]["latency_us"], r["stream_router_tls"]["latency_us"]
        rows.append(_row("stream latency through the router over TLS vs direct loopback (p50 / p99)",
                         f"{t['p50'] / 1e3:.2f} / {t['p99'] / 1e3:.2f} ms vs {d['p50'] / 1e3:.2f} / {d['p99'] / 1e3:.2f} ms",
                         "", None))
        b, v = r["ticks_no_viewers"], r["ticks_with_viewers"]
        a = r.get("ticks_no_viewers_after", b)
        rows.append(_row(f"tick compute p99 with {r['viewers']} viewers over the router vs none (before / after)",
                         f"{v['compute_us']['p99']:.0f} vs {b['compute_us']['p99']:.0f} / {a['compute_us']['p99']:.0f} µs "
                         f"({r['compute_p99_ratio']:.2f}×)", "≤ 1.1×", r["compute_p99_ratio"] <= 1.1))
        rows.append(_row(f"deadline misses with {r['viewers']} viewers over the router vs none (before / after)",
                         f"{v['deadline_misses']} vs {b['deadline_misses']} / {a['deadline_misses']} "
                         f"({r['deadline_miss_ratio']:.2f}×) in "
                         f"{v['seconds']:.0f} s each; each viewer got {min(r['viewer_states_per_s']):.0f}–"
                         f"{max(r['viewer_states_per_s']):.0f} states/s", "≤ 1.1×", r["deadline_miss_ratio"] <= 1.1))
        pc = r.get("put_cost_us")
        if pc is not None:
            rows.append(_row(f"one state put on the publishing thread (min / p50): router session with no viewer / "
                             f"with {r['viewers']} TLS viewers / peer behind vilc router with {r['viewers']}",
                             " / ".join(f"{pc[k]['min']:.1f}, {pc[k]['p50']:.0f}" for k in
                                        ("router_no_viewers", "router_viewers", "beside_router_viewers")) + " µs", "", None))
        st = r.get("ticks_with_viewers_standalone_router")
        if st is not None:
            rows.append(_row(f"publish cost on the loop thread (p50 / p99): none / {r['viewers']} viewers via the server's "
                             "router / via vilc router beside it",
                             f"{b['publish_us']['p50']:.0f} / {b['publish_us']['p99']:.0f}, {v['publish_us']['p50']:.0f} / "
                             f"{v['publish_us']['p99']:.0f}, {st['publish_us']['p50']:.0f} / {st['publish_us']['p99']:.0f} µs",
                             "", None))
            rows.append(_row(f"tick compute p99 / deadline misses with {r['viewers']} viewers via vilc router beside the "
                             "server", f"{st['compute_us']['p99']:.0f} µs / {st['deadline_misses']}", "", None))
        if "server_cpu" in v:
            rows.append(_row(f"server process CPU with {r['viewers']} viewers over the router vs none (before / after)",
                             f"{v['server_cpu']:.2f} vs {b['server_cpu']:.2f} / {a['server_cpu']:.2f} cores", "", None))
    if "fuzz" in results:
        from vilc.tools import fuzz

        rows += fuzz.markdown_rows(results["fuzz"], _row)
    if "libfranka" in results:
        r = results["libfranka"]
        if "skipped" in r:
            rows.append(_row("libfranka backend against franky-sim", "skipped: " + r["skipped"], "", None))
        else:
            lp, base = r["loop"], r["baseline_raw_pylibfranka"]
            rows.append(_row("libfranka backend against franky-sim: missed robot cycles",
                             f"{lp['robot']['missed_cycles']} in {lp['robot']['robot_cycles']} "
                             f"({lp['robot']['missed_fraction'] * 100:.2f} %) vs raw pylibfranka "
                             f"{base['robot']['missed_cycles']} in {base['robot']['robot_cycles']} "
                             f"({base['robot']['missed_fraction'] * 100:.2f} %); compute p50 / p99 "
                             f"{lp['compute_us']['p50']:.0f} / {lp['compute_us']['p99']:.0f} µs", "", None))
    if "faults" in results:
        from vilc.tools import faults

        rows += faults.markdown_rows(results["faults"], _row)
    return "\n".join(rows)


def run(what: str, seconds: float, json_path: str | None, markdown_from: str | None = None,
        fuzz_messages: int = 100_000, seed: int = 0, fuzz_rate: float = 1000.0) -> int:
    if markdown_from:  # no measuring: the table of an earlier run's JSON
        results = json.loads(Path(markdown_from).read_text())
        print(markdown(results))
        if "inertia" in results:
            from vilc.tools import inertia_study

            print("\n" + inertia_study.markdown(results["inertia"]))
        return 0
    results = {}
    if what in ("loop", "all"):
        results["loop"] = bench_loop(seconds)
    if what in ("skills", "all"):
        results["skills"] = bench_skills(min(seconds, 20.0))
    if what in ("model", "all"):
        results["model"] = bench_model(min(seconds, 20.0))
    if what in ("record", "all"):
        results["record"] = bench_record(max(seconds, 60.0) if what == "all" else seconds)
    if what in ("router", "all"):
        results["router"] = bench_router(min(seconds, 10.0) if what == "all" else seconds)
    if what in ("fuzz", "all"):  # hostile messages on every key while a client holds the arm
        from vilc.tools import fuzz

        results["fuzz"] = fuzz.run(fuzz_messages, seed=seed, rate_hz=fuzz_rate, hostile_window_s=min(seconds, 10.0),
                                   log=lambda m: print(m, file=sys.stderr))
    if what in ("libfranka", "all"):  # skipped, with the reason, without pylibfranka and franky-sim
        results["libfranka"] = bench_libfranka(min(seconds, 20.0) if what == "all" else seconds)
    if what in ("faults", "all"):
        from vilc.tools import faults

        results["faults"] = faults.bench_faults()
    if what in ("inertia", "all"):  # lockstep, so not timed: a stability study of inertia shaping
        from vilc.tools import inertia_study

        results["inertia"] = inertia_study.run()
        print(inertia_study.markdown(results["inertia"]), file=sys.stderr)
    text = json.dumps(results, indent=2)
    print(text)
    print(markdown(results), file=sys.stderr)
    if json_path:
        Path(json_path).write_text(text)
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m vilc.tools.bench libfranka SECONDS``: one benchmark's JSON on one line (the libfranka
    benchmark runs so inside its network namespace); ``vilc bench`` is the command for people."""
    args = sys.argv[1:] if argv is None else argv
    if len(args) == 4 and args[0] == "viewers":  # bench_router's viewer sessions: ENDPOINT TLS_DIR N
        return _viewers_main(args[1], args[2], int(args[3]))
    if len(args) != 2 or args[0] != "libfranka":
        print("usage: python -m vilc.tools.bench libfranka SECONDS   (or: vilc bench --help)", file=sys.stderr)
        return 2
    print(json.dumps(bench_libfranka(float(args[1]))))
    return 0


if __name__ == "__main__":
    sys.exit(main())
