"""The fused closed loop with the pendulum measured by the accelerometers (issue 18).

The same tick as :func:`rwp_twin.sim.runner.run_steps` (read, control, hold the command
over the sample), except that the pendulum angle the estimator gets is the model-based
accelerometer observer's sensed tilt θ̂ + δ̂ (:mod:`rwp_twin.estimators.accel_observer`)
instead of the pendulum encoder's reading; the wheel's encoder is read as before. The
accelerometers are a measurement of the state: after each step of the dynamics,
:func:`rwp_twin.plant.accelerometers.accel_sample` reads the plant's θ, θ̇, θ̈ (from the
plant's own :func:`~rwp_twin.plant.kernels.mechanics_derivative`), I and θ̇_r at the
sensor's rate, and the dynamics kernels are not changed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numba import njit

from rwp_twin.control.layout import CS_BALANCE_START, CS_MODE, CS_TIME
from rwp_twin.control.lqr import ControllerBlock, ControllerConfig
from rwp_twin.control.step import ControlStep, EstimatorLike, Sample, control_tick
from rwp_twin.estimators import EstimatorBlock
from rwp_twin.estimators.accel_observer import (
    AccelerometerObserver,
    accel_observer_reset,
    accel_observer_step,
)
from rwp_twin.params import Params
from rwp_twin.plant.accelerometers import accel_sample, new_hold
from rwp_twin.plant.kernels import constants_of, mechanics_derivative, plant_kick
from rwp_twin.plant.sensors import SP_BIAS
from rwp_twin.plant.simulated import PlantBlock, SimulatedPlant, advance_and_sense, read_sensors
from rwp_twin.sim.runner import (
    Kicks,
    Records,
    Trajectory,
    _kick_schedule,
    _records,
    sample_intervals,
)


@njit(cache=True)
def sense_accelerometers(plant: PlantBlock, ap: np.ndarray, hold: np.ndarray) -> None:
    """Take the accelerometers' reading of the plant now, when their rate is due."""
    x = plant.state
    c = constants_of(plant.params)
    _, theta_ddot = mechanics_derivative(c, plant.params, x[1], x[3], x[2], x[4])
    accel_sample(ap, hold, plant.clock[0], x[1], x[3], theta_ddot, x[4], x[2], plant.rng)


@njit(cache=True)
def run_steps_accel(
    plant: PlantBlock,
    est: EstimatorBlock,
    ctrl: ControllerBlock,
    estimate: np.ndarray,
    last_reading_time: float,
    intervals: np.ndarray,
    applied: float,
    kicks: Kicks,
    rec: Records,
    ap: np.ndarray,
    hold: np.ndarray,
    op: np.ndarray,
    ost: np.ndarray,
) -> tuple[float, float]:
    """:func:`rwp_twin.sim.runner.run_steps` with the pendulum angle from the observer."""
    next_kick = 0
    last_time = last_reading_time
    observed = np.zeros(3)
    for k in range(intervals.shape[0]):
        while next_kick < kicks.steps.shape[0] and kicks.steps[next_kick] == k:
            plant_kick(plant.params, plant.state, kicks.impulses[next_kick])
            next_kick += 1
        rec.time[k] = plant.clock[0]
        rec.state[k, :] = plant.state
        _, y_wheel, taken = read_sensors(plant)
        since = taken - last_time
        if since > 0.0:
            last_time = taken
            accel_observer_step(ap, op, ost, hold[:4], applied, since, observed)
        y_theta = observed[0] + observed[2] if k > 0 or since > 0.0 else ost[0] + ost[2]
        rec.measurement[k, 0] = y_theta
        rec.measurement[k, 1] = y_wheel
        sample = Sample(y_theta, y_wheel, applied, since)
        command = control_tick(est, ctrl, sample, plant.state, estimate)
        rec.estimate[k, :] = estimate
        rec.command[k] = command
        rec.mode[k] = ctrl.state[CS_MODE]
        applied = advance_and_sense(plant, command, intervals[k])
        sense_accelerometers(plant, ap, hold)
        rec.current[k] = applied
    return applied, last_time


def simulate_with_accelerometers(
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
    observer_options: dict[str, float] | None = None,
    **plant_options: Any,
) -> Trajectory:
    """:func:`rwp_twin.sim.runner.simulate` with the pendulum on the accelerometers of
    ``params`` (its ``[accelerometers]``, or the default boards). The observer is reset on
    the first reading as at rest (its documented reset): start near an equilibrium.
    ``observer_options`` tune it (:data:`rwp_twin.estimators.accel_observer.DEFAULTS`)."""
    if not (math.isfinite(rate) and rate > 0):
        raise ValueError(f"rate must be finite and > 0, got {rate!r}")
    if not (math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be finite and > 0, got {duration!r}")
    dt = 1.0 / rate
    plant = SimulatedPlant(params, **plant_options)
    step = ControlStep(params, estimator, controller, dt)
    plant.reset(theta0=theta0, theta_dot0=theta_dot0, wheel_speed0=wheel_speed0)
    observer = AccelerometerObserver(params, **(observer_options or {}))
    hold = new_hold()
    block = plant.block()
    sense_accelerometers(block, observer.accel_params, hold)
    accel_observer_reset(observer.accel_params, observer.params, observer.state, hold[:4])
    _, y_wheel, taken = plant.reading()
    step.reset(float(observer.state[0] + observer.state[2]), y_wheel, timestamp=taken)
    steps = max(1, round(duration * rate))
    spacing = sample_intervals(steps, dt, jitter, jitter_seed)
    start = plant.time
    times = start + np.concatenate(([0.0], np.cumsum(spacing[:-1])))
    rec = _records(steps)
    last = plant.reading()[2] - step.dt if step.last_time is None else step.last_time
    plant.applied_current, last_time = run_steps_accel(
        block, step.block, step.control, step.estimate, last, spacing, plant.applied_current,
        _kick_schedule(kicks, times, spacing), rec, observer.accel_params, hold,
        observer.params, observer.state,
    )
    balance = float(step.control.state[CS_BALANCE_START])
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
