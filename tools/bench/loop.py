"""``vilc bench loop / skills / record / model``: the realtime tick, beside the empty loop of the same run."""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from vilc.client import Arm
from vilc.tools.bench.common import POSTURES, _pct, collect, empty_loop, server_args, tick_stats
from vilc.tools.embedded import EmbeddedServer


def _moves(arm: Arm, stop: threading.Event) -> None:
    i = 0
    while not stop.is_set():
        arm.goto_joints(POSTURES[i % 2], duration=1.5)
        i += 1


def bench_loop(seconds: float = 20.0) -> dict:
    """Tick compute, period jitter and deadline misses in realtime with joint impedance moves,
    beside the empty loop's figures measured right after, in the same run."""
    with EmbeddedServer(clock="realtime", extra=server_args()) as server:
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
    with EmbeddedServer(clock="realtime", extra=server_args()) as server:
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
    with EmbeddedServer(clock="realtime", extra=server_args()) as server:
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
    with EmbeddedServer(clock="realtime", extra=server_args()) as server:
        arm = Arm(connect=server.endpoint)
        time.sleep(1.0)
        T = arm.get_pose()
        n = int(seconds * 100)
        path = np.repeat(T[None], n, axis=0)
        path[:, 1, 3] += 0.04 * np.sin(np.linspace(0, 4 * np.pi, n))
        for name in ("constant", "32x16", "256x128x64", RL_MODEL):
            kw = {}
            if name == RL_MODEL:
                kw["learned_model"] = _rl_model(export.to_proto(M.StiffnessNet(M.architecture("32x16"), np.zeros(18),
                                                                                np.ones(18), z_clip=4.0)))
                if kw["learned_model"] is None:
                    continue
            elif name != "constant":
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
    out["deadline_miss_ratio"] = {k: out[k]["deadline_misses"] / base for k in ("constant", "32x16", "256x128x64", RL_MODEL)
                                  if k in out}
    return out


RL_MODEL = "32x16+rl"  # the imitation network with an RL residual as vilc rl exports it (64, 64, a pose offset)


def _rl_model(imitation):
    """``imitation`` with a residual of vilc rl's shape and random weights; None without the rl extra."""
    try:
        from vilc.gym import models
    except ImportError:  # gymnasium: the rl extra
        return None
    from vilc.protocol import model_pb2

    rng = np.random.default_rng(0)
    layers, width = [], 19
    for i, n in enumerate((64, 64, 6)):
        layers.append(model_pb2.DenseLayer(in_features=width, out_features=n, weight=(rng.normal(size=n * width) * 0.2).tolist(),
                                           bias=(rng.normal(size=n) * 0.1).tolist(),
                                           activation=model_pb2.ACTIVATION_TANH if i < 2 else model_pb2.ACTIVATION_IDENTITY))
        width = n
    res = model_pb2.ResidualPolicy(input_mean=models.OBS_MEAN.tolist(), input_std=models.OBS_STD.tolist(),
                                   input_clip=models.OBS_CLIP, layers=layers, action_clip=1.0, log_range=float(np.log(3.0)),
                                   phase_duration_s=6.5, offset_range=[0.0, 0.0, 0.05])
    return models.with_residual(imitation, res)


# =========================================================================== libfranka against franky-sim
