"""``identify --sensors``: the accelerometers' constants from logs that carry the encoder too.

For each sensor (A, then B) the model of :mod:`rwp_twin.plant.accelerometers` is fitted
by least squares to the readings inside the range, with θ, θ̇, θ̈ from the encoder
(smoothed derivatives, :mod:`rwp_twin.identify.derivatives`): the distance r, the
mounting angle φ and the two zero-g offsets. Near hanging a mounting angle and an
x offset shift the reading alike (they separate only through the swing's amplitude), so
the offsets carry a prior of :data:`OFFSET_PRIOR` (the ADXL345's typical zero-g
offset): without it the fit trades +0.1 rad of φ for +0.1 g of offset. The scales are
left at 1 (the logs' gravity magnitude does not pin them better than the offsets').

The noise model is then fitted to the squared residuals of all four axes:
σ² = σ₀² + (v_I·I)² + (v_ω·θ̇_r)² by non-negative least squares, with θ̇_r from the
wheel encoder; rate, range and resolution are read off the readings.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
from scipy.optimize import least_squares, nnls

from rwp_twin.errors import UserError
from rwp_twin.identify.derivatives import smoothed_derivatives
from rwp_twin.identify.logs import Log
from rwp_twin.params import ADXL345_RANGES, Accelerometers

OFFSET_PRIOR = 0.04
"""Standard deviation of the zero-g offsets' prior [g]: the ADXL345 data sheet's typical
x/y zero-g offset, 40 mg."""
EDGE = 0.1
"""Seconds left out at each end of a log: the smoothed derivatives' filter edge."""


class SensorFitError(UserError):
    """The logs cannot identify the accelerometers; one line naming the file."""


def _derivatives(log: Log) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    theta, rate, accel = smoothed_derivatives(log.t, log.theta)
    return theta, rate, accel


def _usable(log: Log, limit: float) -> np.ndarray:
    assert log.accel is not None
    inside = np.all(np.abs(log.accel) < limit, axis=1)
    edges = (log.t > log.t[0] + EDGE) & (log.t < log.t[-1] - EDGE)
    return inside & edges


def _predict(p: np.ndarray, theta: np.ndarray, rate: np.ndarray, accel: np.ndarray,
             gravity: float) -> tuple[np.ndarray, np.ndarray]:
    r, phi, ox, oy = p
    fx = r * accel / gravity - np.sin(theta)
    fy = np.cos(theta) - r * rate**2 / gravity
    c, s = math.cos(phi), math.sin(phi)
    return c * fx + s * fy + ox, -s * fx + c * fy + oy


def read_range(logs: list[Log]) -> float:
    """The smallest ADXL345 range [g] that holds every reading of ``logs``."""
    peak = max(float(np.max(np.abs(log.accel))) for log in logs if log.accel is not None)
    for full_scale in ADXL345_RANGES:
        if peak <= full_scale:
            return full_scale
    return ADXL345_RANGES[-1]


def read_resolution(logs: list[Log]) -> float:
    """The readings' step [g]: the most common smallest gap between distinct values."""
    gaps = []
    for log in logs:
        assert log.accel is not None
        for column in log.accel.T:
            values = np.unique(np.round(column, 6))
            if values.size > 1:
                gaps.append(float(np.min(np.diff(values))))
    return float(np.median(gaps)) if gaps else 0.0


def fit_sensors(logs: list[Log], gravity: float) -> tuple[Accelerometers, dict[str, Any]]:
    """The accelerometers fitted jointly to ``logs`` and a report (per-axis residual
    RMS [g], the noise model's terms, the samples used and left out)."""
    with_accel = [log for log in logs if log.accel is not None]
    if not with_accel:
        raise SensorFitError(f"{logs[0].file}: no accelerometer columns (--sensors needs logs "
                             "with accelerometer readings beside the pendulum encoder)")
    full_scale = read_range(with_accel)
    resolution = read_resolution(with_accel)
    limit = full_scale - 2.0 * resolution
    data = []
    for log in with_accel:
        theta, rate, accel = _derivatives(log)
        keep = _usable(log, limit)
        if np.count_nonzero(keep) < 50:
            raise SensorFitError(f"{log.file}: fewer than 50 samples inside the range "
                                 f"(±{limit:.3g} g) to fit the accelerometers on")
        data.append((log, keep, theta, rate, accel))
    fitted = []
    for k in range(2):
        def residuals(p: np.ndarray, k: int = k) -> np.ndarray:
            parts = []
            for log, keep, theta, rate, accel in data:
                assert log.accel is not None
                x, y = _predict(p, theta[keep], rate[keep], accel[keep], gravity)
                scale = 1.0 / math.sqrt(np.count_nonzero(keep))
                parts += [(x - log.accel[keep, 2 * k]) * scale,
                          (y - log.accel[keep, 2 * k + 1]) * scale]
            # The offsets' prior, weighted like one sample's worth of a 0.04 g residual.
            parts.append(np.array([p[2], p[3]]) / OFFSET_PRIOR * 0.03)
            return np.concatenate(parts)

        solution = least_squares(residuals, np.array([0.1, 0.0, 0.0, 0.0]),
                                 bounds=([1e-4, -math.pi, -1.0, -1.0], [10.0, math.pi, 1.0, 1.0]))
        fitted.append(solution.x)
    (ra, pa, oxa, oya), (rb, pb, oxb, oyb) = fitted
    # The noise model on the squared residuals of every axis.
    squares, design = [], []
    per_log = []
    for log, keep, theta, rate, accel in data:
        assert log.accel is not None
        residual = np.zeros((np.count_nonzero(keep), 4))
        for k, p in enumerate(fitted):
            x, y = _predict(p, theta[keep], rate[keep], accel[keep], gravity)
            residual[:, 2 * k] = log.accel[keep, 2 * k] - x
            residual[:, 2 * k + 1] = log.accel[keep, 2 * k + 1] - y
        _, wheel_speed, _ = smoothed_derivatives(log.t, log.wheel)
        current = log.current[keep]
        speed = wheel_speed[keep]
        mean_square = np.mean(residual**2, axis=1)
        squares.append(mean_square)
        design.append(np.column_stack([np.ones_like(current), current**2, speed**2]))
        per_log.append({"file": log.file, "samples": int(np.count_nonzero(keep)),
                        "left_out": int(len(log.t) - np.count_nonzero(keep)),
                        "residual_rms": [float(v) for v in np.sqrt(np.mean(residual**2, axis=0))]})
    coefficients, _ = nnls(np.vstack(design), np.concatenate(squares))
    floor, per_current, per_speed = (math.sqrt(max(c, 0.0)) for c in coefficients)
    rate_hz = 1.0 / float(np.median(np.concatenate([np.diff(log.t) for log in with_accel])))
    sensors = Accelerometers(
        distance_a=float(ra), distance_b=float(rb), angle_a=float(pa), angle_b=float(pb),
        offset_ax=float(oxa), offset_ay=float(oya), offset_bx=float(oxb), offset_by=float(oyb),
        range=full_scale, resolution=resolution, rate=rate_hz, noise_std=floor,
        vibration_current=per_current, vibration_speed=per_speed,
    )
    if math.isclose(sensors.distance_a, sensors.distance_b, rel_tol=1e-3):
        raise SensorFitError(f"{with_accel[0].file}: the two sensors fit at the same distance "
                             f"({sensors.distance_a:.3g} m): the logs cannot separate them")
    report = {"sensors": dataclasses.asdict(sensors), "mu": sensors.mu, "logs": per_log}
    return sensors, report


SETTLE = 2.0
"""Seconds left out of an angle's RMS at the start of a log (the issue's "after the first
2 s"): the observer's δ and vibration estimates settle."""


def _wrapped_rms(error: np.ndarray) -> float | None:
    wrapped = np.angle(np.exp(1j * error))
    finite = wrapped[np.isfinite(wrapped)]
    return float(np.sqrt(np.mean(finite**2))) if finite.size else None


def angle_errors(log: Log, params: Any, settle: float = SETTLE) -> dict[str, Any]:
    """The accelerometer angles of ``log`` against its encoder, RMS [rad] after ``settle``
    seconds with the offset included: the authors' formula, the two-sensor tilt with
    ``params``' accelerometers, and the model-based observer (its θ̂, offset removed)."""
    from rwp_twin.estimators.accel_observer import (
        AccelerometerObserver,
        authors_tilt,
        run_observer,
        two_sensor_tilt_array,
    )

    if log.accel is None:
        raise SensorFitError(f"{log.file}: no accelerometer columns")
    observer = AccelerometerObserver(params)
    rows = run_observer(observer, log.t, log.accel, log.current)
    after = log.t >= log.t[0] + settle
    formula = authors_tilt(log.accel)
    tilt = two_sensor_tilt_array(observer.accel_params, log.accel)
    return {
        "file": log.file,
        "formula_rms": _wrapped_rms((formula - log.theta)[after]),
        "formula_mean": float(np.mean(np.angle(np.exp(1j * (formula - log.theta))))),
        "tilt_rms": _wrapped_rms((tilt - log.theta)[after]),
        "observer_rms": _wrapped_rms((rows[:, 0] - log.theta)[after]),
        "offset_final": float(rows[-1, 2]),
        "t": log.t, "formula": formula, "tilt": tilt, "observer": rows[:, 0],
        "encoder": log.theta,
    }


def cross_validate_sensors(logs: list[Log], params: Any) -> list[dict[str, Any]]:
    """Each log's :func:`angle_errors` with the sensors fitted on the others only."""
    rows = []
    for i, held_out in enumerate(logs):
        rest = [log for j, log in enumerate(logs) if j != i]
        sensors, _ = fit_sensors(rest, params.gravity)
        row = angle_errors(held_out, dataclasses.replace(params, accelerometers=sensors))
        row["fitted_on"] = [log.file for log in rest]
        rows.append(row)
    return rows
