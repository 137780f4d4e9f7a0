"""The real-time runtime: the loop process, its supervisor, telemetry, recording and clients.

Modules (user documentation: docs/runtime.md):

- :mod:`~rwp_twin.runtime.backend`: the Backend protocol, Measurement, SimBackend;
- :mod:`~rwp_twin.runtime.supervisor`: safety limits and the only path to the backend;
  :mod:`~.tilt_band`, the pendulum envelope in which current may flow; :mod:`~.safety_bounds`,
  the largest limits a loop may be given;
- :mod:`~rwp_twin.runtime.scheduler`: absolute schedule, SCHED_FIFO, gc; :mod:`~.stats`;
- :mod:`~rwp_twin.runtime.config`: how a loop runs (rate, duration, limits, client policy);
- :mod:`~rwp_twin.runtime.tunables`: the run-time snapshot, validated and prepared;
- :mod:`~rwp_twin.runtime.engine`: the wiring and the tick (ControlStep inside);
  its parts :mod:`~.runs` (the life cycle, run in real time or headless),
  :mod:`~.mode_band` (tilt band by controller mode), :mod:`~.report` (events, status,
  summary), :mod:`~.idle` (work between ticks), :mod:`~.command_handler` (what clients may
  ask, carried out between ticks) and :mod:`~.experiment` (an identification
  profile in place of the controller);
- :mod:`~rwp_twin.runtime.telemetry`: the shared-memory ring over :mod:`~.shm` (segments,
  the directory where loops announce themselves); :mod:`~.events`, the event history;
- :mod:`~rwp_twin.runtime.channel`, :mod:`~.discovery`: commands and finding a loop by name;
- :mod:`~rwp_twin.runtime.recorder`: recordings on disk and their loader;
- :mod:`~rwp_twin.runtime.process`: LoopSpec, open_loop, start_loop_process, LoopClient;
  :mod:`~.lifetime` (what a loop does when its starter dies) and :mod:`~.signals`
  (SIGTERM and SIGINT as a stop at the next tick);
- :mod:`~rwp_twin.runtime.faults`: fault injection through the backend interface.

The names below are imported on first use, so that a light client (a recorder
reading the ring) does not pay for the control-design imports.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "Backend": "backend",
    "Measurement": "backend",
    "SimBackend": "backend",
    "SafetyLimits": "supervisor",
    "Supervisor": "supervisor",
    "Tunables": "tunables",
    "LoopConfig": "config",
    "LoopEngine": "engine",
    "TelemetryReader": "telemetry",
    "TELEMETRY_COLUMNS": "telemetry",
    "Recording": "recorder",
    "load_recording": "recorder",
    "LoopSpec": "process",
    "LoopClient": "process",
    "LoopProcess": "process",
    "open_loop": "process",
    "start_loop_process": "process",
    "FaultInjector": "faults",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'rwp_twin.runtime' has no attribute {name!r}")
    return getattr(importlib.import_module(f"rwp_twin.runtime.{module}"), name)
