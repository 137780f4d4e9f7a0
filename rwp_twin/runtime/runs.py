"""How a loop runs: in real time on the scheduler, or headless on a virtual clock.

:class:`LoopRuns` owns a loop's life cycle (start, guarded ticks, the fault path,
the one idempotent stop) and the two ways of running it; the engine it drives
keeps only the wiring and the tick. It sees the engine through
:class:`RunnableLoop`, so a run needs nothing of it but the tick, its clock
and the parts a stop must reach (supervisor, telemetry, report).
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

from rwp_twin.control.step import ControlStep
from rwp_twin.runtime.backend import Backend
from rwp_twin.runtime.config import LoopConfig
from rwp_twin.runtime.idle import IdleWork
from rwp_twin.runtime.report import LoopReport
from rwp_twin.runtime.scheduler import (
    RealtimeStatus,
    Scheduler,
    gc_paused,
    pin_to_cpu,
    request_realtime,
)
from rwp_twin.runtime.signals import stop_signals
from rwp_twin.runtime.supervisor import Supervisor
from rwp_twin.runtime.telemetry import (
    STATE_FAULTED,
    STATE_RUNNING,
    STATE_STOPPED,
    TelemetryWriter,
)
from rwp_twin.runtime.tunables import PreparedTunables


class RunnableLoop(Protocol):
    """What a run drives of its loop (the engine is one)."""

    period: float
    config: LoopConfig
    backend: Backend
    supervisor: Supervisor
    telemetry: TelemetryWriter
    scheduler: Scheduler
    report: LoopReport
    idle: IdleWork
    prepared: PreparedTunables

    @property
    def now(self) -> float:
        """Loop clock time of the last tick [s]."""
    @property
    def tick_index(self) -> int:
        """Index of the last tick (−1 before the first)."""
    def tick(self, index: int, now: float, t: float, lateness: float) -> None:
        """One tick at loop clock ``now`` [s]."""
    def write_last_row(self, t: float | None) -> None:
        """After the shutdown: one row at the next index, at loop time ``t`` [s] (``None``:
        the index's own time on the virtual clock)."""
    def emit(self, kind: str, what: str, reason: str, **details: Any) -> None:
        """Record one event."""
    def request_stop(self, reason: str) -> None:
        """Stop after the current tick (the first reason is kept)."""


class LoopRuns:
    """The life cycle of one loop and its two runs; one per engine."""

    def __init__(self, loop: RunnableLoop) -> None:
        self._loop = loop
        self._stopped = False
        self._realtime = False
        self.status = RealtimeStatus(0, False, "headless: no real-time scheduling")
        """What the operating system granted of real-time scheduling."""

    # --- headless ---------------------------------------------------------------

    def step_headless(self) -> None:
        """One headless tick on the virtual clock (one period after the last); faults stop
        the loop."""
        loop = self._loop
        if loop.report.stop_reason is not None:
            raise RuntimeError(f"the loop has stopped: {loop.report.stop_reason}")
        index = loop.tick_index + 1
        # Summed period by period, as the simulated plant sums its clock: the sample
        # intervals the estimator sees are then the runner's to the last bit.
        now = 0.0 if index == 0 else loop.now + loop.period
        if index == 0:
            self._start()
        self._guarded(loop.tick, index, now, now, 0.0)

    def run_headless(self, ticks: int) -> dict[str, Any]:
        """``ticks`` headless ticks as fast as the CPU allows (or until a stop); the summary."""
        report = self._loop.report
        try:
            for _ in range(ticks):
                if report.stop_reason is not None:
                    break
                self.step_headless()
            self._loop.request_stop("ticks done")
        finally:
            self.stop("interrupted")
        return report.summary()

    # --- real time ----------------------------------------------------------------

    def run_realtime(self) -> dict[str, Any]:
        """Run on the wall clock until the duration, a shutdown, a signal or a fault."""
        loop = self._loop
        config = loop.config
        self._realtime = True
        self.status = request_realtime(config.rt_priority)
        if config.rt_priority > 0 and not self.status.granted:
            print(f"rwp-twin loop: {self.status.message}", file=sys.stderr)
        if config.cpu is not None:
            pin_to_cpu(config.cpu)
        self.warm_up()
        scheduler = loop.scheduler
        last = None if config.duration is None else round(config.duration * config.rate) - 1
        report, idle = loop.report, loop.idle
        with stop_signals(loop.request_stop), gc_paused():
            origin = scheduler.start()
            idle.start(origin)
            self._start()
            try:
                while report.stop_reason is None:
                    index, wake = scheduler.wait(idle)
                    lateness = wake - scheduler.deadline(index)
                    self._guarded(loop.tick, index, wake, wake - origin, lateness)
                    if last is not None and index >= last:
                        loop.request_stop("duration reached")
            except KeyboardInterrupt:
                loop.request_stop("interrupted (SIGINT)")
            except Exception as exc:  # idle work failed: as unsafe as a failed tick
                self.fault(exc)
            finally:
                self._stop(reason="interrupted", t=scheduler.clock() - origin)
        return report.summary()

    def warm_up(self) -> None:
        """Make the first real tick as fast as the others: numba loads compiled code on a
        function's first call, which takes milliseconds (seconds when it compiles, on a
        cold cache). :func:`~rwp_twin.runtime.process.open_loop` calls it before the loop
        announces itself, so that a client that finds the loop gets answers; the run calls
        it again just before its first tick (cheap by then), for the backend's sake."""
        loop = self._loop
        prepared = loop.prepared
        spare = ControlStep(prepared.params, prepared.estimator, prepared.controller, loop.period)
        spare.reset(0.0, 0.0)
        spare.tick(0.0, 0.0, 0.0, np.zeros(5))
        warm_up = getattr(loop.backend, "warm_up", None)
        if warm_up is not None:
            warm_up(loop.period)

    # --- the life cycle -------------------------------------------------------------

    def _start(self) -> None:
        loop = self._loop
        loop.telemetry.set_state(STATE_RUNNING)
        loop.emit("status", "started", f"loop at {loop.config.rate:g} Hz")

    def _guarded(self, tick: Callable[[int, float, float, float], None], *args: Any) -> None:
        try:
            tick(*args)
        except Exception as exc:
            self.fault(exc)

    def fault(self, exc: Exception) -> None:
        """Zero current, disarm, report once, and stop the loop."""
        self._loop.supervisor.fault(exc)
        self._loop.report.record_fault(exc)

    def stop(self, reason: str) -> None:
        """Zero current, disarm, close the backend, write the last row; idempotent."""
        self._stop(reason=reason, t=None)

    def _stop(self, *, reason: str, t: float | None) -> None:
        if self._stopped:
            return
        self._stopped = True
        loop = self._loop
        loop.request_stop(reason)
        loop.supervisor.shutdown(loop.report.stop_reason or reason)
        loop.write_last_row(t if self._realtime else None)
        loop.telemetry.set_state(STATE_FAULTED if loop.report.faulted else STATE_STOPPED)
