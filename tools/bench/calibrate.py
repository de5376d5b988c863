"""The machine's speed in one figure, printed by every ``vilc bench``: a fixed pure-Python and a fixed
numpy workload, the shape of the tick's work (small loops, 7x7 and 6x6 linear algebra), min of runs.
Machines of the same kind differ by up to 4x from one day to the next; a figure divided by its run's
calibration compares across them."""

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
