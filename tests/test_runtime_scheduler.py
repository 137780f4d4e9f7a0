"""Scheduler on a fake clock (no drift, overruns skipped), histogram percentiles, RT request."""

from __future__ import annotations

import errno
import os
import random

import numpy as np
import pytest

from rwp_twin.runtime import scheduler as scheduler_module
from rwp_twin.runtime.scheduler import Scheduler, request_realtime, validate_rate
from rwp_twin.runtime.stats import LogHistogram

PERIOD = 1e-3


class FakeClock:
    """Time that moves only when read (by ``step``) or when the loop 'sleeps'."""

    def __init__(self, start: float = 100.0, step: float = 1e-7) -> None:
        self.now = start
        self.step = step

    def __call__(self) -> float:
        self.now += self.step
        return self.now


def test_absolute_schedule_does_not_drift_under_jittery_work_and_sleep():
    clock = FakeClock()
    rng = random.Random(1)
    scheduler = Scheduler(PERIOD, spin=150e-6, clock=clock)

    def sleep_with_overshoot(budget: float) -> None:
        clock.now += budget + rng.uniform(0.0, 120e-6)  # a sleep that wakes late, within spin

    origin = scheduler.start()
    for k in range(20_000):
        index, wake = scheduler.wait(sleep_with_overshoot)
        assert index == k
        # Every tick starts at its own absolute deadline: errors never accumulate.
        assert 0.0 <= wake - (origin + k * PERIOD) < 1e-6
        clock.now += rng.uniform(0.0, 0.8 * PERIOD)  # the tick's work
    stats = scheduler.stats.summary()
    assert stats["overruns"] == 0 and stats["late_ticks"] == 0
    assert stats["period_us"]["mean"] == pytest.approx(1000.0, abs=1e-3)


def test_an_overrun_skips_missed_deadlines_instead_of_queueing_them():
    clock = FakeClock()
    scheduler = Scheduler(PERIOD, spin=150e-6, clock=clock)

    def sleep(budget: float) -> None:
        clock.now += budget

    origin = scheduler.start()
    indices = []
    for _ in range(12):
        index, _ = scheduler.wait(sleep)
        indices.append(index)
        if index == 5:
            clock.now += 3.5 * PERIOD  # tick 5's work runs into the period of tick 8
    # Deadlines 6 and 7 passed entirely: skipped. Tick 8 runs at once, half a period late.
    assert indices[:8] == [0, 1, 2, 3, 4, 5, 8, 9]
    assert scheduler.stats.overruns == 2
    assert scheduler.stats.late_ticks == 1
    assert scheduler.deadline(8) == origin + 8 * PERIOD


def test_an_idle_that_is_done_leaves_the_rest_to_the_schedulers_own_fine_sleep():
    """Idle returns True: called again; False: the scheduler sleeps exactly to the spin point
    (a coarse call such as poll(2) never has to wait a sub-millisecond remainder)."""
    clock = FakeClock()
    sleeps: list[tuple[float, float]] = []  # (asked to end at, spin point)

    def sleep(seconds: float) -> None:
        sleeps.append((clock.now + seconds, wake_point))
        clock.now += seconds

    scheduler = Scheduler(PERIOD, spin=150e-6, clock=clock, sleep=sleep)
    budgets: list[float] = []

    def idle(budget: float) -> bool:
        budgets.append(budget)
        clock.now += 100e-6  # some work
        return len(budgets) < 3  # twice "more may come", then done

    origin = scheduler.start()
    wake_point = origin - 150e-6
    index, wake = scheduler.wait(idle)
    assert index == 0 and 0.0 <= wake - origin < 1e-6
    assert len(budgets) == 3, "an idle that returned False was called again"
    assert budgets[0] > budgets[1] > budgets[2] > 0.0
    (end, point), = sleeps
    assert end == pytest.approx(point, abs=1e-12), "the remainder did not end at the spin point"


def test_histogram_percentiles_match_numpy_within_one_bin():
    rng = np.random.default_rng(3)
    samples = rng.lognormal(mean=np.log(20e-6), sigma=1.0, size=20_000)
    hist = LogHistogram()
    for value in samples:
        hist.add(float(value))
    for q in (50.0, 90.0, 99.0, 99.9):
        exact = float(np.percentile(samples, q, method="inverted_cdf"))
        # Reported as the upper edge of a 1 %-wide bin: never below, at most 1 % above.
        assert exact <= hist.percentile(q) * (1 + 1e-12)
        assert hist.percentile(q) <= exact * 1.0101
    assert hist.maximum == samples.max()
    assert hist.count == samples.size
    summary = hist.summary_us()
    assert summary["max"] == pytest.approx(1e6 * samples.max())
    assert summary["mean"] == pytest.approx(1e6 * samples.mean())


def test_histogram_of_nothing_is_nan():
    assert np.isnan(LogHistogram().percentile(99.0))


@pytest.mark.parametrize("rate", [100.0, 1000.0, 2000.0])
def test_rates_in_range_are_accepted(rate):
    assert validate_rate(rate) == rate


@pytest.mark.parametrize("rate", [99.0, 2001.0, 0.0, float("nan")])
def test_rates_out_of_range_are_rejected_with_the_range(rate):
    with pytest.raises(ValueError, match="outside 100–2000 Hz"):
        validate_rate(rate)


def test_refused_realtime_priority_says_how_to_grant_it(monkeypatch):
    def refuse(*args):
        raise PermissionError(errno.EPERM, os.strerror(errno.EPERM))

    monkeypatch.setattr(scheduler_module.os, "sched_setscheduler", refuse)
    status = request_realtime(50)
    assert not status.granted
    assert "refused" in status.message
    assert "ulimit -r" in status.message and "cap_sys_nice" in status.message


def test_priority_zero_does_not_ask():
    status = request_realtime(0)
    assert not status.granted and status.requested == 0


def test_lock_memory_says_what_it_did_and_never_raises(monkeypatch):
    import subprocess
    import sys

    from rwp_twin.runtime import scheduler

    # In a child: a lock that succeeds would hold all of this test process's memory.
    child = subprocess.run(
        [sys.executable, "-c",
         "from rwp_twin.runtime.scheduler import lock_memory; print(lock_memory().message)"],
        capture_output=True, text=True, timeout=60, check=True,
    )
    assert child.stdout.startswith(("memory locked", "memory not locked")), child.stdout
    # Without privilege and with a small limit it does not even try (MCL_FUTURE would make
    # later allocations fail), and says how to allow it.
    monkeypatch.setattr(scheduler.os, "geteuid", lambda: 1000)
    monkeypatch.setattr(scheduler.resource, "getrlimit", lambda _: (8192 * 1024, 8192 * 1024))
    refused = scheduler.lock_memory()
    assert not refused.locked and "ulimit -l is 8192 KiB" in refused.message
