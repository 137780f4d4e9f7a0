"""Does a differentiator chatter? Estimation error on a known motion seen through encoders.

The true motion is prescribed, θ(t) = θ_c + A·sin(2πf·t), and is an exact
trajectory of the frictionless plant under the feed-forward current
I(t) = (θ̈ − a1·sin θ)/b1; the wheel speed follows from
θ̈_r = b2·I − a1·sin θ by fine quadrature. The estimator sees the angles
rounded to whole encoder counts and, as current, I at the middle of each
sample. Figures, after a settling time:

- ``*_rms``: RMS of the velocity-estimate error [rad/s];
- ``*_hf_rms``: RMS of its sample-to-sample difference over √2, the part of
  the error that changes every sample: chatter, or quantisation noise
  (for white noise it equals the RMS, for a smooth error it is ≈ 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.integrate import cumulative_trapezoid

from rwp_twin.estimators import Estimator
from rwp_twin.params import Params

_QUADRATURE_POINTS = 16
"""Quadrature sub-intervals per sample for the wheel speed."""


@dataclass(frozen=True)
class Motion:
    """A true trajectory sampled every ``dt`` seconds; sample k is at t = k·dt."""

    dt: float
    theta: np.ndarray
    """θ [rad]."""
    theta_dot: np.ndarray
    """θ̇ [rad/s]."""
    wheel: np.ndarray
    """θ_r [rad]."""
    wheel_speed: np.ndarray
    """θ̇_r [rad/s]."""
    current: np.ndarray
    """current[k]: I at the middle of the sample ending at k [A] (current[0] unused)."""


def prescribed_motion(
    params: Params,
    dt: float,
    duration: float,
    amplitude: float = 0.02,
    frequency: float = 0.5,
    rest_angle: float = 0.0,
    wheel_speed0: float = 0.0,
) -> Motion:
    """θ = rest_angle + amplitude·sin(2π·frequency·t) [rad] and the wheel motion it implies."""
    a1, b1, b2 = params.a1, params.b1, params.b2
    omega = 2.0 * math.pi * frequency
    steps = round(duration / dt)
    fine = np.linspace(0.0, steps * dt, steps * _QUADRATURE_POINTS + 1)

    def theta_of(t: np.ndarray) -> np.ndarray:
        return rest_angle + amplitude * np.sin(omega * t)

    def current_of(t: np.ndarray) -> np.ndarray:
        accel = -amplitude * omega**2 * np.sin(omega * t)
        return (accel - a1 * np.sin(theta_of(t))) / b1

    wheel_accel = b2 * current_of(fine) - a1 * np.sin(theta_of(fine))
    speed_fine = wheel_speed0 + cumulative_trapezoid(wheel_accel, fine, initial=0.0)
    angle_fine = cumulative_trapezoid(speed_fine, fine, initial=0.0)
    t = fine[::_QUADRATURE_POINTS]
    return Motion(
        dt=dt,
        theta=theta_of(t),
        theta_dot=amplitude * omega * np.cos(omega * t),
        wheel=angle_fine[::_QUADRATURE_POINTS],
        wheel_speed=speed_fine[::_QUADRATURE_POINTS],
        current=current_of(t - 0.5 * dt),
    )


def quantise(angle: np.ndarray, counts_per_rev: int) -> np.ndarray:
    """Angles [rad] rounded to whole encoder counts (0 counts: unchanged)."""
    if counts_per_rev <= 0:
        return angle.copy()
    count = 2.0 * math.pi / counts_per_rev
    return np.round(angle / count) * count


def run_estimator(
    estimator: Estimator,
    motion: Motion,
    pendulum_cpr: int,
    wheel_cpr: int,
    initial_error: float = 0.0,
    bias: float = 0.0,
) -> np.ndarray:
    """Estimates (N, 4) along ``motion``, row k after the sample at k (row 0 NaN).

    The pendulum encoder reads θ + ``bias`` [rad]; ``initial_error`` [rad]
    offsets the angle the estimator is reset at.
    """
    y_theta = quantise(motion.theta + bias, pendulum_cpr)
    y_wheel = quantise(motion.wheel, wheel_cpr)
    estimates = np.full((y_theta.shape[0], 4), math.nan)
    estimator.reset(y_theta[0] + initial_error, y_wheel[0])
    for k in range(1, y_theta.shape[0]):
        estimates[k] = estimator.step(y_theta[k], y_wheel[k], motion.current[k])
    return estimates


def _figures(error: np.ndarray) -> tuple[float, float]:
    rms = float(np.sqrt(np.mean(error**2)))
    hf = float(np.sqrt(np.mean(np.diff(error) ** 2) / 2.0))
    return rms, hf


def error_figures(motion: Motion, estimates: np.ndarray, settle: float) -> dict[str, float]:
    """RMS and high-frequency RMS [rad/s] of both velocity errors after ``settle`` seconds."""
    start = round(settle / motion.dt)
    pendulum = estimates[start:, 1] - motion.theta_dot[start:]
    wheel = estimates[start:, 2] - motion.wheel_speed[start:]
    pendulum_rms, pendulum_hf = _figures(pendulum)
    wheel_rms, wheel_hf = _figures(wheel)
    return {
        "pendulum_rms": pendulum_rms,
        "pendulum_hf_rms": pendulum_hf,
        "wheel_rms": wheel_rms,
        "wheel_hf_rms": wheel_hf,
        "pendulum_peak": float(np.max(np.abs(pendulum))),
    }
