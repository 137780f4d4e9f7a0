"""The loop engine: one tick code path, run in real time or headless.

Per tick, in this order and nothing else::

    backend.poll(now) → backend.latest() → (pending tunables swapped in)
      → ControlStep.tick (estimator, controller) → Supervisor.command → telemetry row

Between ticks, in the slack before the next deadline, the engine's
:class:`~rwp_twin.runtime.idle.IdleWork` answers commands from the channel,
collects garbage if it is due and prints the live status line; each of these
runs only when enough slack remains. A command's effect lands at a tick
boundary, so a tunables snapshot swapped in by one command is in force from
the very next tick.

The engine wires the parts and runs the tick; the rest is its parts':
:class:`~rwp_twin.runtime.runs.LoopRuns` (the life cycle; real time waits on the
:class:`Scheduler`, headless steps the same :meth:`LoopEngine.tick` on a virtual
clock with no waiting),
:class:`~rwp_twin.runtime.mode_band.ModeBand` (the supervisor's tilt band
follows the controller's mode), :class:`~rwp_twin.runtime.report.LoopReport`
(events, stop reason, status, summary) and ``IdleWork``. Each sees the engine
through a narrow protocol of its own, as the commands do
(:class:`~rwp_twin.runtime.command_handler.CommandedLoop`).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, replace
from typing import Any, TextIO

from rwp_twin.control.pendulum_sensor import (
    O_RAW_TILT,
    SensorBlock,
    angle_from_python,
    observer_restart_from_python,
    sensor_block,
)
from rwp_twin.control.step import ControlStep
from rwp_twin.control.swing_up import pendulum_energy
from rwp_twin.params import Params
from rwp_twin.runtime.backend import Backend, Measurement, SimulationControls
from rwp_twin.runtime.channel import CommandServer
from rwp_twin.runtime.command_handler import CommandHandler
from rwp_twin.runtime.config import LoopConfig
from rwp_twin.runtime.experiment import ExperimentRun
from rwp_twin.runtime.idle import IdleWork
from rwp_twin.runtime.mode_band import ModeBand
from rwp_twin.runtime.report import LoopReport
from rwp_twin.runtime.runs import LoopRuns
from rwp_twin.runtime.scheduler import RealtimeStatus, Scheduler
from rwp_twin.runtime.supervisor import MODE_ARMED, SafetyLimits, Supervisor
from rwp_twin.runtime.telemetry import TelemetryWriter
from rwp_twin.runtime.tunables import PreparedTunables, Tunables, beyond_limits, tightened_to


class LoopEngine:
    """Backend, supervisor, control step and telemetry, ticking at ``config.rate``."""

    def __init__(
        self,
        params: Params,
        backend: Backend,
        prepared: PreparedTunables,
        config: LoopConfig,
        *,
        telemetry: TelemetryWriter | None = None,
        server: CommandServer | None = None,
        status_stream: TextIO | None = None,
        scheduler: Scheduler | None = None,
    ) -> None:
        """``scheduler``: the tick schedule (default: ``config``'s rate and spin on
        ``time.monotonic``; a test passes one on a fake clock)."""
        self.params = params
        """The base parameters (tunables may override the flywheel)."""
        self.backend = backend
        self.config = config
        self.period = config.period
        limits = _narrowed(config.limits or SafetyLimits.for_params(params), backend)
        # A controller limit looser than the supervisor's would only mislead clients.
        loose = beyond_limits(prepared.tunables, limits.max_current, limits.tilt_limit)
        prepared = tightened_to(prepared, limits.max_current, limits.tilt_limit)
        self.prepared = prepared
        self.version = 1
        """Serial number of the tunables snapshot in force."""
        self.step = ControlStep(
            prepared.params, prepared.estimator, prepared.controller, self.period
        )
        self.report = LoopReport(self)
        """Events, the stop reason, a client's status and the run's summary."""
        self.supervisor = Supervisor(backend, limits, self.emit)
        self.telemetry = telemetry or TelemetryWriter.private(
            rate=config.rate, seconds=config.ring_seconds
        )
        self.server = server
        self.scheduler = scheduler or Scheduler(self.period, spin=config.spin)
        self.sim: SimulationControls | None = (
            backend if isinstance(backend, SimulationControls) else None
        )
        """The backend's simulation controls, when it is a simulated plant."""
        self._pending: PreparedTunables | None = None
        self._arm_next_tick = config.arm
        self._primed = False
        self._index = -1
        self._ticks = 0
        self._t = 0.0
        self._now = 0.0
        self._measurement: Measurement | None = None
        self._row_clock = time.perf_counter
        self._boards: SensorBlock | None = None
        """The accelerometer observer, while the tunables' pendulum sensor is theirs."""
        self._sensed = (math.nan, math.nan)
        """(the boards' two-sensor tilt, the angle the estimator got) of the last tick [rad]."""
        self._use_sensor(prepared)
        if self.sim is not None:
            self.sim.set_sensors(**_sim_sensors(prepared.tunables))
            if prepared.params != params:
                self.sim.set_params(prepared.params)
        for name, (value, bound) in loose.items():
            self.emit("tunables", "narrowed", f"{name} {value:g} → {bound:g}, the supervisor's")
        self.experiment: ExperimentRun | None = None
        """The identification experiment that replaces the controller's command, if any."""
        if config.experiment is not None:
            self.experiment = ExperimentRun(
                config.experiment, self.supervisor, self.emit, self.request_stop,
                self.report.events, arm=config.arm,
            )  # fmt: skip
            self._arm_next_tick = False  # the experiment arms itself once a reading allows
        self.mode_band = ModeBand(
            self.step, self.supervisor, limits.tilt_limit, self.emit,
            enabled=self.experiment is None,
        )  # fmt: skip
        """The supervisor's tilt band, following the controller's mode."""
        self.mode_band.follow(None, 0.0)
        self.commands = CommandHandler(self)
        self.handle = self.commands.handle
        """``handle(command, args)``: run one client command between ticks."""
        self.idle = IdleWork(
            self.scheduler.clock, config, server, self.handle,
            emit=self.emit, request_stop=self.request_stop, disarm=self.supervisor.disarm,
            simulated=self.sim is not None, status_line=self.report.status_line,
            status_stream=status_stream,
        )  # fmt: skip
        """The work between ticks: the scheduler's ``idle``."""
        self.runs = LoopRuns(self)
        """The life cycle and the two runs (real time, headless)."""
        self.run_realtime = self.runs.run_realtime
        """Run on the wall clock until the duration, a shutdown, a signal or a fault."""
        self.run_headless = self.runs.run_headless
        """``run_headless(ticks)``: ticks on the virtual clock as fast as the CPU allows."""
        self.step_headless = self.runs.step_headless
        """One headless tick on the virtual clock."""
        self.warm_up = self.runs.warm_up
        """Load the compiled code before the first real tick."""
        self.stop = self.runs.stop
        """``stop(reason)``: zero current, disarm, close the backend; idempotent."""

    # --- the tick -----------------------------------------------------------------

    def tick(self, index: int, now: float, t: float, lateness: float) -> None:
        """One tick at loop clock ``now`` [s]; ``t`` [s] loop time, ``lateness`` [s]."""
        started = self._row_clock()
        self._index, self._now, self._t = index, now, t
        self._ticks += 1
        backend = self.backend
        backend.poll(now)
        m = backend.latest()
        self._measurement = m
        if self._pending is not None:
            self._apply(self._pending)
        if self._arm_next_tick:
            self._arm_next_tick = False
            refused = self.supervisor.arm(now, m, "armed at start")
            if refused is not None:
                self.emit("safety", "arm refused", refused)
        step = self.step
        request = 0.0
        read = m
        if m is not None:
            if self._primed:
                self._check_gap(step.interval(m.timestamp))
            # A backend that cannot report the current: what the supervisor last sent.
            applied = self.supervisor.current if math.isnan(m.current) else m.current
            theta = self._pendulum_angle(m, applied)
            if theta != m.theta:
                # The loop acts on what it senses: the supervisor's and the mode band's tilt.
                m = m._replace(theta=theta)
            if not self._primed:
                step.reset(theta, m.wheel_angle, timestamp=m.timestamp)
                self._primed = True
            request = step.tick(
                theta, m.wheel_angle, applied, m.true_state, timestamp=m.timestamp
            )
        request = self.mode_band.follow(m, request)
        # Right after a reset the estimate is NaN by design: only a diverged one is a trip.
        estimate = step.estimate if step.estimating else None
        if self.experiment is not None:
            # The open-loop profile replaces the controller; it does not act on the estimate.
            request, estimate = self.experiment.request(now, m), None
        current = self.supervisor.command(now, m, request, estimate)
        self._write_row(read, request, current, lateness, self._row_clock() - started)

    def _pendulum_angle(self, m: Measurement, applied: float) -> float:
        """The pendulum angle the estimator gets [rad]: the encoder's reading, or the
        accelerometer observer's sensed tilt (reset, as at rest, when the loop is not primed;
        docs/accelerometers.md)."""
        boards = self._boards
        if boards is None or m.accelerometers is None:
            self._sensed = (math.nan, m.theta)
            return m.theta
        boards.hold[: m.accelerometers.shape[0]] = m.accelerometers
        since = self.step.interval(m.timestamp)
        age = m.timestamp - m.accelerometers_at
        if age > self.supervisor.limits.stale_limit:
            # Boards gone quiet: the observer would run on a reading ever older. Its
            # angle is held (no step) and an armed loop trips, as on a stale encoder.
            since = 0.0
            if self.supervisor.armed:
                self.supervisor.trip("stale accelerometers", (
                    f"the newest accelerometer sample is {1e3 * age:.1f} ms older than the "
                    f"encoders' (limit {1e3 * self.supervisor.limits.stale_limit:.1f} ms)"))
        if self._primed:
            theta = angle_from_python(*boards, m.theta, applied, since)
        else:
            theta = observer_restart_from_python(*boards, m.theta)
        self._sensed = (float(boards.out[O_RAW_TILT]), theta)
        return theta

    def _use_sensor(self, prepared: PreparedTunables) -> None:
        """Build the accelerometer observer of ``prepared`` (None for the encoder); a loop
        whose backend reports no accelerometers keeps the encoder and says so."""
        if prepared.tunables.pendulum_sensor != "accelerometers":
            self._boards = None
            return
        if not getattr(self.backend, "accelerometers", False):
            self._boards = None
            self.emit("tunables", "pendulum sensor",
                      f"backend {self.backend.name} reports no accelerometer readings: the "
                      "pendulum stays on its encoder")
            return
        self._boards = sensor_block(prepared.params, "accelerometers")

    def _check_gap(self, interval: float) -> None:
        """Trip after ``max_missed_periods`` periods without a sample, and start the estimator
        afresh from this one: integrating its model over so long a gap would be guesswork."""
        missed = round(interval / self.period) - 1
        limit = self.config.max_missed_periods
        if not missed >= limit:
            return
        reason = (
            f"{1e3 * interval:.1f} ms since the last sample: {missed} periods of "
            f"{1e3 * self.period:g} ms missed (limit {limit})"
        )
        if self.supervisor.armed:
            self.supervisor.trip("missed ticks", reason)
        else:
            self.emit("timing", "missed ticks", reason)
        self._primed = False

    def _write_row(
        self, m: Measurement | None, request: float, current: float, lateness: float, compute: float
    ) -> None:
        nan = math.nan
        est = self.step.estimate
        sup = self.supervisor
        truth = m.true_state if m is not None else None
        if m is None:
            measured = (nan, nan, nan, nan)
        else:
            measured = (m.theta, m.wheel_angle, self._now - m.timestamp, m.current)
        if truth is None:
            true_values = (nan, nan, nan, nan, nan, nan)
        else:
            bias = self.sim.sensor_bias() if self.sim is not None else nan
            true_values = (truth[1], truth[3], truth[0], truth[2], truth[4], bias)
        row = (
            self._index, self._t, lateness, compute, self.scheduler.overruns,
            measured[0], measured[1], measured[2],
            est[0], est[1], est[2], est[3],
            request, current, measured[3], sup.wheel_speed,
            1.0 if sup.mode == MODE_ARMED else 0.0, sup.mode, self.version,
            *true_values, self.step.mode, self.step.balance_start,
            pendulum_energy.py_func(self.prepared.params.a1, est[0], est[1]),
            *(self._sensed if m is not None else (nan, nan)),
        )
        self.telemetry.write(row, self._now)
        if compute > 0.0:
            self.scheduler.stats.compute.add(compute)

    def _apply(self, prepared: PreparedTunables) -> None:
        """Swap a snapshot in (at a tick boundary); records what changed."""
        old = self.prepared
        if prepared.estimator != old.estimator:
            self.step.configure(
                estimator=prepared.estimator, reset=prepared.estimator.kind != old.estimator.kind
            )
        if prepared.controller != old.controller:
            self.step.configure(controller=prepared.controller)
        sensor = prepared.tunables.pendulum_sensor
        if sensor != old.tunables.pendulum_sensor or (
                sensor != "encoder" and prepared.params != old.params):
            self._use_sensor(prepared)
            # Another angle (or another observer model): the estimator starts afresh from it.
            self._primed = False
        if self.sim is not None:
            sensors = _sim_sensors(prepared.tunables)
            if sensors != _sim_sensors(old.tunables):
                self.sim.set_sensors(**sensors)
            if prepared.params != old.params:
                self.sim.set_params(prepared.params)
        self.prepared = prepared
        self._pending = None
        self.version += 1
        before_d, after_d = old.tunables.to_dict(), prepared.tunables.to_dict()
        changed = {k: [before_d[k], v] for k, v in after_d.items() if before_d[k] != v}
        self.emit("tunables", "applied", f"snapshot {self.version}", changes=changed)

    def write_last_row(self, t: float | None) -> None:
        """After the shutdown: one row at the next index with zero request, at loop time
        ``t`` [s] (``None``: the index's own time on the virtual clock)."""
        self._index += 1
        self._t = self._index * self.period if t is None else t
        self._write_row(self._measurement, 0.0, self.supervisor.current, 0.0, 0.0)

    # --- what commands need ----------------------------------------------------------

    @property
    def now(self) -> float:
        """Loop clock time of the last tick [s]."""
        return self._now

    @property
    def measurement(self) -> Measurement | None:
        """The measurement of the last tick."""
        return self._measurement

    @property
    def next_tick(self) -> int:
        """Index of the tick that a change made now takes effect at."""
        return self._index + 1

    def queue_tunables(self, prepared: PreparedTunables) -> int:
        """Swap ``prepared`` in at the start of the next tick; the version it will have."""
        self._pending = prepared
        return self.version + 1

    def restart_estimation(self, *, encoder_moved: bool = True) -> None:
        """Re-initialise the estimator from the next measurement; when the encoder readings
        jumped (a plant reset: ``encoder_moved``), the supervisor forgets their history too."""
        self._primed = False
        if encoder_moved:
            self.supervisor.restart_speed()
            # The last reading is of the plant before the jump: an arm pipelined right
            # behind a reset must wait for a reading of the new state, not pass on the old.
            self._measurement = None

    def request_stop(self, reason: str) -> None:
        """Stop after the current tick (the first reason given is kept)."""
        self.report.request_stop(reason)

    def emit(self, kind: str, what: str, reason: str, **details: Any) -> None:
        """Record one event at the current tick, in the report and the telemetry."""
        record = {"t": self._t, "tick": self._index, "kind": kind, "what": what, "reason": reason}
        record.update(details)
        self.report.events.add(record)
        self.telemetry.event(record)

    @property
    def realtime_status(self) -> RealtimeStatus:
        """What the operating system granted of real-time scheduling."""
        return self.runs.status

    # --- what the report reads ------------------------------------------------------

    @property
    def t(self) -> float:
        """Loop time of the last tick [s] (after a real-time run: its length)."""
        return self._t

    @property
    def tick_index(self) -> int:
        """Index of the last tick (−1 before the first)."""
        return self._index

    @property
    def ticks(self) -> int:
        """Ticks run so far."""
        return self._ticks


def _sim_sensors(tunables: Tunables) -> dict[str, Any]:
    """The simulated-sensor tunables as ``SimulationControls.set_sensors`` takes them."""
    return {
        "bias": tunables.sensor_bias,
        "noise_std": tunables.noise_std,
        "pendulum_cpr": tunables.pendulum_cpr,
        "wheel_cpr": tunables.wheel_cpr,
    }


def _narrowed(limits: SafetyLimits, backend: Backend) -> SafetyLimits:
    """``limits`` tightened by the backend's own (``safety_overrides()``, optional): the
    stricter of the two values wins, so a rig file can only make the loop safer."""
    overrides = getattr(backend, "safety_overrides", None)
    if overrides is None:
        return limits
    current = asdict(limits)
    tighter = {k: min(current[k], float(v)) for k, v in overrides().items() if k in current}
    return replace(limits, **tighter)
