"""Fixed-rate tick schedule, real-time priority and garbage collection for the loop.

Deadlines are absolute, ``start + k·period`` computed by multiplication, so
the schedule cannot drift however late single ticks are. Each wait sleeps until
``spin`` seconds before the deadline (a sleep can overshoot by tens of µs on a
loaded machine), then busy-waits on the clock to the deadline itself. A tick
that starts a whole period or more late skips the deadlines it missed instead
of queueing them: they are counted as overruns.

The sleep is ``time.sleep`` (``clock_nanosleep``, to the ns): the only wait
fine enough to end at the spin point. Idle work between ticks (commands,
garbage collection) may wait on coarser calls only for whole parts of its
budget; the remainder it hands back to the scheduler (see :meth:`Scheduler.wait`).
"""

from __future__ import annotations

import ctypes
import gc
import os
import resource
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass

from rwp_twin.runtime.stats import TimingStats

DEFAULT_SPIN = 150e-6
"""Busy-wait before each deadline [s]: covers a normal-priority sleep's usual overshoot."""
MIN_RATE, MAX_RATE = 100.0, 2000.0
"""Loop rates the runtime accepts [Hz]."""
GRANT_HINT = (
    "grant it with `ulimit -r 99` (rtprio in /etc/security/limits.conf), "
    "`sudo setcap cap_sys_nice+ep <the venv's python, resolved>`, or run as root; "
    "see docs/runtime.md"
)

Clock = Callable[[], float]
Sleep = Callable[[float], None]
Idle = Callable[[float], bool]
"""``idle(budget) -> again``: see :meth:`Scheduler.wait`."""


class Scheduler:
    """Deadlines every ``period`` seconds on ``clock`` (monotonic seconds)."""

    def __init__(
        self,
        period: float,
        *,
        spin: float = DEFAULT_SPIN,
        clock: Clock = time.monotonic,
        sleep: Sleep = time.sleep,
    ) -> None:
        """``sleep(seconds)`` must wait on ``clock`` (tests pass a fake pair)."""
        if not period > 0:
            raise ValueError(f"period must be positive, got {period!r}")
        self.period = period
        self.spin = spin
        self.clock = clock
        self.sleep = sleep
        self.stats = TimingStats(period)
        """Timing since the start or the last :meth:`reset_stats`."""
        self.overruns = 0
        """Deadlines skipped since the start (never reset)."""
        self.origin = float("nan")
        """Deadline of tick 0 on ``clock`` [s]."""
        self._next = 0

    def start(self) -> float:
        """Put tick 0 one period from now; returns its deadline [s]."""
        self.origin = self.clock() + self.period
        self._next = 0
        return self.origin

    def deadline(self, index: int) -> float:
        """Absolute deadline of tick ``index`` [s]."""
        return self.origin + index * self.period

    def wait(self, idle: Idle | None = None) -> tuple[int, float]:
        """Wait for the next deadline; returns (tick index, wake-up time [s]).

        ``idle(budget)`` is called instead of sleeping while more than ``spin``
        remains; it must return within ``budget`` seconds. It returns True to be
        called again (it did some work, or waited part of its budget, and more
        may come), False when it has nothing more to do before this deadline: the
        scheduler then sleeps the rest itself. So an idle that waits on a coarse
        call (``poll(2)``: whole ms) waits only whole parts of its budget and
        leaves the remainder to this fine sleep, and never spins.
        """
        index = self._next
        deadline = self.origin + index * self.period
        wake_at = deadline - self.spin
        clock, sleep = self.clock, self.sleep
        now = clock()
        while now < wake_at:
            if idle is None:
                sleep(wake_at - now)
            elif not idle(wake_at - now):
                idle = None  # nothing more before this deadline: the fine sleep takes the rest
            now = clock()
        while now < deadline:
            now = clock()
        lateness = now - deadline
        skipped = 0
        if lateness >= self.period:
            latest = max(int((now - self.origin) / self.period), index + 1)
            skipped = latest - index
            index = latest
        self.overruns += skipped
        self.stats.record_wake(now, lateness, skipped)
        self._next = index + 1
        return index, now

    def reset_stats(self) -> None:
        """Start a new measurement window (the overrun total carries on)."""
        self.stats = TimingStats(self.period)


def validate_rate(rate: float) -> float:
    """``rate`` [Hz] if it is within 100–2000 Hz, else ValueError saying so."""
    if not (MIN_RATE <= rate <= MAX_RATE):
        raise ValueError(
            f"loop rate {rate!r} Hz is outside {MIN_RATE:g}–{MAX_RATE:g} Hz "
            "(below 100 Hz the pendulum outruns the loop; above 2 kHz Python cannot keep up)"
        )
    return float(rate)


@dataclass(frozen=True)
class RealtimeStatus:
    """What the OS granted when the loop asked for real-time priority."""

    requested: int
    """SCHED_FIFO priority asked for (0: not asked)."""
    granted: bool
    """Whether the process now runs under SCHED_FIFO."""
    message: str
    """One line for the user."""


def request_realtime(priority: int) -> RealtimeStatus:
    """Ask for SCHED_FIFO at ``priority`` (1–99) for this process; never raises.

    Once granted, the process's memory is locked too (:func:`lock_memory`): a
    real-time priority is worth little while a tick can wait on a page fault.

    SCHED_RESET_ON_FORK keeps children (a recorder, a compiler) at normal priority.
    """
    if priority <= 0:
        return RealtimeStatus(0, False, "real-time priority not requested: normal priority")
    try:
        policy = os.SCHED_FIFO | getattr(os, "SCHED_RESET_ON_FORK", 0)
        os.sched_setscheduler(0, policy, os.sched_param(priority))
    except AttributeError:
        return RealtimeStatus(priority, False, "SCHED_FIFO is not available on this OS")
    except OSError as exc:
        reason = exc.strerror or str(exc)
        return RealtimeStatus(
            priority,
            False,
            f"SCHED_FIFO priority {priority} refused ({reason}): running at normal priority; "
            + GRANT_HINT,
        )
    memory = lock_memory()
    return RealtimeStatus(
        priority, True, f"running at SCHED_FIFO priority {priority}; {memory.message}"
    )


MCL_CURRENT, MCL_FUTURE, MCL_ONFAULT = 1, 2, 4
"""mlockall(2) flags (Linux)."""


@dataclass(frozen=True)
class MemoryLockStatus:
    """Whether this process's memory is locked in RAM."""

    locked: bool
    message: str
    """One line for the user."""


def lock_memory() -> MemoryLockStatus:
    """Lock every page of this process in RAM, now and later (``mlockall``); never raises.

    A real-time loop must not wait for the kernel to read a page back: a memory
    reclaimer (kswapd, or DAMON's pageout scheme on virtual machines) drops cold
    file-backed pages, code included, and the next tick that runs that code stalls
    for milliseconds on a major fault. Only asked for when the limit allows locking
    everything (root, CAP_IPC_LOCK or an unlimited ``ulimit -l``): with a small
    limit, MCL_FUTURE would turn later allocations into failures. MCL_ONFAULT
    locks pages as they are touched instead of reading in every mapping at once.
    """
    soft, _ = resource.getrlimit(resource.RLIMIT_MEMLOCK)
    if os.geteuid() != 0 and soft != resource.RLIM_INFINITY:
        return MemoryLockStatus(
            False,
            f"memory not locked (ulimit -l is {soft // 1024} KiB): a reclaimed page can stall "
            "a tick; `ulimit -l unlimited` or CAP_IPC_LOCK lets the loop lock it",
        )
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        mlockall = libc.mlockall
    except (OSError, AttributeError):
        return MemoryLockStatus(False, "memory not locked: mlockall is not available here")
    for flags in (MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT, MCL_CURRENT | MCL_FUTURE):
        if mlockall(flags) == 0:
            return MemoryLockStatus(True, "memory locked (mlockall)")
    reason = os.strerror(ctypes.get_errno())
    return MemoryLockStatus(False, f"memory not locked (mlockall: {reason})")


def pin_to_cpu(cpu: int) -> None:
    """Run this process on CPU ``cpu`` only; ValueError naming the CPUs that exist."""
    available = sorted(os.sched_getaffinity(0))
    if cpu not in available:
        raise ValueError(f"cpu {cpu} is not available (this process may use {available})")
    os.sched_setaffinity(0, {cpu})


@contextmanager
def gc_paused() -> Iterator[None]:
    """Automatic garbage collection off; everything alive now frozen out of later scans."""
    was_enabled = gc.isenabled()
    gc.collect()
    gc.freeze()
    gc.disable()
    try:
        yield
    finally:
        gc.unfreeze()
        if was_enabled:
            gc.enable()


class IdleCollector:
    """Collects garbage only in a tick's slack: generation 0 each second, all each minute.

    The loop allocates no reference cycles in steady state, so these passes
    find little; they exist so that a rare cycle (an exception's traceback, a
    client's command) cannot accumulate over a long run.
    """

    BUDGET = 300e-6
    """Slack a collection needs before it is attempted [s]."""

    def __init__(self, now: float) -> None:
        self._young_due = now + 1.0
        self._full_due = now + 60.0

    def maybe_collect(self, now: float, budget: float) -> bool:
        """Collect if one is due and ``budget`` [s] allows; True when it did."""
        if budget < self.BUDGET or now < self._young_due:
            return False
        if now >= self._full_due:
            gc.collect()
            self._full_due = now + 60.0
        else:
            gc.collect(0)
        self._young_due = now + 1.0
        return True
