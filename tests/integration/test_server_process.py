"""The server process: its threads' priorities, and a start that fails leaves nothing behind.

The realtime loop thread, and the two threads that take the GIL between its ticks, run under
SCHED_FIFO where the process may (root or CAP_SYS_NICE); the lockstep loop, which has no deadline,
takes only a nice below 0 and leaves the CPU to the others."""

from __future__ import annotations

import os
import threading
import time

import pytest

from vilc.server import loop as loop_mod
from vilc.tools.embedded import EmbeddedServer


def _may_use_fifo() -> bool:
    """Whether this process may take SCHED_FIFO, asked as the server asks (in a thread that then ends)."""
    result: list[str] = []
    t = threading.Thread(target=lambda: result.append(loop_mod.raise_priority(0, 1)[0]))
    t.start()
    t.join()
    return result[0] == "fifo"


def _threads(pid: int) -> list[tuple[str, int, int, int]]:
    """(name, policy, rt priority, nice) of each thread of ``pid``."""
    out = []
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            name = open(f"/proc/{pid}/task/{tid}/comm").read().strip()
            out.append((name, os.sched_getscheduler(int(tid)), os.sched_getparam(int(tid)).sched_priority,
                        os.getpriority(os.PRIO_PROCESS, int(tid))))
        except (FileNotFoundError, ProcessLookupError):
            pass  # a thread that ended meanwhile
    return out


@pytest.mark.timeout(120)
def test_the_realtime_loop_runs_under_sched_fifo_and_the_lockstep_loop_does_not():
    fifo_ok = _may_use_fifo()
    with EmbeddedServer(clock="realtime") as rt, EmbeddedServer(clock="lockstep") as ls:
        rt_threads, ls_threads = _threads(rt.proc.pid), _threads(ls.proc.pid)
    fifo = [t for t in rt_threads if t[1] == os.SCHED_FIFO]
    if fifo_ok:
        # the loop thread at 80; the query pump and the outbox, which take the GIL between ticks, just below
        assert sorted(prio for _, _, prio, _ in fifo) == [70, 70, 80], rt_threads
    else:
        assert fifo == []
    # no thread of the lockstep server runs under SCHED_FIFO; its loop thread alone may take nice -10
    assert all(p == os.SCHED_OTHER for _, p, _, _ in ls_threads), ls_threads
    assert sum(n < 0 for _, _, _, n in ls_threads) <= 1, ls_threads
    assert all(p == os.SCHED_OTHER for t in rt_threads if t not in fifo for p in [t[1]]), rt_threads


def test_a_refused_sched_fifo_falls_back_to_nice_then_to_nothing(monkeypatch):
    def refuse(*args):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    calls: list[int] = []
    monkeypatch.setattr(os, "setpriority", lambda which, who, nice: calls.append(nice))
    granted, line = loop_mod.raise_priority(-10, 80)
    assert granted == "nice" and calls == [-10] and "denied SCHED_FIFO 80" in line
    monkeypatch.setattr(os, "setpriority", refuse)
    granted, line = loop_mod.raise_priority(-10, 80)
    assert granted == "" and "SCHED_FIFO 80" in line and "nice -10" in line and "rtprio" in line
    assert loop_mod.raise_priority(0, 0) == ("", "priority left as is")


def test_a_server_whose_start_fails_is_not_left_running(monkeypatch):
    """An error while waiting for the server to answer (here Zenoh's, as a loaded machine gave one) stops it."""
    import subprocess

    import zenoh

    from vilc.tools import embedded

    started: list[subprocess.Popen] = []
    real_popen = subprocess.Popen

    def popen(*a, **kw):
        started.append(real_popen(*a, **kw))
        return started[-1]

    class Failing:
        def __init__(self, *a, **kw):
            time.sleep(0.5)
            raise zenoh.ZError("close operation timed out!")

    monkeypatch.setattr(embedded.subprocess, "Popen", popen)
    monkeypatch.setattr(embedded, "Arm", Failing)
    with pytest.raises(zenoh.ZError):
        embedded.EmbeddedServer(clock="realtime")
    assert len(started) == 1 and started[0].poll() is not None  # stopped, by its own PID
