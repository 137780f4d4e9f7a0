"""Compiled model of two accelerometers fixed on the pendulum (docs/accelerometers.md).

A sensor at distance r from the pivot moves on a circle; in the pendulum's frame, with
x along the tangent (the direction θ grows) and y along the pendulum away from the
pivot, the specific force it measures is, in units of g,

    f_x = r·θ̈/g − sin θ          (tangential acceleration, gravity)
    f_y = cos θ − r·θ̇²/g          (gravity, centripetal acceleration)

so hanging at rest (θ = −π) it reads (0, −1). A board mounted turned by φ in the
pendulum's plane reads the rotated vector; each axis then has its scale and offset,
white noise, and the vibration the spinning wheel sends through the mount:

    x = s_x·( cos φ·f_x + sin φ·f_y) + o_x + σ(I, θ̇_r)·n_x
    y = s_y·(−sin φ·f_x + cos φ·f_y) + o_y + σ(I, θ̇_r)·n_y
    σ² = σ₀² + (v_I·I)² + (v_ω·θ̇_r)²

and the ADXL345 clips at ±range and steps in ``resolution``. The vibration is modelled
as white noise whose size the mount sets: on the authors' logs its spread grows with
the wheel speed and the current (``rwp-twin identify --sensors`` fits v_I and v_ω per
mount). A sample is taken every 1/rate seconds and held in between.

The model is a measurement of the plant state: :func:`accel_sample` is called after a
step of the dynamics with the state and θ̈ at the end of it; it changes no state of the
plant. Everything is in flat float64 arrays so that the same compiled code serves the
fused runner, the batch and the real-time simulated plant.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from rwp_twin.params import Accelerometers, Params
from rwp_twin.plant.noise import standard_normal_pair

(
    AP_DISTANCE_A, AP_DISTANCE_B, AP_ANGLE_A, AP_ANGLE_B,
    AP_OFFSET_AX, AP_OFFSET_AY, AP_OFFSET_BX, AP_OFFSET_BY,
    AP_SCALE_AX, AP_SCALE_AY, AP_SCALE_BX, AP_SCALE_BY,
    AP_RANGE, AP_RESOLUTION, AP_PERIOD, AP_NOISE_STD,
    AP_VIBRATION_CURRENT, AP_VIBRATION_SPEED, AP_GRAVITY,
) = range(19)
"""Indices of the accelerometer parameter vector (units as in :class:`Accelerometers`;
AP_PERIOD = 1/rate [s], AP_GRAVITY [m/s²])."""
ACCEL_PARAM_SIZE = 19
READINGS = 4
"""A reading: A x, A y, B x, B y [g]."""
H_TIME = READINGS
"""Slot of the hold array: when the held reading was taken [s] (−inf: never)."""
HOLD_SIZE = READINGS + 1


def accel_params(acc: Accelerometers, gravity: float) -> np.ndarray:
    """The flat parameter vector of ``acc`` for the compiled kernels."""
    p = np.zeros(ACCEL_PARAM_SIZE)
    p[AP_DISTANCE_A], p[AP_DISTANCE_B] = acc.distance_a, acc.distance_b
    p[AP_ANGLE_A], p[AP_ANGLE_B] = acc.angle_a, acc.angle_b
    p[AP_OFFSET_AX:AP_OFFSET_BY + 1] = (acc.offset_ax, acc.offset_ay, acc.offset_bx,
                                        acc.offset_by)
    p[AP_SCALE_AX:AP_SCALE_BY + 1] = (acc.scale_ax, acc.scale_ay, acc.scale_bx, acc.scale_by)
    p[AP_RANGE], p[AP_RESOLUTION] = acc.range, acc.resolution
    p[AP_PERIOD] = 1.0 / acc.rate
    p[AP_NOISE_STD] = acc.noise_std
    p[AP_VIBRATION_CURRENT], p[AP_VIBRATION_SPEED] = acc.vibration_current, acc.vibration_speed
    p[AP_GRAVITY] = gravity
    return p


def accel_params_of(params: Params) -> np.ndarray:
    """The vector for ``params``' accelerometers, or the default boards when it has none."""
    return accel_params(params.accelerometers or Accelerometers(), params.gravity)


def new_hold() -> np.ndarray:
    """A hold array (4 readings, the time taken) that has seen nothing yet."""
    hold = np.zeros(HOLD_SIZE)
    hold[H_TIME] = -math.inf
    return hold


@njit(cache=True)
def specific_force(
    r: float, theta: float, theta_dot: float, theta_ddot: float, gravity: float
) -> tuple[float, float]:
    """(f_x, f_y) [g] at distance ``r`` [m] in the pendulum's frame (module docstring)."""
    return (r * theta_ddot / gravity - math.sin(theta),
            math.cos(theta) - r * theta_dot * theta_dot / gravity)


@njit(cache=True)
def _finish(value: float, p: np.ndarray) -> float:
    """Clip to ±range and quantise to the resolution, as the ADXL345 reports."""
    limit = p[AP_RANGE]
    value = min(max(value, -limit), limit)
    step = p[AP_RESOLUTION]
    if step > 0.0:
        value = step * math.floor(value / step + 0.5)
        # Rounding may step past full scale; the chip saturates one count inside it.
        if value > limit:
            value -= step
        elif value < -limit:
            value += step
    return value


@njit(cache=True)
def ideal_readings(
    p: np.ndarray, theta: float, theta_dot: float, theta_ddot: float, out: np.ndarray
) -> None:
    """The four readings [g] without noise, clipping or quantisation (scale, offset,
    misalignment applied): what the estimators' model predicts."""
    g = p[AP_GRAVITY]
    for k in range(2):
        r = p[AP_DISTANCE_A + k]
        phi = p[AP_ANGLE_A + k]
        fx, fy = specific_force(r, theta, theta_dot, theta_ddot, g)
        c, s = math.cos(phi), math.sin(phi)
        out[2 * k] = p[AP_SCALE_AX + 2 * k] * (c * fx + s * fy) + p[AP_OFFSET_AX + 2 * k]
        out[2 * k + 1] = p[AP_SCALE_AY + 2 * k] * (-s * fx + c * fy) + p[AP_OFFSET_AY + 2 * k]


@njit(cache=True)
def accel_read(
    p: np.ndarray,
    theta: float,
    theta_dot: float,
    theta_ddot: float,
    current: float,
    wheel_speed: float,
    rng: np.ndarray,
    out: np.ndarray,
) -> None:
    """One sample of the four readings [g] into ``out``: the plant's θ [rad], θ̇ [rad/s],
    θ̈ [rad/s²], the motor current [A] and relative wheel speed θ̇_r [rad/s]."""
    ideal_readings(p, theta, theta_dot, theta_ddot, out)
    sigma = math.sqrt(p[AP_NOISE_STD] ** 2 + (p[AP_VIBRATION_CURRENT] * current) ** 2
                      + (p[AP_VIBRATION_SPEED] * wheel_speed) ** 2)
    if sigma > 0.0:
        for k in range(2):
            n1, n2 = standard_normal_pair(rng)
            out[2 * k] += sigma * n1
            out[2 * k + 1] += sigma * n2
    for i in range(READINGS):
        out[i] = _finish(out[i], p)


@njit(cache=True)
def accel_sample(
    p: np.ndarray,
    hold: np.ndarray,
    t: float,
    theta: float,
    theta_dot: float,
    theta_ddot: float,
    current: float,
    wheel_speed: float,
    rng: np.ndarray,
) -> bool:
    """At time ``t`` [s]: take a new reading into ``hold`` when 1/rate has passed since the
    last one (True), else keep the held one (False). Call after the plant's step."""
    if t - hold[H_TIME] < p[AP_PERIOD] * (1.0 - 1e-9):
        return False
    accel_read(p, theta, theta_dot, theta_ddot, current, wheel_speed, rng, hold)
    hold[H_TIME] = t
    return True
