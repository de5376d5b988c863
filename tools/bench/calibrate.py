"""The machine's speed in one figure, printed by every ``vilc bench``: a fixed pure-Python and a fixed
numpy workload, the shape of the tick's work (small loops, 7x7 and 6x6 linear algebra), min of runs.
Machines of the same kind differ by up to 4x from one day to the next; a figure divided by its run's
calibration compares across them. A virtual machine's host may also take CPU time from it while a
benchmark runs (the "steal" of /proc/stat): :func:`cpu_times` and :func:`steal` measure that share."""

from __future__ import annotations

import os
import time

import numpy as np


def _python_unit() -> float:
    """Branches, float arithmetic and a dict, in a pure-Python loop (10 000 turns)."""
    acc, d = 0.0, {}
    for i in range(10_000):
        x = (i * 0.5) % 7.0
        acc += x * x if i & 1 else -x
        d[i & 63] = acc
    return acc + len(d)


def _numpy_unit(a: np.ndarray, b: np.ndarray, v: np.ndarray) -> float:
    """100 rounds of what a Cartesian tick does to small matrices."""
    s = 0.0
    for _ in range(100):
        m = a @ b.T + np.eye(7)
        x = np.linalg.solve(m, v)
        j = m[:6] @ x
        s += float(np.dot(j, j)) + float(np.linalg.norm(np.cross(j[:3], j[3:])))
    return s


def calibrate(repeats: int = 7) -> dict:
    """µs per workload unit (min over ``repeats``) and the load average while it ran."""
    rng = np.random.default_rng(0)
    a, b, v = rng.standard_normal((7, 7)), rng.standard_normal((7, 7)), rng.standard_normal(7)
    best_py = best_np = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        _python_unit()
        best_py = min(best_py, time.perf_counter() - t)
        t = time.perf_counter()
        _numpy_unit(a, b, v)
        best_np = min(best_np, time.perf_counter() - t)
    return {"python_us": best_py * 1e6, "numpy_us": best_np * 1e6, "load": load()}


def load() -> str:
    """The 1, 5 and 15 minute load averages, as ``uptime`` prints them."""
    try:
        return ", ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        return "unknown"


def cpu_times() -> tuple[int, int] | None:
    """(steal, total) of all CPUs since boot [jiffies], from /proc/stat; None where it cannot be read."""
    try:
        with open("/proc/stat") as f:
            v = [int(x) for x in f.readline().split()[1:9]]
    except (OSError, ValueError):
        return None
    return (v[7] if len(v) == 8 else 0), sum(v)


def steal(before: tuple[int, int] | None, after: tuple[int, int] | None) -> float | None:
    """The share of the CPUs' time that the hypervisor gave to other guests between two readings of
    :func:`cpu_times` (a virtual machine's "steal": a benchmark's wall times scale with it); None where
    either reading is missing or no time passed."""
    if before is None or after is None or after[1] <= before[1]:
        return None
    return (after[0] - before[0]) / (after[1] - before[1])
