"""Headless closed loop: plant, sensors, estimator and controller fused into one kernel.

:func:`run_steps` runs N samples of exactly what a real-time loop does per tick
(read the encoders, :func:`rwp_twin.control.step.control_tick`, hold the command over
the sample) without leaving compiled code, and records every sample.
:class:`ClosedLoop` binds a :class:`~rwp_twin.plant.simulated.SimulatedPlant` and a
:class:`~rwp_twin.control.step.ControlStep`; it runs on their own arrays, so a run can
be continued tick by tick (or the other way round).

Sample k covers [t_k, t_k + dt): the recorded state is the plant at t_k, the
measurement the (possibly delayed) reading available at t_k, the estimate and
command those computed at t_k, and ``current`` the mean current that then
flowed until t_k + dt.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numba import njit

from rwp_twin.control.layout import CS_BALANCE_START, CS_MODE, CS_TIME, MODE_NAMES
from rwp_twin.control.lqr import ControllerBlock, ControllerConfig
from rwp_twin.control.pendulum_sensor import (
    SensorBlock,
    angle_from_python,
    encoder_block,
    pendulum_angle,
    restart_from_python,
    sample_from_python,
    sensor_block,
    sensor_name,
    sensor_sample,
)
from rwp_twin.control.step import ControlStep, EstimatorLike, Sample, control_tick
from rwp_twin.estimators import EstimatorBlock
from rwp_twin.params import Params
from rwp_twin.plant.kernels import plant_kick
from rwp_twin.plant.sensors import SP_BIAS
from rwp_twin.plant.simulated import PlantBlock, SimulatedPlant, advance_and_sense, read_sensors


class Kicks(NamedTuple):
    """Kicks scheduled at the start of samples."""

    steps: np.ndarray
    """Sample indices, sorted (int64)."""
    impulses: np.ndarray
    """Angular impulse of each [N·m·s]."""


class Records(NamedTuple):
    """Preallocated per-sample records of :func:`run_steps`, one row per sample."""

    time: np.ndarray
    """Sample instant t_k [s]."""
    state: np.ndarray
    """Plant state at t_k, shape (n, 5)."""
    measurement: np.ndarray
    """Readings the loop used, shape (n, 2)."""
    estimate: np.ndarray
    """Estimate after the sample, shape (n, 4)."""
    command: np.ndarray
    """Current command [A]."""
    current: np.ndarray
    """Mean current over the sample [A]."""
    mode: np.ndarray
    """Controller mode after the sample (MODE_*, as float)."""


@njit(cache=True)
def run_steps(
    plant: PlantBlock,
    est: EstimatorBlock,
    ctrl: ControllerBlock,
    estimate: np.ndarray,
    last_reading_time: float,
    intervals: np.ndarray,
    applied: float,
    kicks: Kicks,
    rec: Records,
    sensor: SensorBlock,
) -> tuple[float, float]:
    """Run ``len(intervals)`` samples in place.

    Returns the last sample's mean current [A] and the time of the last
    reading the estimator integrated [s].

    Sample k is held for ``intervals[k]`` [s] (the sample spacing, even or
    not). Each reading carries the simulated time it was taken, and the
    estimator integrates the time since the reading it last used
    (``last_reading_time`` [s] at the start; a reading not newer is held).
    The pendulum angle is ``sensor``'s (:mod:`rwp_twin.control.pendulum_sensor`: the
    encoder's reading, or the accelerometer observer's); the measurement recorded is it.
    """
    next_kick = 0
    last_time = last_reading_time
    for k in range(intervals.shape[0]):
        while next_kick < kicks.steps.shape[0] and kicks.steps[next_kick] == k:
            plant_kick(plant.params, plant.state, kicks.impulses[next_kick])
            next_kick += 1
        rec.time[k] = plant.clock[0]
        rec.state[k, :] = plant.state
        y_encoder, y_wheel, taken = read_sensors(plant)
        since = taken - last_time
        if since > 0.0:
            last_time = taken
        y_theta = pendulum_angle(sensor, y_encoder, applied, since)
        rec.measurement[k, 0] = y_theta
        rec.measurement[k, 1] = y_wheel
        sample = Sample(y_theta, y_wheel, applied, since)
        command = control_tick(est, ctrl, sample, plant.state, estimate)
        rec.estimate[k, :] = estimate
        rec.command[k] = command
        rec.mode[k] = ctrl.state[CS_MODE]
        applied = advance_and_sense(plant, command, intervals[k])
        sensor_sample(sensor, plant)
        rec.current[k] = applied
    return applied, last_time


def sample_intervals(
    steps: int, dt: float, jitter: float = 0.0, seed: int | None = 0
) -> np.ndarray:
    """``steps`` sample spacings [s] around ``dt``: each dt·(1 + jitter·u), u uniform in [−1, 1].

    ``jitter`` is a fraction in [0, 1); 0 gives even sampling. The authors'
    rig logs show spacings from 0.28 to 0.76 ms at a nominal 0.5 ms (jitter ≈ 0.5).
    """
    if not (math.isfinite(jitter) and 0.0 <= jitter < 1.0):
        raise ValueError(f"jitter must be a fraction in [0, 1), got {jitter!r}")
    if jitter == 0.0:
        return np.full(steps, dt)
    u = np.random.default_rng(seed).uniform(-1.0, 1.0, steps)
    return dt * (1.0 + jitter * u)


@dataclass(frozen=True)
class Trajectory:
    """Recorded samples of a closed-loop run (SI units; one row per sample)."""

    t: np.ndarray
    """Sample times [s]."""
    state: np.ndarray
    """Plant state (θ_r, θ, θ̇_r, θ̇, I) at each sample, shape (n, 5)."""
    measurement: np.ndarray
    """Readings (y_θ, y_θr) [rad] the loop used, shape (n, 2)."""
    estimate: np.ndarray
    """[θ̂, θ̇̂, θ̇_r̂, d̂], shape (n, 4); d̂ NaN when not estimated."""
    command: np.ndarray
    """Current command of the controller [A] (before the driver's limit)."""
    current: np.ndarray
    """Mean current that flowed over each sample [A]."""
    bias: float
    """The true pendulum encoder bias δ [rad] during the run."""
    estimator_kind: int
    """Kind of the estimator (``rwp_twin.estimators`` KIND_*)."""
    mode: np.ndarray | None = None
    """Controller mode after each sample (``rwp_twin.control.layout`` MODE_*, int)."""
    balance_start: float = math.nan
    """Time [s] of the reading on which the controller last entered balance, on the run's
    clock (NaN: never; the reset's reading if it started there)."""

    @property
    def mode_names(self) -> list[str]:
        """The controller mode of each sample by name."""
        return [] if self.mode is None else [MODE_NAMES[m] for m in self.mode]

    @property
    def theta(self) -> np.ndarray:
        """θ [rad]."""
        return self.state[:, 1]

    @property
    def theta_dot(self) -> np.ndarray:
        """θ̇ [rad/s]."""
        return self.state[:, 3]

    @property
    def wheel_speed(self) -> np.ndarray:
        """θ̇_r [rad/s], relative to the pendulum."""
        return self.state[:, 2]

    @property
    def dt(self) -> float:
        """Nominal sample time [s]: the mean spacing of the samples."""
        return float((self.t[-1] - self.t[0]) / (len(self.t) - 1)) if len(self.t) > 1 else math.nan


class ClosedLoop:
    """A :class:`SimulatedPlant` under a :class:`ControlStep`, run headless.

    ``sensor`` measures the pendulum (:func:`rwp_twin.control.pendulum_sensor.sensor_block`;
    default the plant's encoder): with the accelerometers, the plant's boards are read after
    each step and the observer's sensed tilt is the estimator's pendulum angle.
    """

    def __init__(self, plant: SimulatedPlant, step: ControlStep,
                 sensor: SensorBlock | None = None) -> None:
        self.plant = plant
        self.step = step
        self.sensor = encoder_block() if sensor is None else sensor

    @property
    def pendulum_sensor(self) -> str:
        """"encoder" or "accelerometers"."""
        return sensor_name(self.sensor)

    def reset(self, **initial: float) -> None:
        """Reset the plant (keywords of :meth:`SimulatedPlant.reset`), the pendulum sensor,
        then the estimator."""
        self.plant.reset(**initial)
        y_encoder, y_wheel, taken = self.plant.reading()
        y_theta = restart_from_python(*self.sensor, *self.plant.block(), y_encoder)
        self.step.reset(y_theta, y_wheel, timestamp=taken)

    def tick(self, dt: float | None = None) -> float:
        """One sample through the Python-level API (what a real-time loop does); the command.

        The plant then holds it for ``dt`` [s] (default: the step's nominal period).
        """
        y_encoder, y_wheel, taken = self.plant.reading()
        plant, step = self.plant, self.step
        y_theta = angle_from_python(*self.sensor, y_encoder, plant.applied_current,
                                    step.interval(taken))
        command = step.tick(y_theta, y_wheel, plant.applied_current, plant.state, timestamp=taken)
        plant.advance(command, step.dt if dt is None else dt)
        sample_from_python(*self.sensor, *plant.block())
        return command

    def run(
        self,
        steps: int,
        kicks: Sequence[tuple[float, float]] = (),
        intervals: Sequence[float] | np.ndarray | None = None,
    ) -> Trajectory:
        """Run ``steps`` samples in one compiled call; ``kicks`` are (time [s], impulse [N·m·s]).

        ``intervals`` [s], one per sample, space the samples unevenly (a stall
        is one long interval; :func:`sample_intervals` makes jitter); default:
        every sample one nominal period. A kick's time is rounded to the
        nearest sample at or after the current time.
        """
        if isinstance(steps, bool) or int(steps) != steps or steps < 1:
            raise ValueError(f"steps must be a whole number >= 1, got {steps!r}")
        steps, plant, step = int(steps), self.plant, self.step
        spacing = _intervals(intervals, steps, step.dt)
        start = plant.time
        times = start + np.concatenate(([0.0], np.cumsum(spacing[:-1])))
        rec = _records(steps)
        # Untimed so far (no reset with a timestamp): the first reading counts one period.
        last = plant.reading()[2] - step.dt if step.last_time is None else step.last_time
        plant.applied_current, last_time = run_steps(
            plant.block(),
            step.block,
            step.control,
            step.estimate,
            last,
            spacing,
            plant.applied_current,
            _kick_schedule(kicks, times, spacing),
            rec,
            self.sensor,
        )
        step.last_time = last_time
        # The controller's clock runs on the readings' stamps: map it onto the run's.
        balance = float(step.control.state[CS_BALANCE_START])
        step._last_reading = (float(rec.measurement[-1, 0]), float(rec.measurement[-1, 1]))
        return Trajectory(
            t=rec.time,
            state=rec.state,
            measurement=rec.measurement,
            estimate=rec.estimate,
            command=rec.command,
            current=rec.current,
            bias=float(plant.sensor_params[SP_BIAS]),
            estimator_kind=step.kind,
            mode=rec.mode.astype(np.int64),
            balance_start=last_time - (float(step.control.state[CS_TIME]) - balance),
        )


def _intervals(intervals: Sequence[float] | np.ndarray | None, steps: int, dt: float) -> np.ndarray:
    if intervals is None:
        return np.full(steps, dt)
    spacing = np.ascontiguousarray(intervals, dtype=np.float64).reshape(-1)
    if spacing.shape[0] != steps:
        raise ValueError(f"intervals: expected {steps} sample spacings, got {spacing.shape[0]}")
    if not (np.all(np.isfinite(spacing)) and np.all(spacing > 0)):
        raise ValueError("intervals: every sample spacing must be finite and > 0 [s]")
    return spacing


def _records(steps: int) -> Records:
    return Records(
        np.empty(steps),
        np.empty((steps, 5)),
        np.empty((steps, 2)),
        np.empty((steps, 4)),
        np.empty(steps),
        np.empty(steps),
        np.empty(steps),
    )


def _kick_schedule(
    kicks: Sequence[tuple[float, float]], times: np.ndarray, spacing: np.ndarray
) -> Kicks:
    """Sorted (sample index, impulse) arrays, each kick at its nearest sample; outside: error."""
    rows = []
    for time, impulse in kicks:
        if not (math.isfinite(time) and math.isfinite(impulse)):
            raise ValueError(f"kick ({time!r}, {impulse!r}) must be finite")
        index = int(np.argmin(np.abs(times - time)))
        end = times[-1] + spacing[-1]
        if not times[0] - 0.5 * spacing[0] <= time < end - 0.5 * spacing[-1]:
            raise ValueError(f"kick at t = {time!r} s is outside the run [{times[0]}, {end})")
        rows.append((index, impulse))
    rows.sort()
    return Kicks(
        np.array([r[0] for r in rows], dtype=np.int64),
        np.array([r[1] for r in rows], dtype=np.float64),
    )


def simulate(
    params: Params,
    *,
    estimator: str | EstimatorLike = "homd-bias",
    controller: ControllerConfig | None = None,
    rate: float = 1000.0,
    duration: float = 10.0,
    theta0: float = 0.0,
    theta_dot0: float = 0.0,
    wheel_speed0: float = 0.0,
    kicks: Sequence[tuple[float, float]] = (),
    jitter: float = 0.0,
    jitter_seed: int | None = 0,
    pendulum_sensor: str = "encoder",
    observer_options: dict[str, float] | None = None,
    **plant_options: Any,
) -> Trajectory:
    """One closed-loop run of ``duration`` seconds at ``rate`` Hz from the given initial state.

    ``params`` supplies the plant, the sensors (bias, noise, counts) and the
    default LQR; ``plant_options`` go to :class:`SimulatedPlant` (``rng_seed``,
    ``current_lag``, ``coulomb_pendulum``, ``delay_samples``, ...). ``jitter``
    spaces the samples unevenly (:func:`sample_intervals`, seeded by
    ``jitter_seed``); the estimator integrates the actual spacing.
    ``pendulum_sensor`` "accelerometers" measures the pendulum with ``params``'
    ``[accelerometers]`` (or the default boards) through the model-based observer
    (``observer_options``: :data:`rwp_twin.estimators.accel_observer.DEFAULTS`), reset as at
    rest on the first reading (start near an equilibrium; docs/accelerometers.md).
    """
    if not (math.isfinite(rate) and rate > 0):
        raise ValueError(f"rate must be finite and > 0, got {rate!r}")
    if not (math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be finite and > 0, got {duration!r}")
    dt = 1.0 / rate
    plant = SimulatedPlant(params, **plant_options)
    sensor = sensor_block(params, pendulum_sensor, observer_options)
    loop = ClosedLoop(plant, ControlStep(params, estimator, controller, dt), sensor)
    loop.reset(theta0=theta0, theta_dot0=theta_dot0, wheel_speed0=wheel_speed0)
    steps = max(1, round(duration * rate))
    return loop.run(steps, kicks, sample_intervals(steps, dt, jitter, jitter_seed))
