"""The tick keeps no memory: over 1 000 in-process ticks of the joint-impedance hold (the server's
idle state) nothing allocated in a tick survives it, and the tick's temporaries stay small."""

from __future__ import annotations

import tracemalloc
from pathlib import Path

from tests.unit.harness import Harness

SERVER = str(Path(__file__).resolve().parents[2] / "server")


def test_a_thousand_joint_hold_ticks_keep_no_allocation():
    h = Harness()
    h.run(300)  # warm: first-use caches, the noise block, lazily built arrays
    tracemalloc.start(1)
    try:
        h.run(50)
        before = tracemalloc.take_snapshot()
        start, _ = tracemalloc.get_traced_memory()
        tracemalloc.reset_peak()
        h.run(1000)
        after = tracemalloc.take_snapshot()
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    server = tracemalloc.Filter(True, SERVER + "/*")
    kept = sum(d.size_diff for d in after.filter_traces([server]).compare_to(before.filter_traces([server]), "lineno"))
    assert kept <= 0, f"{kept} bytes allocated by the server's code stayed after 1000 ticks"
    # one tick's temporaries (pinocchio's and eigenpy's result arrays, small keys), not a growing buffer
    assert peak - start < 32 * 1024, f"the ticks' peak rose {peak - start} bytes above the start"
