"""The tick keeps no memory: over 2 000 in-process ticks of the joint-impedance hold (the server's
idle state) what survives them is less than one byte a tick (a leak of a single float per tick would be
16 000 bytes; what does stay is one small object eigenpy sometimes keeps, 66 bytes, once), and the tick's
temporaries stay small.

Measured in a fresh interpreter: tracemalloc sees every thread, and threads that earlier tests left
running (a Zenoh callback, a timer) would allocate in the server's code meanwhile."""

from __future__ import annotations

import json
import mmap
import os
import resource
import subprocess
import sys
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
SERVER = str(ROOT / "server")
TICKS = 2000


def measure() -> dict:
    from tests.unit.harness import Harness

    h = Harness()
    h.run(300)  # warm: first-use caches, the noise block, lazily built arrays
    tracemalloc.start(1)
    try:
        h.run(50)
        before = tracemalloc.take_snapshot()
        start, _ = tracemalloc.get_traced_memory()
        tracemalloc.reset_peak()
        h.run(TICKS)
        after = tracemalloc.take_snapshot()
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    server = tracemalloc.Filter(True, SERVER + "/*")
    diffs = after.filter_traces([server]).compare_to(before.filter_traces([server]), "lineno")
    return {"kept": sum(d.size_diff for d in diffs), "peak_rise": peak - start,
            "where": [str(d) for d in diffs if d.size_diff > 0][:5]}


def test_two_thousand_joint_hold_ticks_keep_no_allocation():
    out = subprocess.run([sys.executable, "-m", "tests.unit.test_tick_memory"], cwd=ROOT, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-3000:]
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r["kept"] < TICKS, f"{r['kept']} bytes allocated by the server's code stayed after {TICKS} ticks: {r['where']}"
    # one tick's temporaries (pinocchio's and eigenpy's result arrays, small keys), not a growing buffer
    assert r["peak_rise"] < 32 * 1024, f"the ticks' peak rose {r['peak_rise']} bytes above the start"


def _resident(a) -> float:
    """The share of array ``a``'s pages that are in memory, from Linux's page map of this process (bit
    63 of each page's entry: present)."""
    page = os.sysconf("SC_PAGE_SIZE")
    first, last = a.ctypes.data // page, (a.ctypes.data + a.nbytes - 1) // page
    with open("/proc/self/pagemap", "rb") as f:
        f.seek(first * 8)
        entries = np.frombuffer(f.read((last - first + 1) * 8), dtype=np.uint64)
    return float(np.mean((entries >> np.uint64(63)) & np.uint64(1)))


def _write_faults(a) -> int:
    """The minor page faults this thread takes writing one byte in every page of array ``a``: what the
    tick that first writes there pays."""
    who = getattr(resource, "RUSAGE_THREAD", resource.RUSAGE_SELF)
    b = a.reshape(-1).view(np.uint8)
    before = resource.getrusage(who).ru_minflt
    b[::os.sysconf("SC_PAGE_SIZE")] = 1
    return resource.getrusage(who).ru_minflt - before


def test_the_telemetry_ring_is_resident_before_the_first_tick():
    """The 30 s ring (about 50 MB, in transparent huge pages: numpy asks for them on arrays this large)
    is faulted in when it is built; left to the ticks that first wrote each 2 MB, it stalled the
    realtime loop for milliseconds every 1.2 s through the server's first 30 s. Two measures, each
    checked first on a fresh anonymous mapping that nothing has touched: the page map's present bits,
    and the page faults that writing it takes. A kernel may blind one (CI's page map once called an
    untouched mapping resident); the test skips only where both are blind."""
    if not Path("/proc/self/pagemap").exists():  # not Linux (the portability tests run elsewhere)
        pytest.skip("residency read from Linux's /proc")
    from vilc.server.telemetry import Telemetry

    tel = Telemetry(30.0, 0.001)
    assert tel.ring.nbytes > 40e6
    untouched = mmap.mmap(-1, tel.ring.nbytes)
    view = np.frombuffer(untouched, dtype=np.uint8)
    lazy = _resident(view)
    control_faults = _write_faults(view)
    del view  # the mapping closes only once no array exports it
    untouched.close()
    if lazy > 0.1 and control_faults < 10:
        pytest.skip(f"neither measure sees a lazy mapping here: the page map reads {lazy:.0%} of an untouched "
                    f"one resident, and writing it took {control_faults} page faults")
    if lazy <= 0.1:
        share = _resident(tel.ring)
        assert share > 0.98, f"{share:.0%} of the ring resident"
    if control_faults >= 10:
        faults = _write_faults(tel.ring)
        assert faults <= max(1, control_faults // 50), \
            f"writing the ring took {faults} page faults (an untouched mapping of its size: {control_faults})"


if __name__ == "__main__":
    print(json.dumps(measure()))
