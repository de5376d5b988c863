"""The realtime clock of the 1 kHz loop, and the loop thread's priority.

Each tick starts on a 1 ms grid of the monotonic clock — sleep (releasing the GIL for the network
threads) until shortly before the slot, then spin to it. A tick that ends after its slot is a deadline
miss. A loop held up (the machine stalled it: a VM's vCPU descheduled, a thread preempted while it
held the GIL) runs the slots it lost back to back, so that simulated time keeps to wall time; a loop
held up longer than the catch-up skips them. See :mod:`vilc.server.loop` for the loop itself.
"""

from __future__ import annotations

import ctypes
import os
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from vilc.server.config import ServerConfig


def raise_priority(nice: int, rt_priority: int = 0) -> tuple[str, str]:
    """Give the calling (loop) thread precedence over the other threads; returns what was granted
    (``"fifo"``, ``"nice"`` or ``""``) and a line for the log.

    ``rt_priority`` > 0: ``SCHED_FIFO`` at that priority (1–99; needs root, CAP_SYS_NICE or an
    ``rtprio`` limit at least that high, and an RT budget in the process's cgroup), as libfranka's own
    control threads run. A FIFO thread that wakes takes its core at once from any ordinary thread (a
    sleep's overshoot p99: 119 µs against 3.1 ms at nice -10, on this project's 2-core VM at load 8);
    the kernel's RT throttling (``sched_rt_runtime_us``) still leaves the core to others for part of
    every second. Refused, it falls back to ``nice`` < 0 (a larger CFS share); refused again, the
    thread stays as it is. Without either, a thread that wakes on the loop's core may keep it for a
    whole scheduler slice (several ms on a 2-core machine).
    """
    denied = []
    if rt_priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(rt_priority))  # 0: the calling thread
            return "fifo", f"loop thread at SCHED_FIFO priority {rt_priority}"
        except (PermissionError, OSError, AttributeError) as exc:
            denied.append(f"SCHED_FIFO {rt_priority} ({exc})")
    if nice < 0:
        try:
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), nice)
            return "nice", f"loop thread at nice {nice}" + (f" (denied {denied[0]})" if denied else "")
        except (PermissionError, OSError, AttributeError) as exc:
            denied.append(f"nice {nice} ({exc})")
    if not denied:
        return "", "priority left as is"
    return "", (f"could not raise the loop's priority: denied {', '.join(denied)}; deadline misses may rise under "
                "load (run as root, or give the user an rtprio limit of 80: '@realtime - rtprio 99' in /etc/security/limits.conf)")


def reduce_timer_slack() -> None:
    """Ask Linux for 1 ns timer slack (default 50 µs), so sleeps end closer to their deadline."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(29, 1, 0, 0, 0)  # PR_SET_TIMERSLACK
    except (OSError, AttributeError):  # not Linux
        pass


#: the realtime clock's shortest margin between the end of a sleep and the slot (a FIFO sleep's overshoot)
SLEEP_MARGIN_NS = 100_000


class RealtimeClock:
    """Paces ticks on a fixed grid; counts deadline misses. ``idle``: short work (taking a stream
    message, tens of µs) done while spinning towards the slot, and once more at the slot: a message
    that arrived in the last turn of the spin is used by this tick, not the next one (a margin before
    the slot would hold back every message that lands in it by a whole period — the stream latency's
    p99)."""

    def __init__(self, period_s: float, spin_us: float, max_catch_up_s: float = 0.0, min_sleep_us: float = 0.0) -> None:
        self.period_ns = int(round(period_s * 1e9))
        self.spin_ns = int(spin_us * 1e3)
        self.min_sleep_ns = int(min_sleep_us * 1e3)
        self.catch_up_ns = int(max_catch_up_s * 1e9)
        self.idle: Callable[..., None] | None = None  # idle(at_slot=False)
        self.slot_ns = 0  # start of the current tick's slot
        self.caught_up = 0  # ticks run late, back to back, for slots the loop was held up in
        self.skipped = 0  # slots skipped after being held up longer than the catch-up allows

    @classmethod
    def from_config(cls, config: ServerConfig) -> RealtimeClock:
        """The clock of ``config``'s tick, spin, shortest sleep and catch-up."""
        return cls(config.tick_s, config.spin_us, config.max_catch_up_ms * 1e-3, config.min_sleep_us)

    def reset(self) -> None:
        """Start the slot grid again at the next wait (after a pause)."""
        self.slot_ns = 0

    def wait(self) -> None:
        """Sleep, then spin, to the next slot of the period grid, calling ``idle`` on each turn of the
        spin. A slot already past runs at once (``caught_up``) while the loop is no more than the
        catch-up behind; further behind, the lost slots are skipped (``skipped``)."""
        now = time.perf_counter_ns()
        if self.slot_ns == 0:
            self.slot_ns = now
            return
        nxt = self.slot_ns + self.period_ns
        if now > nxt + self.period_ns:  # a whole slot or more lost
            if now - nxt <= self.catch_up_ns:
                self.caught_up += 1
                if self.idle is not None:
                    self.idle(True)
                self.slot_ns = nxt
                return
            lost = (now - nxt) // self.period_ns
            self.skipped += lost
            nxt += lost * self.period_ns
        remaining = nxt - now
        # sleep until the spin, and at least min_sleep whatever the tick took (up to the margin)
        rest = max(remaining - self.spin_ns, min(self.min_sleep_ns, remaining - SLEEP_MARGIN_NS))
        if rest > 0:
            time.sleep(rest * 1e-9)
        # Spin to the slot: the core stays awake (a tick after a deep sleep runs up to 3x slower on a
        # VM); each turn yields the GIL to the network threads (measured best of spin styles here).
        idle = self.idle
        while time.perf_counter_ns() < nxt:
            if idle is not None:
                idle()
            os.sched_yield()
        if idle is not None:
            idle(True)
        self.slot_ns = nxt

    @property
    def deadline_ns(self) -> int:
        """The end of the current slot [ns, perf_counter], 0 before the first."""
        return self.slot_ns + self.period_ns if self.slot_ns else 0


def empty_loop_benchmark(seconds: float, config: ServerConfig) -> dict[str, Any]:
    """The same realtime clock with no work, at the loop thread's priority and spin (``config``'s):
    this machine's own pacing limit, for ``vilc bench``.

    Returns period statistics [us], deadline misses (a tick whose slot started late by more than a
    period, or that ended after its slot) over ``seconds``, and the priority granted.
    """
    import numpy as np

    reduce_timer_slack()
    priority, _ = raise_priority(config.loop_nice, config.loop_rt_priority)
    period_s = config.tick_s
    clock = RealtimeClock.from_config(config)
    n = int(seconds / period_s)
    starts = np.zeros(n, dtype=np.int64)
    misses = 0
    for i in range(n):
        clock.wait()
        starts[i] = time.perf_counter_ns()
        if starts[i] > clock.deadline_ns:
            misses += 1
    periods = np.diff(starts) / 1e3
    return {
        "ticks": n,
        "seconds": seconds,
        "period_us": {"p50": float(np.percentile(periods, 50)), "p99": float(np.percentile(periods, 99)),
                      "max": float(periods.max())},
        "period_jitter_p99_us": float(np.percentile(np.abs(periods - period_s * 1e6), 99)),
        "deadline_misses": misses + clock.skipped,
        "caught_up_slots": clock.caught_up,
        "skipped_slots": clock.skipped,
        "priority": priority or "ordinary",
    }
