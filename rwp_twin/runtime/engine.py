"""The loop engine: one tick code path, run in real time or headless.

Per tick, in this order and nothing else::

    backend.poll(now) → backend.latest() → (pending tunables swapped in)
      → ControlStep.tick (estimator, controller) → Supervisor.command → telemetry row

Between ticks, in the slack before the next deadline, the engine answers
commands from the channel, collects garbage if it is due and prints the live
status line; each of these runs only when enough slack remains. A command's
effect lands at a tick boundary, so a tunables snapshot swapped in by one
command is in force from the very next tick.

Real time (:meth:`LoopEngine.run_realtime`) waits on the :class:`Scheduler`;
headless (:meth:`LoopEngine.run_headless`, :meth:`LoopEngine.step`) steps the
same :meth:`LoopEngine.tick` on a virtual clock with no waiting.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from typing import Any, TextIO

import numpy as np

from rwp_twin.controller_layout import MODE_BALANCE, MODE_CATCH, MODE_IDLE, MODE_SWING_UP
from rwp_twin.loop import ControlStep
from rwp_twin.params import Params
from rwp_twin.runtime.backend import Backend, Measurement, SimulationControls
from rwp_twin.runtime.channel import POLL_RESOLUTION, CommandServer
from rwp_twin.runtime.commands import CommandHandler
from rwp_twin.runtime.config import LoopConfig
from rwp_twin.runtime.events import EventLog
from rwp_twin.runtime.experiment import ExperimentRun
from rwp_twin.runtime.lifetime import ParentWatch
from rwp_twin.runtime.scheduler import (
    IdleCollector,
    RealtimeStatus,
    Scheduler,
    gc_paused,
    pin_to_cpu,
    request_realtime,
)
from rwp_twin.runtime.signals import stop_signals
from rwp_twin.runtime.stats import TimingStats
from rwp_twin.runtime.supervisor import MODE_ARMED, MODE_NAMES, SafetyLimits, Supervisor
from rwp_twin.runtime.telemetry import (
    STATE_FAULTED,
    STATE_RUNNING,
    STATE_STOPPED,
    TelemetryWriter,
)
from rwp_twin.runtime.tilt_band import TiltBand
from rwp_twin.runtime.tunables import PreparedTunables, Tunables, beyond_limits, tightened_to
from rwp_twin.swing_up_law import pendulum_energy

IDLE_WORK_BUDGET = 300e-6
"""Slack that must remain before the engine does any idle work (a command, gc, status) [s]."""
_ESTIMATE_NAMES = ("theta", "theta_dot", "wheel_speed", "bias")
_STATE_NAMES = ("wheel_angle", "theta", "wheel_speed", "theta_dot", "current")


@dataclass
class _Clients:
    """Tracks whether any client is connected, for ``on_clients_gone``."""

    alone_since: float | None = None
    acted: bool = False


@dataclass
class _Status:
    stop_reason: str | None = None
    faulted: bool = False
    error: str | None = None
    events: EventLog = field(default_factory=EventLog)
    timing_windows: list[TimingStats] = field(default_factory=list)
    """Timing of the windows a client's ``timing reset`` closed, oldest first."""
    window_start: dict[str, float] | None = None
    """Loop time and tick where the current timing window began (None: at the start)."""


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
    ) -> None:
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
        self.supervisor = Supervisor(backend, limits, self.emit)
        self._controller_mode = -1
        """The controller mode the supervisor's tilt band was last set for (−1: none yet)."""
        self._upright = TiltBand(0.0, limits.tilt_limit, "balance")
        """The band of catch and balance (built once: the check runs every tick)."""
        self.telemetry = telemetry or TelemetryWriter.private(
            rate=config.rate, seconds=config.ring_seconds
        )
        self.server = server
        self.scheduler = Scheduler(self.period, spin=config.spin)
        self.sim: SimulationControls | None = (
            backend if isinstance(backend, SimulationControls) else None
        )
        """The backend's simulation controls, when it is a simulated plant."""
        self.realtime_status = RealtimeStatus(0, False, "headless: no real-time scheduling")
        self._status = _Status()
        self._clients = _Clients()
        self._pending: PreparedTunables | None = None
        self._arm_next_tick = config.arm
        self._primed = False
        self._stopped = False
        self._realtime = False
        self._index = -1
        self._ticks = 0
        self._t = 0.0
        self._now = 0.0
        self._measurement: Measurement | None = None
        self._row_clock = time.perf_counter
        self._status_stream = status_stream
        self._next_status = 0.0
        self._collector: IdleCollector | None = None
        self.parent_watch: ParentWatch | None = None
        """What to do when the process that started the loop dies (set by the launcher)."""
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
                self._status.events, arm=config.arm,
            )  # fmt: skip
            self._arm_next_tick = False  # the experiment arms itself once a reading allows
        self.follow_controller_mode(None, 0.0)
        self.commands = CommandHandler(self)
        self.handle = self.commands.handle
        """``handle(command, args)``: run one client command between ticks."""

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
        if m is not None:
            if self._primed:
                self._check_gap(step.interval(m.timestamp))
            if not self._primed:
                step.reset(m.theta, m.wheel_angle, timestamp=m.timestamp)
                self._primed = True
            # A backend that cannot report the current: what the supervisor last sent.
            applied = self.supervisor.current if math.isnan(m.current) else m.current
            request = step.tick(
                m.theta, m.wheel_angle, applied, m.true_state, timestamp=m.timestamp
            )
        request = self.follow_controller_mode(m, request)
        # Right after a reset the estimate is NaN by design: only a diverged one is a trip.
        estimate = step.estimate if step.estimating else None
        if self.experiment is not None:
            # The open-loop profile replaces the controller; it does not act on the estimate.
            request, estimate = self.experiment.request(now, m), None
        current = self.supervisor.command(now, m, request, estimate)
        self._write_row(m, request, current, lateness, self._row_clock() - started)

    def follow_controller_mode(self, m: Measurement | None, request: float) -> float:
        """Move the supervisor's tilt band with the controller's mode; the request to send.

        Idle and swing-up may turn through the full circle; catch and balance keep to
        ±tilt_limit. The controller judges a fall on its estimate, the supervisor on the
        measured tilt: when the measurement is beyond the cut-off first, the controller's
        after-fall policy is applied here, before the supervisor's check, so that with
        ``after_fall = swing-up`` the loop pumps again instead of tripping (0 A for this
        one tick), and with ``disarm`` it disarms. Only a change of mode moves the band, so
        a band set for another purpose stays while the mode does; an identification
        experiment (which replaces the controller's command) keeps its own band.
        """
        if self.experiment is not None:
            return request
        step = self.step
        mode = step.mode
        upright = self._upright
        if (m is not None and (mode == MODE_CATCH or mode == MODE_BALANCE)
                and step.controller.after_fall != "stay" and not upright.contains(m.theta)):
            step.fall()
            if step.mode != mode:
                request = 0.0
            mode = step.mode
        if mode == self._controller_mode:
            return request
        before, self._controller_mode = self._controller_mode, mode
        swinging = mode in (MODE_IDLE, MODE_SWING_UP)
        band = TiltBand(0.0, None, "swing-up") if swinging else upright
        self.supervisor.set_band(band, f"controller {step.mode_name}")
        if before in (MODE_CATCH, MODE_BALANCE) and mode == MODE_IDLE:
            self.supervisor.disarm("the pendulum fell (after_fall = disarm)")
        if before >= 0:
            self.emit("controller", "mode", step.mode_name)
        return request

    def set_controller_mode(self, name: str) -> None:
        """Switch the controller to mode ``name`` now (a client's request); ValueError if the
        name is unknown. The tilt band follows at once, so an arm right after is judged by it."""
        self.step.set_mode(name)
        self.follow_controller_mode(None, 0.0)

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

    # --- runs -----------------------------------------------------------------------

    def step_headless(self) -> None:
        """One headless tick on the virtual clock (one period after the last); faults stop
        the loop."""
        if self._status.stop_reason is not None:
            raise RuntimeError(f"the loop has stopped: {self._status.stop_reason}")
        index = self._index + 1
        # Summed period by period, as the simulated plant sums its clock: the sample
        # intervals the estimator sees are then the runner's to the last bit.
        now = 0.0 if index == 0 else self._now + self.period
        if index == 0:
            self._start()
        self._guarded(self.tick, index, now, now, 0.0)

    def run_headless(self, ticks: int) -> dict[str, Any]:
        """``ticks`` headless ticks as fast as the CPU allows (or until a stop); the summary."""
        try:
            for _ in range(ticks):
                if self._status.stop_reason is not None:
                    break
                self.step_headless()
            self.request_stop("ticks done")
        finally:
            self.stop("interrupted")
        return self.summary()

    def run_realtime(self) -> dict[str, Any]:
        """Run on the wall clock until the duration, a shutdown, a signal or a fault."""
        config = self.config
        self._realtime = True
        self.realtime_status = request_realtime(config.rt_priority)
        if config.rt_priority > 0 and not self.realtime_status.granted:
            print(f"rwp-twin loop: {self.realtime_status.message}", file=sys.stderr)
        if config.cpu is not None:
            pin_to_cpu(config.cpu)
        self.warm_up()
        scheduler = self.scheduler
        last = None if config.duration is None else round(config.duration * config.rate) - 1
        with stop_signals(self.request_stop), gc_paused():
            origin = scheduler.start()
            self._collector = IdleCollector(origin)
            self._next_status = origin
            self._start()
            try:
                while self._status.stop_reason is None:
                    index, wake = scheduler.wait(self.idle_work)
                    lateness = wake - scheduler.deadline(index)
                    self._guarded(self.tick, index, wake, wake - origin, lateness)
                    if last is not None and index >= last:
                        self.request_stop("duration reached")
            except KeyboardInterrupt:
                self.request_stop("interrupted (SIGINT)")
            except Exception as exc:  # idle work failed: as unsafe as a failed tick
                self._fault(exc)
            finally:
                self._t = scheduler.clock() - origin
                self.stop("interrupted")
        return self.summary()

    def warm_up(self) -> None:
        """Make the first real tick as fast as the others: numba loads compiled code on a
        function's first call, which takes milliseconds (seconds when it compiles, on a
        cold cache). :func:`~rwp_twin.runtime.process.open_loop` calls it before the loop
        announces itself, so that a client that finds the loop gets answers; the run calls
        it again just before its first tick (cheap by then), for the backend's sake."""
        prepared = self.prepared
        spare = ControlStep(prepared.params, prepared.estimator, prepared.controller, self.period)
        spare.reset(0.0, 0.0)
        spare.tick(0.0, 0.0, 0.0, np.zeros(5))
        warm_up = getattr(self.backend, "warm_up", None)
        if warm_up is not None:
            warm_up(self.period)

    def _start(self) -> None:
        self.telemetry.set_state(STATE_RUNNING)
        self._clients.alone_since = None
        self.emit("status", "started", f"loop at {self.config.rate:g} Hz")

    def _guarded(self, tick: Callable[[int, float, float, float], None], *args: Any) -> None:
        try:
            tick(*args)
        except Exception as exc:
            self._fault(exc)

    def _fault(self, exc: Exception) -> None:
        """Zero current, disarm, report once, and stop the loop."""
        self.supervisor.fault(exc)
        self._status.faulted = True
        self._status.error = f"{type(exc).__name__}: {exc}"
        self.request_stop(f"fault: {self._status.error}")

    def stop(self, reason: str) -> None:
        """Zero current, disarm, close the backend, write the last row; idempotent."""
        if self._stopped:
            return
        self._stopped = True
        self.request_stop(reason)
        self.supervisor.shutdown(self._status.stop_reason or reason)
        self._index += 1
        if not self._realtime:
            self._t = self._index * self.period
        self._write_row(self._measurement, 0.0, self.supervisor.current, 0.0, 0.0)
        self.telemetry.set_state(STATE_FAULTED if self._status.faulted else STATE_STOPPED)

    # --- idle work ----------------------------------------------------------------

    def idle_work(self, budget: float) -> bool:
        """Between ticks (the scheduler's ``idle``): one piece of idle work, or a wait for
        commands. True to be called again; False lets the scheduler sleep the rest.

        Work is done only while more than :data:`IDLE_WORK_BUDGET` remains of ``budget``
        [s]. The wait for commands is what is left beyond that, in whole milliseconds
        (``poll(2)``'s step, rounded down): with less than a millisecond to spare the
        channel is only looked at and the scheduler's fine sleep takes the rest, so no wait
        ends after the spin point, and the loop does not spin on an empty channel.
        """
        if budget <= IDLE_WORK_BUDGET:
            return False
        now = self.scheduler.clock()
        if self._collector is not None and self._collector.maybe_collect(now, budget):
            return True
        if self._status_stream is not None and now >= self._next_status:
            self._print_status()
            self._next_status = now + (self.config.status_interval or 1.0)
            return True
        self._check_clients(now)
        if self.parent_watch is not None:
            self.parent_watch.check(now, self)
        if self.server is None:
            return False
        allowed = budget - IDLE_WORK_BUDGET
        handled = self.server.serve(self.handle, allowed)
        # After a wait of whole milliseconds, look again; after a mere look, sleep.
        return handled > 0 or allowed >= POLL_RESOLUTION

    def _check_clients(self, now: float) -> None:
        """Apply ``on_clients_gone`` once every client that ever attached has gone."""
        if self.server is None or self.server.clients > 0 or self.server.connections == 0:
            self._clients.alone_since, self._clients.acted = None, False
            return
        if self._clients.alone_since is None:
            self._clients.alone_since = now
        config = self.config
        if self._clients.acted or now - self._clients.alone_since < config.client_timeout:
            return
        self._clients.acted = True
        reason = f"no client connected for {config.client_timeout:g} s"
        if config.on_clients_gone == "disarm":
            self.supervisor.disarm(reason)
        elif config.on_clients_gone == "shutdown":
            self.request_stop(reason)

    def _print_status(self) -> None:
        m, est, sup = self._measurement, self.step.estimate, self.supervisor
        late = self.scheduler.stats.lateness.percentiles((99.0,))[0]
        theta = m.theta if m is not None else math.nan
        line = (
            f"\rt {self._t:7.2f} s  {MODE_NAMES[sup.mode]:<8} {self.step.mode_name:<8}  "
            f"θ {theta:+.4f} rad  "
            f"θ̇r {est[2]:+8.2f} rad/s  I {sup.current:+6.3f} A  "
            f"late p99 {1e6 * late:6.0f} µs  overruns {self.scheduler.overruns}"
        )
        stream = self._status_stream
        assert stream is not None
        try:
            stream.write(line)
            stream.flush()
        except OSError:  # a closed terminal or pipe: the loop carries on without status
            self._status_stream = None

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
        self._status.stop_reason = self._status.stop_reason or reason

    # --- events and reports -------------------------------------------------------

    def emit(self, kind: str, what: str, reason: str, **details: Any) -> None:
        record = {"t": self._t, "tick": self._index, "kind": kind, "what": what, "reason": reason}
        record.update(details)
        self._status.events.add(record)
        self.telemetry.event(record)

    def status(self) -> dict[str, Any]:
        """What a client sees: mode, time, estimate, tunables, the supervisor's limits (fixed
        for the loop's life), recent safety events."""
        m = self._measurement
        return {
            "mode": MODE_NAMES[self.supervisor.mode],
            "controller_mode": self.step.mode_name,
            "balance_start": _json_number(self.step.balance_start),
            "tick": self._index,
            "t": self._t,
            "rate": self.config.rate,
            "current": self.supervisor.current,
            "estimate": self.step.estimate.tolist(),
            "measurement": None if m is None else [m.timestamp, m.theta, m.wheel_angle],
            "tunables": self.prepared.tunables.to_dict(),
            "tunables_version": self.version,
            "clients": 0 if self.server is None else self.server.clients,
            "overruns": self.scheduler.overruns,
            "limits": asdict(self.supervisor.limits),
            "realtime": self.realtime_status.message,
            "stop_reason": self._status.stop_reason,
            "safety_events": self.safety_events()[-20:],
            "safety_events_total": self._status.events.safety_count,
        }

    def safety_events(self) -> list[dict[str, Any]]:
        """Safety and fault events so far, in their own history: no flood of commands can
        push one out (the first 100 and the newest 900 are kept, see
        :mod:`rwp_twin.runtime.events`)."""
        return self._status.events.safety()

    def reset_timing(self) -> None:
        """Start a new timing window for clients (``timing reset``); the summary keeps the
        whole run's figures beside the window's."""
        status = self._status
        status.timing_windows.append(self.scheduler.stats)
        status.window_start = {"t": self._t, "tick": self._index + 1}
        self.scheduler.reset_stats()

    def _timing_summary(self) -> dict[str, Any]:
        """``timing`` covers the whole run; ``timing_window`` the window since the last
        ``timing reset`` (None when no client reset it)."""
        status, current = self._status, self.scheduler.stats
        if status.window_start is None:
            return {"timing": current.summary(), "timing_window": None}
        whole = TimingStats.combined([*status.timing_windows, current])
        window = {
            "since_t": status.window_start["t"],
            "since_tick": status.window_start["tick"],
            "resets": len(status.timing_windows),
            **current.summary(),
        }
        return {"timing": whole.summary(), "timing_window": window}

    @property
    def stop_reason(self) -> str | None:
        """Why the loop stopped (None while running)."""
        return self._status.stop_reason

    @property
    def faulted(self) -> bool:
        """Whether an exception stopped the loop."""
        return self._status.faulted

    def summary(self) -> dict[str, Any]:
        """End-of-run report: timing, safety events, final state."""
        return {
            "stop_reason": self._status.stop_reason,
            "faulted": self._status.faulted,
            "error": self._status.error,
            "ticks": self._ticks,
            "duration": self._t,
            "rate": self.config.rate,
            "backend": self.backend.describe(),
            "limits": asdict(self.supervisor.limits),
            "realtime": asdict(self.realtime_status),
            **self._timing_summary(),
            "safety_events": self.safety_events(),
            "safety_events_total": self._status.events.safety_count,
            "safety_events_dropped": self._status.events.safety_dropped,
            "final": self._final_state(),
            "tunables": self.prepared.tunables.to_dict(),
            "tunables_version": self.version,
        }

    def _final_state(self) -> dict[str, Any]:
        m = self._measurement
        estimate = dict(zip(_ESTIMATE_NAMES, self.step.estimate.tolist(), strict=True))
        truth = None if m is None else m.true_state
        return {
            "mode": MODE_NAMES[self.supervisor.mode],
            "controller_mode": self.step.mode_name,
            "balance_start": _json_number(self.step.balance_start),
            "current": self.supervisor.current,
            "estimate": estimate,
            "measured": None if m is None else {"theta": m.theta, "wheel_angle": m.wheel_angle},
            "true_state": None if truth is None else dict(
                zip(_STATE_NAMES, truth.tolist(), strict=True)
            ),
        }


def _json_number(value: float) -> float | None:
    """A float for JSON, None for NaN (JSON has no NaN)."""
    return None if math.isnan(value) else value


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
