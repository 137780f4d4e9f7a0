"""Estimators run offline over a measured log, against smoothed finite-difference references.

The estimator (any of :mod:`rwp_twin.estimators`) is stepped sample by sample
with the log's measured angles, the mean current over each interval (the
current is linear between its samples, so the mean is the average of the two
ends) and the **measured** time between samples: the authors' vise logs step
unevenly, 0.28–0.76 ms. The references are the angles' derivatives smoothed
by a centred Savitzky–Golay filter (:mod:`rwp_twin.identify.derivatives`),
which sees the future and so is a better speed than any causal estimator can
give; the misfit is reported after a settling time.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from rwp_twin.estimators import Estimator, estimator_reset, estimator_step
from rwp_twin.identify.derivatives import smoothed_derivatives
from rwp_twin.identify.logs import Log, LogError
from rwp_twin.params import Params

DEFAULT_SETTLE = 1.0
"""Time [s] left out of the RMS: the note's differentiators converge in about 1 s."""


def run_estimator(log: Log, estimator: Estimator, theta: np.ndarray | None = None) -> np.ndarray:
    """Rows (θ̂, θ̇̂, θ̇_r̂, d̂) per sample of ``log`` (NaN where the estimator gives none).

    ``theta`` [rad], when given, is the pendulum measurement in place of the log's encoder
    (the accelerometers' angle, :func:`accelerometer_angle`).
    """
    measured = log.theta if theta is None else theta
    params = estimator.params_array()
    state = estimator.state
    out = np.full(4, np.nan)
    rows = np.full((len(log.t), 4), np.nan)
    estimator_reset(estimator.kind, state, params, float(measured[0]), float(log.wheel[0]))
    for i in range(1, len(log.t)):
        current = 0.5 * (log.current[i - 1] + log.current[i])
        estimator_step(estimator.kind, state, params, float(measured[i]), float(log.wheel[i]),
                       float(current), float(log.t[i] - log.t[i - 1]), out)
        rows[i] = out
    return rows


def _rms(values: np.ndarray) -> float | None:
    finite = values[np.isfinite(values)]
    return float(np.sqrt(np.mean(finite**2))) if finite.size else None


def compare(log: Log, estimates: np.ndarray, settle: float = DEFAULT_SETTLE) -> dict[str, Any]:
    """Estimates against the smoothed references; RMS over t ≥ start + ``settle`` [s].

    Keys: file, kind, t, theta_dot_reference, wheel_speed_reference, the
    estimates (theta_hat, theta_dot_hat, wheel_speed_hat, bias_hat), the RMS
    errors theta_rms [rad], theta_dot_rms and wheel_speed_rms [rad/s], and the
    last bias estimate [rad].
    """
    _, theta_dot, _ = smoothed_derivatives(log.t, log.theta)
    _, wheel_speed, _ = smoothed_derivatives(log.t, log.wheel)
    after = log.t >= log.t[0] + settle
    if log.kind == "clamped":
        theta_dot[:] = 0.0  # the vise holds it: quantisation is no motion
    bias = estimates[:, 3]
    return {
        "file": log.file,
        "kind": log.kind,
        "t": log.t,
        "theta_dot_reference": theta_dot,
        "wheel_speed_reference": wheel_speed,
        "theta_hat": estimates[:, 0],
        "theta_dot_hat": estimates[:, 1],
        "wheel_speed_hat": estimates[:, 2],
        "bias_hat": bias,
        "theta_rms": _rms((estimates[:, 0] - log.theta)[after]),
        "theta_dot_rms": _rms((estimates[:, 1] - theta_dot)[after]),
        "wheel_speed_rms": _rms((estimates[:, 2] - wheel_speed)[after]),
        "bias_final": float(bias[-1]) if np.isfinite(bias[-1]) else None,
    }


def accelerometer_angle(log: Log, params: Params) -> tuple[np.ndarray, np.ndarray]:
    """(the pendulum measurement the estimators get, the observer's rows (θ̂, θ̇̂, δ̂)) from
    ``log``'s accelerometers: the model-based observer's tilt θ̂ + δ̂ [rad], the angle as the
    mounted sensors see it (the bias observers then estimate the offset δ from it), on the
    turn of the log's first encoder reading."""
    from rwp_twin.estimators.accel_observer import AccelerometerObserver, run_observer

    if log.accel is None:
        raise LogError(f"{log.file}: no accelerometer columns (--pendulum-sensor "
                       "accelerometers needs them; map them with --columns accel_ax=...)")
    rows = run_observer(AccelerometerObserver(params), log.t, log.accel, log.current)
    # The accelerometers know the angle modulo 2π: put it on the encoder's turn, so that the
    # replay's unwrapped comparison is not off by 2π (hanging is ±π to the sensors).
    turn = 2.0 * np.pi * np.round((log.theta[0] - rows[0, 0]) / (2.0 * np.pi))
    rows[:, 0] += turn
    return rows[:, 0] + rows[:, 2], rows
