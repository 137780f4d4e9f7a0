"""The loop's waiting between ticks, on a fake clock: no wait may end after the spin point.

Issue 20, item 1: the command channel waited on ``selectors`` (epoll), which rounds a
timeout up to whole milliseconds, so an idle call with 0.3–1 ms left slept past the
deadline (a real 1 kHz loop woke 275 µs late at the median). Here the scheduler, the
engine's idle work and the channel run on one fake clock; the channel's ``poll(2)`` is
a fake that waits what CPython's ``poll`` would (a timeout in ms, rounded up), and every
wait records where it was asked to end.
"""

from __future__ import annotations

import math
import random

import pytest

from rwp_twin.params import rig
from rwp_twin.runtime.backend import SimBackend
from rwp_twin.runtime.channel import CommandServer
from rwp_twin.runtime.config import LoopConfig
from rwp_twin.runtime.engine import LoopEngine
from rwp_twin.runtime.scheduler import Scheduler
from rwp_twin.runtime.tunables import Tunables, prepare

SLEEP_OVERSHOOT = 100e-6
"""Latest wake-up of a sleep or a poll here [s]: within the 150 µs spin (a quiet machine)."""


class FakeTime:
    """One clock for everything: moves a little on each read, and by what a wait waits."""

    def __init__(self, seed: int) -> None:
        self.now = 100.0
        self.rng = random.Random(seed)
        self.wake_point = math.nan
        """The spin point of the tick being waited for [s]."""
        self.overruns: list[tuple[str, float]] = []
        """(wait, how far past the spin point it was asked to end [s])."""

    def clock(self) -> float:
        self.now += 1e-7
        return self.now

    def wait(self, kind: str, seconds: float) -> None:
        end = self.now + max(seconds, 0.0)
        if end > self.wake_point:
            self.overruns.append((kind, end - self.wake_point))
        self.now = end + self.rng.uniform(0.0, SLEEP_OVERSHOOT)

    def sleep(self, seconds: float) -> None:
        self.wait("sleep", seconds)


class FakePoll:
    """``select.poll()`` on the fake clock: nothing ever arrives, and ``poll(timeout)``
    waits ``timeout`` ms rounded up, as CPython's does (0: returns at once)."""

    def __init__(self, time: FakeTime) -> None:
        self.time = time

    def register(self, fd: int, eventmask: int, /) -> None:
        pass

    def unregister(self, fd: int, /) -> None:
        pass

    def poll(self, timeout: float, /) -> list[tuple[int, int]]:
        if timeout > 0:
            self.time.wait("poll", math.ceil(timeout) * 1e-3)
        return []


@pytest.mark.parametrize("rate", [1000.0, 400.0, 100.0])
def test_no_wait_between_ticks_ends_after_the_spin_point(tmp_path, rate):
    fake = FakeTime(seed=int(rate))
    params = rig()
    config = LoopConfig(rate=rate)
    prepared = prepare(Tunables.defaults(params), params, config.period)
    backend = SimBackend(params, fixed_step=config.period, rng_seed=1)
    server = CommandServer(tmp_path / "idle.sock", poller=lambda: FakePoll(fake))
    scheduler = Scheduler(config.period, spin=config.spin, clock=fake.clock, sleep=fake.sleep)
    engine = LoopEngine(params, backend, prepared, config, server=server, scheduler=scheduler)
    calls: list[int] = []

    def idle(budget: float) -> bool:
        calls[-1] += 1
        return engine.idle(budget)

    work = random.Random(7)
    try:
        scheduler.start()
        for k in range(2000):
            fake.wake_point = scheduler.deadline(k) - scheduler.spin
            calls.append(0)
            index, _ = scheduler.wait(idle)
            assert index == k, f"tick {k} was skipped"
            assert not fake.overruns, (
                f"tick {k}: {fake.overruns[0][0]} asked to end "
                f"{1e6 * fake.overruns[0][1]:.0f} µs after the spin point")
            fake.now += work.uniform(0.0, 0.7 * config.period)  # the tick's own work
    finally:
        server.close()
    stats = scheduler.stats
    worst = stats.lateness.percentiles((100.0,))[0]
    assert stats.late_ticks == 0 and worst < 1e-6, (
        f"{stats.late_ticks} late ticks, worst {1e6 * worst:.1f} µs late")
    # Whole milliseconds polled, then one look, then the fine sleep: the loop never spins
    # on an empty channel (a spin here would call idle thousands of times a tick).
    assert max(calls) <= 3, f"idle called up to {max(calls)} times in one tick"
