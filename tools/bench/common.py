"""What every benchmark shares: percentiles, the realtime empty loop, fetching every tick of a run."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from vilc.client import Arm

POSTURES = (
    (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785),
    (0.35, -0.55, 0.25, -2.2, 0.15, 1.75, 0.6),
)


#: settings for every server a benchmark starts (``vilc bench --set KEY=VALUE``, as ``vilc-server --set``)
SERVER_SETTINGS: list[str] = []


def server_args() -> list[str]:
    """The extra command line of every server a benchmark starts: its ``--set`` settings."""
    return [a for kv in SERVER_SETTINGS for a in ("--set", kv)]


def _pct(x: np.ndarray) -> dict:
    if x.size == 0:
        return {"p50": float("nan"), "p99": float("nan"), "max": float("nan")}
    return {"p50": float(np.percentile(x, 50)), "p99": float(np.percentile(x, 99)), "max": float(x.max())}


def empty_loop(seconds: float) -> dict:
    """The realtime clock with no work, in its own process (the same clock code as the server's)."""
    out = subprocess.run([sys.executable, "-m", "vilc.server.daemon", "--benchmark-empty-loop", str(seconds),
                          *server_args()],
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



def _cpu_seconds(pid: int) -> float:
    """User + system CPU time of process ``pid`` so far [s] (/proc/<pid>/stat, Linux)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
