"""What a loop reports: its events, why it stopped, a client's status, the run's summary.

:class:`LoopReport` keeps the record of one loop (the event log, the stop
reason and fault, the timing windows a client's ``timing reset`` closed) and
reads everything else from the loop through :class:`ReportedLoop`, so that it
needs nothing of the engine but those few read-only facts.
"""

from __future__ import annotations

import math
from dataclasses import asdict
from typing import Any, Protocol

from rwp_twin.control.step import ControlStep
from rwp_twin.jsonio import json_safe
from rwp_twin.runtime.backend import Backend, Measurement
from rwp_twin.runtime.channel import CommandServer
from rwp_twin.runtime.config import LoopConfig
from rwp_twin.runtime.events import EventLog
from rwp_twin.runtime.scheduler import RealtimeStatus, Scheduler
from rwp_twin.runtime.stats import TimingStats
from rwp_twin.runtime.supervisor import MODE_NAMES, Supervisor
from rwp_twin.runtime.tunables import PreparedTunables

_ESTIMATE_NAMES = ("theta", "theta_dot", "wheel_speed", "bias")
_STATE_NAMES = ("wheel_angle", "theta", "wheel_speed", "theta_dot", "current")


class ReportedLoop(Protocol):
    """What a report reads of its loop (the engine is one)."""

    @property
    def t(self) -> float:
        """Loop time of the last tick [s]."""
    @property
    def tick_index(self) -> int:
        """Index of the last tick (−1 before the first)."""
    @property
    def ticks(self) -> int:
        """Ticks run so far."""
    @property
    def measurement(self) -> Measurement | None: ...
    @property
    def step(self) -> ControlStep: ...
    @property
    def supervisor(self) -> Supervisor: ...
    @property
    def prepared(self) -> PreparedTunables: ...
    @property
    def version(self) -> int: ...
    @property
    def config(self) -> LoopConfig: ...
    @property
    def scheduler(self) -> Scheduler: ...
    @property
    def backend(self) -> Backend: ...
    @property
    def server(self) -> CommandServer | None: ...
    @property
    def realtime_status(self) -> RealtimeStatus: ...


class LoopReport:
    """The record of one loop, and the reports made from it."""

    def __init__(self, loop: ReportedLoop) -> None:
        self.loop = loop
        self.events = EventLog()
        """Every event so far (safety ones kept apart: :mod:`rwp_twin.runtime.events`)."""
        self.stop_reason: str | None = None
        """Why the loop stopped or is stopping (None while running); the first reason given."""
        self.faulted = False
        """Whether an exception stopped the loop."""
        self.error: str | None = None
        """The exception that did, as ``Type: message``."""
        self._windows: list[TimingStats] = []
        """Timing of the windows a client's ``timing reset`` closed, oldest first."""
        self._window_start: dict[str, float] | None = None
        """Loop time and tick where the current timing window began (None: at the start)."""

    def request_stop(self, reason: str) -> None:
        """Stop after the current tick (the first reason given is kept)."""
        self.stop_reason = self.stop_reason or reason

    def record_fault(self, exc: Exception) -> None:
        """An exception stopped the loop: keep it, and ask for the stop."""
        self.faulted = True
        self.error = f"{type(exc).__name__}: {exc}"
        self.request_stop(f"fault: {self.error}")

    def safety_events(self) -> list[dict[str, Any]]:
        """Safety and fault events so far, in their own history: no flood of commands can
        push one out (the first 100 and the newest 900 are kept, see
        :mod:`rwp_twin.runtime.events`)."""
        return self.events.safety()

    def reset_timing(self) -> None:
        """Start a new timing window for clients (``timing reset``); the summary keeps the
        whole run's figures beside the window's."""
        loop = self.loop
        self._windows.append(loop.scheduler.stats)
        self._window_start = {"t": loop.t, "tick": loop.tick_index + 1}
        loop.scheduler.reset_stats()

    def status(self) -> dict[str, Any]:
        """What a client sees: mode, time, estimate, tunables, the supervisor's limits (fixed
        for the loop's life), recent safety events."""
        loop = self.loop
        m, step, sup = loop.measurement, loop.step, loop.supervisor
        return {
            "mode": MODE_NAMES[sup.mode],
            "controller_mode": step.mode_name,
            "balance_start": json_safe(step.balance_start),
            "tick": loop.tick_index,
            "t": loop.t,
            "rate": loop.config.rate,
            "current": sup.current,
            "estimate": step.estimate.tolist(),
            "measurement": None if m is None else [m.timestamp, m.theta, m.wheel_angle],
            "tunables": loop.prepared.tunables.to_dict(),
            "gains": loop.prepared.gains(),
            "tunables_version": loop.version,
            "clients": 0 if loop.server is None else loop.server.clients,
            "overruns": loop.scheduler.overruns,
            "limits": asdict(sup.limits),
            "realtime": loop.realtime_status.message,
            "stop_reason": self.stop_reason,
            "safety_events": self.safety_events()[-20:],
            "safety_events_total": self.events.safety_count,
        }

    def summary(self) -> dict[str, Any]:
        """End-of-run report: timing, safety events, final state."""
        loop = self.loop
        return {
            "stop_reason": self.stop_reason,
            "faulted": self.faulted,
            "error": self.error,
            "ticks": loop.ticks,
            "duration": loop.t,
            "rate": loop.config.rate,
            "backend": loop.backend.describe(),
            "limits": asdict(loop.supervisor.limits),
            "realtime": asdict(loop.realtime_status),
            **self._timing_summary(),
            "safety_events": self.safety_events(),
            "safety_events_total": self.events.safety_count,
            "safety_events_dropped": self.events.safety_dropped,
            "final": self._final_state(),
            "tunables": loop.prepared.tunables.to_dict(),
            "gains": loop.prepared.gains(),
            "tunables_version": loop.version,
        }

    def status_line(self) -> str:
        """The live status line (a terminal's: starts with a carriage return)."""
        loop = self.loop
        m, est, sup = loop.measurement, loop.step.estimate, loop.supervisor
        scheduler = loop.scheduler
        late = scheduler.stats.lateness.percentiles((99.0,))[0]
        theta = m.theta if m is not None else math.nan
        return (
            f"\rt {loop.t:7.2f} s  {MODE_NAMES[sup.mode]:<8} {loop.step.mode_name:<8}  "
            f"θ {theta:+.4f} rad  "
            f"θ̇r {est[2]:+8.2f} rad/s  I {sup.current:+6.3f} A  "
            f"late p99 {1e6 * late:6.0f} µs  overruns {scheduler.overruns}"
        )

    def _timing_summary(self) -> dict[str, Any]:
        """``timing`` covers the whole run; ``timing_window`` the window since the last
        ``timing reset`` (None when no client reset it)."""
        current = self.loop.scheduler.stats
        if self._window_start is None:
            return {"timing": current.summary(), "timing_window": None}
        whole = TimingStats.combined([*self._windows, current])
        window = {
            "since_t": self._window_start["t"],
            "since_tick": self._window_start["tick"],
            "resets": len(self._windows),
            **current.summary(),
        }
        return {"timing": whole.summary(), "timing_window": window}

    def _final_state(self) -> dict[str, Any]:
        loop = self.loop
        m, step = loop.measurement, loop.step
        estimate = dict(zip(_ESTIMATE_NAMES, step.estimate.tolist(), strict=True))
        truth = None if m is None else m.true_state
        return {
            "mode": MODE_NAMES[loop.supervisor.mode],
            "controller_mode": step.mode_name,
            "balance_start": json_safe(step.balance_start),
            "current": loop.supervisor.current,
            "estimate": estimate,
            "measured": None if m is None else {"theta": m.theta, "wheel_angle": m.wheel_angle},
            "true_state": None if truth is None else dict(
                zip(_STATE_NAMES, truth.tolist(), strict=True)
            ),
        }
