"""The realtime clock's slot grid, on a simulated time source: its sleeps, its spin, and what it does
when the loop is held up (lost slots run back to back up to the catch-up, further behind skipped)."""

from __future__ import annotations

import pytest

from vilc.server import clock as clock_mod
from vilc.server.clock import RealtimeClock

PERIOD_S = 0.001


class FakeTime:
    """``perf_counter_ns`` and ``sleep`` for the clock: each look at the time costs 1 us, a sleep
    lasts what it asked for; ``sleeps`` [us] records them."""

    def __init__(self) -> None:
        self.now = 10**12
        self.sleeps: list[float] = []

    def perf_counter_ns(self) -> int:
        self.now += 1_000
        return self.now

    def sleep(self, s: float) -> None:
        self.sleeps.append(s * 1e6)
        self.now += int(s * 1e9)

    def work(self, us: float) -> None:
        """A tick (or a stall) of ``us``."""
        self.now += int(us * 1e3)


@pytest.fixture
def fake(monkeypatch) -> FakeTime:
    t = FakeTime()
    monkeypatch.setattr(clock_mod, "time", t)
    monkeypatch.setattr(clock_mod.os, "sched_yield", lambda: None)
    return t


def test_each_tick_starts_on_the_grid_after_a_sleep_and_a_spin(fake):
    clock = RealtimeClock(PERIOD_S, spin_us=500.0)
    clock.wait()
    start = clock.slot_ns
    for i in range(1, 11):
        fake.work(100.0)
        clock.wait()
        assert clock.slot_ns == start + i * clock.period_ns
        assert clock.slot_ns <= fake.now < clock.slot_ns + 5_000  # spun to the slot, not past it
    assert len(fake.sleeps) == 10 and all(390.0 <= s <= 400.0 for s in fake.sleeps)  # 1000 - 100 - the spin
    assert clock.caught_up == 0 and clock.skipped == 0


def test_a_short_stall_is_caught_up_on_the_same_grid(fake):
    clock = RealtimeClock(PERIOD_S, spin_us=500.0, max_catch_up_s=0.1)
    clock.wait()
    start = clock.slot_ns
    fake.work(30_000.0)  # held up for 30 ms
    waits, at_once = 0, 0
    while True:
        before = fake.now
        clock.wait()
        waits += 1
        assert fake.now < clock.deadline_ns or fake.now - before < 10_000  # a late slot runs at once
        if fake.now - before > 10_000:
            break  # it slept: on the grid again
        at_once += 1
        fake.work(100.0)
    # the first late slot is less than a period behind and runs at once without counting as caught up
    assert clock.skipped == 0 and clock.caught_up == at_once - 1 and 30 <= at_once <= 35
    assert clock.slot_ns - start == waits * clock.period_ns  # one slot per wait: none was lost


def test_a_stall_longer_than_the_catch_up_skips_its_slots(fake):
    clock = RealtimeClock(PERIOD_S, spin_us=500.0, max_catch_up_s=0.005)
    clock.wait()
    start = clock.slot_ns
    fake.work(30_000.0)
    clock.wait()
    assert clock.caught_up == 0 and 28 <= clock.skipped <= 30
    assert clock.slot_ns == start + (clock.skipped + 1) * clock.period_ns  # the slot in progress runs
    fake.work(100.0)
    clock.wait()
    assert clock.slot_ns == start + (clock.skipped + 2) * clock.period_ns and fake.sleeps  # back on the grid


def test_no_catch_up_skips_every_lost_slot(fake):
    clock = RealtimeClock(PERIOD_S, spin_us=500.0)
    clock.wait()
    fake.work(10_000.0)
    clock.wait()
    assert clock.caught_up == 0 and 8 <= clock.skipped <= 10


def test_the_clock_leaves_its_core_idle_however_long_the_tick(fake):
    # Spin the whole period: only min_sleep makes it sleep (a SCHED_FIFO loop that never sleeps is
    # stopped by Linux for up to 50 ms to run the threads it starved).
    clock = RealtimeClock(PERIOD_S, spin_us=1000.0, min_sleep_us=300.0)
    clock.wait()
    for _ in range(5):
        fake.work(500.0)
        clock.wait()
    assert len(fake.sleeps) == 5 and all(abs(s - 300.0) < 1.0 for s in fake.sleeps)
    fake.work(850.0)  # a tick that leaves 150 us: it sleeps only up to the margin before the slot
    clock.wait()
    assert len(fake.sleeps) == 6 and 45.0 <= fake.sleeps[-1] <= 50.0 and clock.skipped == 0
    fake.work(950.0)  # less than the margin left: no sleep
    clock.wait()
    assert len(fake.sleeps) == 6 and clock.skipped == 0
    fake.sleeps.clear()
    spin_only = RealtimeClock(PERIOD_S, spin_us=1000.0, min_sleep_us=0.0)
    spin_only.wait()
    for _ in range(5):
        fake.work(600.0)
        spin_only.wait()
    assert fake.sleeps == []
