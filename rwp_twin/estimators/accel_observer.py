"""The pendulum angle from two accelerometers (docs/accelerometers.md, issue 18 item 3).

**Two-sensor tilt.** Each reading is first undone of its offset, scale and mounting
angle (:mod:`rwp_twin.plant.accelerometers` gives the model), leaving the specific
force (f_x, f_y) [g] in the pendulum's frame. With μ = r_A/r_B,

    f_xA − μ·f_xB = (μ − 1)·sin θ,    −(f_yA − μ·f_yB) = (μ − 1)·cos θ,

because the tangential (r·θ̈) and centripetal (r·θ̇²) terms are proportional to r and
cancel: θ = atan2(f_xA − μ·f_xB, −(f_yA − μ·f_yB)) (signs swapped when μ < 1). The
authors' formula is this with μ = 2, no offsets and no misalignment.

**Model-based observer** (kind ``accel-observer``). An extended Kalman filter of
x = (θ, θ̇, δ, β) with the plant's pendulum model

    θ̈ = a1·sin θ + b1·I + β,      δ' = 0,    β' = white noise,

where δ is the mount's offset (the seed's bias: the sensors see θ + δ) and β the
acceleration the model misses (a hand, friction, a wrong a1). It is measured by

- the two-sensor tilt z = θ + δ when all four axes are inside their range;
- otherwise each axis still inside its range on its own, predicted by the sensor
  model with θ̈ and θ̇ from the state (this is where the current and the plant model
  reject the acceleration terms): a reading past the range carries no information
  and is left out, so a saturating hard mount does not pull the angle.

Each axis's noise variance follows the wheel's vibration online: an exponential mean
(time constant ``vibration_tau``) of the squared residuals, never below
``noise_floor``² (the mount decides the vibration; this needs no per-mount constant).
An innovation beyond ``gate`` standard deviations is not used (a knock, a spike).

**Reset** (documented for the loop and the dashboard): the pendulum is taken to be at
rest at the equilibrium nearest to the first tilt (hanging θ = −π or upright 0, on
the same turn), and the first tilt's difference from it starts δ, with the prior
spread ``offset_std``. A reset while the pendulum swings therefore starts δ wrong by
the swing's angle: reset it at rest.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from rwp_twin.checks import MAX_GAIN
from rwp_twin.errors import UserError
from rwp_twin.estimators.homogeneous import as_number
from rwp_twin.params import Params
from rwp_twin.plant.accelerometers import (
    AP_ANGLE_A,
    AP_DISTANCE_A,
    AP_DISTANCE_B,
    AP_GRAVITY,
    AP_OFFSET_AX,
    AP_OFFSET_AY,
    AP_RANGE,
    AP_RESOLUTION,
    AP_SCALE_AX,
    AP_SCALE_AY,
    READINGS,
    accel_params_of,
)

N = 4
"""Observer states: θ [rad], θ̇ [rad/s], δ [rad], β [rad/s²]."""
(OP_A1, OP_B1, OP_Q, OP_QB, OP_OFFSET_STD, OP_FLOOR, OP_TAU, OP_GATE,
 OP_TILT_STD) = range(9)
"""Observer parameters: a1 [1/s²], b1 [rad/(s²·A)], acceleration noise q [(rad/s²)²·s],
β's random walk qb [(rad/s³)²·s], δ's prior std [rad], axis noise floor [g], the vibration
mean's time constant [s], the gate [standard deviations], the tilt's own noise [rad]."""
OBSERVER_PARAM_SIZE = 9
X0 = 0
P0 = N
R0 = N + N * N
F0 = R0 + READINGS
T0 = F0 + N * N
H0 = T0 + N * N
Y0 = H0 + READINGS * N
K0 = Y0 + READINGS
OBSERVER_STATE_SIZE = K0 + N
"""x (4), P (4×4, row major), the axes' noise variances (4) [g²], then scratch the step
reuses so that it allocates nothing: F (4×4), a product (4×4), the measurement rows
(4×4), the predicted readings (4), P·h (4)."""


@njit(cache=True)
def body_force(ap: np.ndarray, readings: np.ndarray, k: int) -> tuple[float, float]:
    """Sensor ``k``'s (f_x, f_y) [g] in the pendulum's frame: offset, scale and mounting
    angle undone."""
    x = (readings[2 * k] - ap[AP_OFFSET_AX + 2 * k]) / ap[AP_SCALE_AX + 2 * k]
    y = (readings[2 * k + 1] - ap[AP_OFFSET_AY + 2 * k]) / ap[AP_SCALE_AY + 2 * k]
    phi = ap[AP_ANGLE_A + k]
    c, s = math.cos(phi), math.sin(phi)
    return c * x - s * y, s * x + c * y


@njit(cache=True)
def two_sensor_tilt(ap: np.ndarray, readings: np.ndarray) -> float:
    """θ + δ [rad] from the four readings [g] with μ = r_A/r_B (module docstring)."""
    mu = ap[AP_DISTANCE_A] / ap[AP_DISTANCE_B]
    xa, ya = body_force(ap, readings, 0)
    xb, yb = body_force(ap, readings, 1)
    sign = 1.0 if mu > 1.0 else -1.0
    return math.atan2(sign * (xa - mu * xb), -sign * (ya - mu * yb))


def two_sensor_tilt_array(ap: np.ndarray, readings: np.ndarray) -> np.ndarray:
    """:func:`two_sensor_tilt` of every row of ``readings`` (N×4 [g]) [rad]."""
    return np.array([two_sensor_tilt(ap, np.ascontiguousarray(row)) for row in readings])


def authors_tilt(readings: np.ndarray) -> np.ndarray:
    """The authors' formula atan2(x_A − 2·x_B, −(y_A − 2·y_B)) of every row [rad]."""
    return np.arctan2(readings[:, 0] - 2.0 * readings[:, 2],
                      -(readings[:, 1] - 2.0 * readings[:, 3]))


@njit(cache=True)
def _wrap(angle: float) -> float:
    return angle - 2.0 * math.pi * math.floor((angle + math.pi) / (2.0 * math.pi))


@njit(cache=True)
def _in_range(ap: np.ndarray, value: float) -> bool:
    # Two counts inside full scale: the ADXL345 saturates one count inside it.
    return math.isfinite(value) and abs(value) < ap[AP_RANGE] - 2.0 * ap[AP_RESOLUTION]


@njit(cache=True)
def accel_observer_reset(
    ap: np.ndarray, op: np.ndarray, st: np.ndarray, readings: np.ndarray
) -> None:
    """Start at rest at the equilibrium nearest the first tilt (module docstring)."""
    st[:] = 0.0
    z = two_sensor_tilt(ap, readings)
    equilibrium = 0.0 if math.cos(z) >= 0.0 else -math.pi
    equilibrium += 2.0 * math.pi * math.floor((z - equilibrium) / (2.0 * math.pi) + 0.5)
    st[X0] = equilibrium
    st[X0 + 2] = _wrap(z - equilibrium)
    st[P0 + 0 * N + 0] = 1e-6
    st[P0 + 1 * N + 1] = 1e-4
    st[P0 + 2 * N + 2] = op[OP_OFFSET_STD] ** 2
    st[P0 + 3 * N + 3] = 1e-2
    for j in range(READINGS):
        st[R0 + j] = op[OP_FLOOR] ** 2


@njit(cache=True)
def _update(st: np.ndarray, row: int, innovation: float, noise: float, gate: float) -> None:
    """One scalar Kalman update with the measurement row at st[row:row + 4]; skipped past
    the gate."""
    s = noise
    for i in range(N):
        acc = 0.0
        for j in range(N):
            acc += st[P0 + i * N + j] * st[row + j]
        st[K0 + i] = acc
        s += st[row + i] * acc
    if not (s > 0.0) or innovation * innovation > gate * gate * s:
        return
    for i in range(N):
        st[X0 + i] += st[K0 + i] / s * innovation
    for i in range(N):
        for j in range(N):
            st[P0 + i * N + j] -= st[K0 + i] * st[K0 + j] / s


@njit(cache=True)
def accel_observer_step(
    ap: np.ndarray,
    op: np.ndarray,
    st: np.ndarray,
    readings: np.ndarray,
    current: float,
    dt: float,
    out: np.ndarray,
) -> None:
    """Advance over ``dt`` [s] with the current [A] applied over it, then use the four
    readings [g]; writes (θ̂ [rad], θ̇̂ [rad/s], δ̂ [rad]) into ``out``. A non-finite current
    or step leaves the state as it is and writes NaN."""
    if not (math.isfinite(current) and math.isfinite(dt) and dt > 0.0):
        out[0] = out[1] = out[2] = math.nan
        return
    a1, b1 = op[OP_A1], op[OP_B1]
    theta, rate, beta = st[X0], st[X0 + 1], st[X0 + 3]
    accel = a1 * math.sin(theta) + b1 * current + beta
    # F = ∂(x after)/∂(x before) of the step below (θ, θ̇ by a constant-acceleration step).
    for i in range(N * N):
        st[F0 + i] = 0.0
    for i in range(N):
        st[F0 + i * N + i] = 1.0
    st[F0 + 0 * N + 0] = 1.0 + 0.5 * dt * dt * a1 * math.cos(theta)
    st[F0 + 0 * N + 1] = dt
    st[F0 + 0 * N + 3] = 0.5 * dt * dt
    st[F0 + 1 * N + 0] = dt * a1 * math.cos(theta)
    st[F0 + 1 * N + 3] = dt
    st[X0] = theta + dt * rate + 0.5 * dt * dt * accel
    st[X0 + 1] = rate + dt * accel
    # P ← F·P·Fᵀ + Q through the scratch product T = F·P.
    for i in range(N):
        for j in range(N):
            acc = 0.0
            for m in range(N):
                acc += st[F0 + i * N + m] * st[P0 + m * N + j]
            st[T0 + i * N + j] = acc
    for i in range(N):
        for j in range(N):
            acc = 0.0
            for m in range(N):
                acc += st[T0 + i * N + m] * st[F0 + j * N + m]
            st[P0 + i * N + j] = acc
    q = op[OP_Q]
    st[P0 + 0] += q * dt ** 3 / 3.0
    st[P0 + 1] += q * dt ** 2 / 2.0
    st[P0 + N] += q * dt ** 2 / 2.0
    st[P0 + N + 1] += q * dt
    st[P0 + 3 * N + 3] += op[OP_QB] * dt
    theta, rate, offset, beta = st[X0], st[X0 + 1], st[X0 + 2], st[X0 + 3]
    accel = a1 * math.sin(theta) + b1 * current + beta
    tilt = theta + offset
    g = ap[AP_GRAVITY]
    lam = min(1.0, dt / op[OP_TAU])
    floor2 = op[OP_FLOOR] ** 2
    usable = 0
    sin_tilt, cos_tilt, cos_theta = math.sin(tilt), math.cos(tilt), math.cos(theta)
    for k in range(2):
        r = ap[AP_DISTANCE_A + k]
        # The sensor sees gravity at the tilt θ + δ and moves with the true θ.
        fx = r * accel / g - sin_tilt
        fy = cos_tilt - r * rate * rate / g
        phi = ap[AP_ANGLE_A + k]
        c, s = math.cos(phi), math.sin(phi)
        sx, sy = ap[AP_SCALE_AX + 2 * k], ap[AP_SCALE_AY + 2 * k]
        st[Y0 + 2 * k] = sx * (c * fx + s * fy) + ap[AP_OFFSET_AX + 2 * k]
        st[Y0 + 2 * k + 1] = sy * (-s * fx + c * fy) + ap[AP_OFFSET_AY + 2 * k]
        # ∂(f_x, f_y)/∂(θ, θ̇, δ, β), then turned and scaled like the readings.
        for i in range(N):
            if i == 0:
                dfx, dfy = r * a1 * cos_theta / g - cos_tilt, -sin_tilt
            elif i == 1:
                dfx, dfy = 0.0, -2.0 * r * rate / g
            elif i == 2:
                dfx, dfy = -cos_tilt, -sin_tilt
            else:
                dfx, dfy = r / g, 0.0
            st[H0 + (2 * k) * N + i] = sx * (c * dfx + s * dfy)
            st[H0 + (2 * k + 1) * N + i] = sy * (-s * dfx + c * dfy)
    for j in range(READINGS):
        if _in_range(ap, readings[j]):
            usable += 1
            residual = readings[j] - st[Y0 + j]
            spread = 0.0
            for i in range(N):
                for m in range(N):
                    spread += st[H0 + j * N + i] * st[P0 + i * N + m] * st[H0 + j * N + m]
            st[R0 + j] = (1.0 - lam) * st[R0 + j] + lam * max(residual * residual - spread,
                                                               floor2)
    gate = op[OP_GATE]
    if usable == READINGS:
        mu = ap[AP_DISTANCE_A] / ap[AP_DISTANCE_B]
        # The tilt's noise: the axes' through the formula's weights (1, μ)/(μ − 1).
        mean_var = 0.25 * (st[R0] + st[R0 + 1] + st[R0 + 2] + st[R0 + 3])
        noise = op[OP_TILT_STD] ** 2 + mean_var * (1.0 + mu * mu) / ((mu - 1.0) ** 2)
        # The tilt's row (1, 0, 1, 0) goes in the first measurement row's place.
        st[H0], st[H0 + 1], st[H0 + 2], st[H0 + 3] = 1.0, 0.0, 1.0, 0.0
        _update(st, H0, _wrap(two_sensor_tilt(ap, readings) - tilt), noise, gate)
    else:
        for j in range(READINGS):
            if _in_range(ap, readings[j]):
                _update(st, H0 + j * N, readings[j] - st[Y0 + j], st[R0 + j], gate)
    out[0] = st[X0]
    out[1] = st[X0 + 1]
    out[2] = st[X0 + 2]


DEFAULTS = {
    "process_noise": 100.0,
    "model_error_noise": 1000.0,
    "offset_std": 0.02,
    "noise_floor": 0.03,
    "vibration_tau": 0.3,
    "gate": 5.0,
    "tilt_std": 0.03,
}
"""The observer's tuning (docs/accelerometers.md: chosen on the shared logs by leaving
each one out in turn)."""


class AccelerometerObserver:
    """The model-based observer over the compiled kernels (module docstring).

    ``params`` gives a1, b1 and the accelerometers (its ``[accelerometers]`` section, or
    the default boards); the options are :data:`DEFAULTS`' keys.
    """

    name = "accel-observer"

    def __init__(self, params: Params, **options: float) -> None:
        unknown = sorted(set(options) - set(DEFAULTS))
        if unknown:
            raise UserError(f"{self.name}: unknown option {unknown[0]!r} (expected one of "
                            f"{', '.join(DEFAULTS)})")
        values = {**DEFAULTS, **options}
        checked = {}
        for key, value in values.items():
            number = as_number(value, f"{self.name}: {key}")
            if not (math.isfinite(number) and 0 < number <= MAX_GAIN):
                raise UserError(f"{self.name}: {key} must be positive and at most "
                                f"{MAX_GAIN:g}, got {value!r}")
            checked[key] = number
        self.accel_params = accel_params_of(params)
        self.params = np.zeros(OBSERVER_PARAM_SIZE)
        self.params[OP_A1], self.params[OP_B1] = params.a1, params.b1
        self.params[OP_Q] = checked["process_noise"]
        self.params[OP_QB] = checked["model_error_noise"]
        self.params[OP_OFFSET_STD] = checked["offset_std"]
        self.params[OP_FLOOR] = checked["noise_floor"]
        self.params[OP_TAU] = checked["vibration_tau"]
        self.params[OP_GATE] = checked["gate"]
        self.params[OP_TILT_STD] = checked["tilt_std"]
        self.state = np.zeros(OBSERVER_STATE_SIZE)
        self.out = np.full(3, math.nan)

    def reset(self, readings: np.ndarray) -> None:
        """Start from the first four readings [g], the pendulum at rest."""
        accel_observer_reset(self.accel_params, self.params, self.state,
                             np.ascontiguousarray(readings, dtype=float))
        self.out[:] = (self.state[X0], 0.0, self.state[X0 + 2])

    def step(self, readings: np.ndarray, current: float, dt: float) -> np.ndarray:
        """One sample → a copy of (θ̂ [rad], θ̇̂ [rad/s], δ̂ [rad])."""
        accel_observer_step(self.accel_params, self.params, self.state,
                            np.ascontiguousarray(readings, dtype=float), float(current),
                            float(dt), self.out)
        return self.out.copy()


def run_observer(observer: AccelerometerObserver, t: np.ndarray, readings: np.ndarray,
                 current: np.ndarray) -> np.ndarray:
    """Rows (θ̂, θ̇̂, δ̂) over a log: times [s], readings (N×4 [g]), current [A] (the mean
    over each interval is applied, as :func:`rwp_twin.identify.offline.run_estimator`)."""
    return _run(observer.accel_params, observer.params, observer.state,
                np.ascontiguousarray(t, dtype=float), np.ascontiguousarray(readings, dtype=float),
                np.ascontiguousarray(current, dtype=float))


@njit(cache=True)
def _run(ap: np.ndarray, op: np.ndarray, st: np.ndarray, t: np.ndarray, readings: np.ndarray,
         current: np.ndarray) -> np.ndarray:
    rows = np.full((len(t), 3), np.nan)
    accel_observer_reset(ap, op, st, readings[0])
    rows[0, 0], rows[0, 1], rows[0, 2] = st[X0], 0.0, st[X0 + 2]
    out = np.zeros(3)
    for i in range(1, len(t)):
        mean = 0.5 * (current[i - 1] + current[i])
        accel_observer_step(ap, op, st, readings[i], mean, t[i] - t[i - 1], out)
        rows[i, 0], rows[i, 1], rows[i, 2] = out[0], out[1], out[2]
    return rows
