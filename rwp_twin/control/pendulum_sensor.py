"""The pendulum's angle sensor as the loop sees it: the encoder, or two accelerometers.

The estimators take one pendulum angle per sample (``y_θ``). With the encoder it is the
encoder's reading. With the accelerometers (docs/accelerometers.md) it is the model-based
observer's sensed tilt θ̂ + δ̂ (:mod:`rwp_twin.estimators.accel_observer`), fed by the
readings :func:`rwp_twin.plant.accelerometers.accel_sample` takes of the plant after
each step of its dynamics. :class:`SensorBlock` holds every array of that path, so that
the fused runner, the batch and the real-time simulated plant call the same three
kernels:

- :func:`sensor_restart` at a reset: take a reading of the plant now and reset the
  observer from it; the angle the estimator is reset from;
- :func:`pendulum_angle` per sample: the angle the estimator gets (the observer advanced
  over the time since the last reading when there is a new one);
- :func:`sensor_sample` after the plant's step: the accelerometers' reading when their
  rate is due.

An encoder block has empty arrays (:func:`encoder_block`); every kernel then passes the
encoder's reading through and costs one comparison.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from rwp_twin.errors import UserError
from rwp_twin.estimators.accel_observer import (
    X0,
    AccelerometerObserver,
    accel_observer_reset,
    accel_observer_step,
    two_sensor_tilt,
)
from rwp_twin.params import Params
from rwp_twin.plant.accelerometers import READINGS, accel_sample, new_hold
from rwp_twin.plant.kernels import constants_of, mechanics_derivative
from rwp_twin.plant.simulated import PlantBlock

PENDULUM_SENSORS = ("encoder", "accelerometers")
"""What may measure the pendulum's angle (the command line's ``--pendulum-sensor``)."""
(O_THETA, O_THETA_DOT, O_OFFSET, O_TILT, O_RAW_TILT) = range(5)
"""Slots of a block's output: the observer's θ̂ [rad], θ̇̂ [rad/s], δ̂ [rad], the sensed tilt
θ̂ + δ̂ given to the estimator [rad], and the two-sensor tilt of the held reading [rad] (what
the boards alone say; for plots)."""
OUTPUT_SIZE = 5


class SensorBlock(NamedTuple):
    """The accelerometer path's arrays as compiled kernels take them (empty: the encoder)."""

    accel: np.ndarray
    """Accelerometer parameters (:func:`rwp_twin.plant.accelerometers.accel_params`)."""
    hold: np.ndarray
    """The held reading and when it was taken (:func:`rwp_twin.plant.accelerometers.new_hold`)."""
    observer: np.ndarray
    """The observer's parameters (:mod:`rwp_twin.estimators.accel_observer` OP_*)."""
    state: np.ndarray
    """The observer's state and scratch (OBSERVER_STATE_SIZE)."""
    out: np.ndarray
    """The last output (O_* slots)."""


def encoder_block() -> SensorBlock:
    """The pendulum on its encoder: every array empty."""
    return SensorBlock(np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0),
                       np.full(OUTPUT_SIZE, math.nan))


def accelerometer_block(params: Params, **observer_options: float) -> SensorBlock:
    """The pendulum on ``params``' accelerometers (its ``[accelerometers]`` or the default
    boards), read by the observer designed on ``params`` with ``observer_options``
    (:data:`rwp_twin.estimators.accel_observer.DEFAULTS`)."""
    observer = AccelerometerObserver(params, **observer_options)
    return SensorBlock(observer.accel_params, new_hold(), observer.params, observer.state,
                       np.full(OUTPUT_SIZE, math.nan))


def sensor_block(params: Params, sensor: str = "encoder",
                 observer_options: dict[str, float] | None = None) -> SensorBlock:
    """The block of ``sensor`` (one of :data:`PENDULUM_SENSORS`); UserError names a bad one."""
    if sensor == "encoder":
        if observer_options:
            raise UserError("pendulum sensor 'encoder': the accelerometer observer's options "
                            "need the accelerometers")
        return encoder_block()
    if sensor == "accelerometers":
        return accelerometer_block(params, **(observer_options or {}))
    raise UserError(f"pendulum sensor must be one of {', '.join(PENDULUM_SENSORS)}, "
                    f"got {sensor!r}")


def sensor_name(block: SensorBlock) -> str:
    """"encoder" or "accelerometers"."""
    return PENDULUM_SENSORS[1] if block.accel.shape[0] else PENDULUM_SENSORS[0]


@njit(cache=True)
def sensor_sample(sensor: SensorBlock, plant: PlantBlock) -> None:
    """After the plant's step: the accelerometers' reading of the plant now, when due.

    θ̈ is the plant's own at the end of the step (its friction laws and the current then
    flowing); the noise comes from the plant's noise stream."""
    if sensor.accel.shape[0] == 0:
        return
    x = plant.state
    c = constants_of(plant.params)
    _, theta_ddot = mechanics_derivative(c, plant.params, x[1], x[3], x[2], x[4])
    accel_sample(sensor.accel, sensor.hold, plant.clock[0], x[1], x[3], theta_ddot, x[4], x[2],
                 plant.rng)


@njit(cache=True)
def _output(sensor: SensorBlock) -> None:
    st, out = sensor.state, sensor.out
    out[O_THETA], out[O_THETA_DOT], out[O_OFFSET] = st[X0], st[X0 + 1], st[X0 + 2]
    out[O_TILT] = st[X0] + st[X0 + 2]
    out[O_RAW_TILT] = two_sensor_tilt(sensor.accel, sensor.hold[:READINGS])


@njit(cache=True)
def sensor_restart(sensor: SensorBlock, plant: PlantBlock, y_encoder: float) -> float:
    """At a reset (after the plant's sensors restarted): the angle the estimator starts from.

    With the accelerometers: a reading now, the observer reset from it as at rest
    (:func:`rwp_twin.estimators.accel_observer.accel_observer_reset`), its sensed tilt."""
    if sensor.accel.shape[0] == 0:
        return y_encoder
    sensor.hold[READINGS] = -math.inf
    sensor_sample(sensor, plant)
    return observer_restart(sensor, y_encoder)


@njit(cache=True)
def observer_restart(sensor: SensorBlock, y_encoder: float) -> float:
    """Reset the observer from the held reading (a loop whose readings come from a backend
    copies them into ``hold`` first); the sensed tilt [rad] (the encoder's: ``y_encoder``)."""
    if sensor.accel.shape[0] == 0:
        return y_encoder
    accel_observer_reset(sensor.accel, sensor.observer, sensor.state, sensor.hold[:READINGS])
    _output(sensor)
    sensor.out[O_THETA_DOT] = 0.0
    return float(sensor.out[O_TILT])


@njit(cache=True)
def pendulum_angle(sensor: SensorBlock, y_encoder: float, applied: float, since: float) -> float:
    """The pendulum angle [rad] the estimator gets for a sample ``since`` [s] after the last
    reading it used (≤ 0: none newer, the last angle held), with ``applied`` [A] flowing."""
    if sensor.accel.shape[0] == 0:
        return y_encoder
    if since > 0.0:
        readings = sensor.hold[:READINGS]
        accel_observer_step(sensor.accel, sensor.observer, sensor.state, readings, applied,
                            since, sensor.out)
        # A dropped step (NaN current or interval) writes NaN; the observer's state is held.
        if math.isnan(sensor.out[O_THETA]):
            sensor.out[O_TILT] = math.nan
        else:
            sensor.out[O_TILT] = sensor.out[O_THETA] + sensor.out[O_OFFSET]
        sensor.out[O_RAW_TILT] = two_sensor_tilt(sensor.accel, readings)
    return float(sensor.out[O_TILT])


# Python callers enter through flat signatures (see rwp_twin.control.step.tick_from_python).


@njit(cache=True)
def restart_from_python(
    accel: np.ndarray, hold: np.ndarray, observer: np.ndarray, state: np.ndarray,
    out: np.ndarray, p: np.ndarray, s: np.ndarray, x: np.ndarray, rng: np.ndarray,
    ring: np.ndarray, head: np.ndarray, clock: np.ndarray, y_encoder: float,
) -> float:
    """:func:`sensor_restart` with the bundles built inside compiled code."""
    return sensor_restart(SensorBlock(accel, hold, observer, state, out),
                          PlantBlock(p, s, x, rng, ring, head, clock), y_encoder)


@njit(cache=True)
def sample_from_python(
    accel: np.ndarray, hold: np.ndarray, observer: np.ndarray, state: np.ndarray,
    out: np.ndarray, p: np.ndarray, s: np.ndarray, x: np.ndarray, rng: np.ndarray,
    ring: np.ndarray, head: np.ndarray, clock: np.ndarray,
) -> None:
    """:func:`sensor_sample` with the bundles built inside compiled code."""
    sensor_sample(SensorBlock(accel, hold, observer, state, out),
                  PlantBlock(p, s, x, rng, ring, head, clock))


@njit(cache=True)
def angle_from_python(
    accel: np.ndarray, hold: np.ndarray, observer: np.ndarray, state: np.ndarray,
    out: np.ndarray, y_encoder: float, applied: float, since: float,
) -> float:
    """:func:`pendulum_angle` with the bundle built inside compiled code."""
    return pendulum_angle(SensorBlock(accel, hold, observer, state, out), y_encoder, applied,
                          since)



@njit(cache=True)
def observer_restart_from_python(
    accel: np.ndarray, hold: np.ndarray, observer: np.ndarray, state: np.ndarray,
    out: np.ndarray, y_encoder: float,
) -> float:
    """:func:`observer_restart` with the bundle built inside compiled code."""
    return observer_restart(SensorBlock(accel, hold, observer, state, out), y_encoder)
