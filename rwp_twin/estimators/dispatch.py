"""The two kernels the closed loop calls every tick, whatever the estimator kind.

``estimator_reset`` starts every kind from the first measurement: position
estimates at the measured angles, velocities and the bias estimate at zero.
``estimator_step`` advances one sample. Neither allocates. A non-finite
measurement, current or sample time (a dropped sensor frame) leaves the state
untouched and writes NaN estimates, which the controller turns into zero
current; the next valid sample carries on from the held state. Kind
``true`` does nothing: the loop fills ``out`` with the true plant state.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from rwp_twin.estimators.bias_observer import linear_observer_step
from rwp_twin.estimators.finite_difference import finite_difference_step
from rwp_twin.estimators.homd_bias import homd_bias_step
from rwp_twin.estimators.homd_pair import homd_pair_step
from rwp_twin.estimators.layout import (
    ESTIMATE_SIZE,
    KIND_CANONICAL,
    KIND_CONSTANT_GAIN,
    KIND_FINITE_DIFFERENCE,
    KIND_HOMD,
    KIND_HOMD_BIAS,
    KIND_REDUCED,
    KIND_TRUE,
    S_PENDULUM_1,
    S_PREVIOUS_THETA,
    S_PREVIOUS_WHEEL,
    S_WHEEL_1,
)
from rwp_twin.estimators.reduced_order import reduced_order_step


@njit(cache=True)
def estimator_reset(
    kind: int, state: np.ndarray, est_params: np.ndarray, y_theta: float, y_wheel: float
) -> None:
    """Initialise ``state`` from the first measured angles y_theta, y_wheel [rad]."""
    if kind == KIND_TRUE:
        return
    state[:] = 0.0
    state[S_PENDULUM_1] = y_theta
    state[S_WHEEL_1] = y_wheel
    state[S_PREVIOUS_THETA] = y_theta
    state[S_PREVIOUS_WHEEL] = y_wheel


@njit(cache=True)
def estimator_step(
    kind: int,
    state: np.ndarray,
    est_params: np.ndarray,
    y_theta: float,
    y_wheel: float,
    current: float,
    dt: float,
    out: np.ndarray,
) -> None:
    """Advance one sample of ``dt`` [s] and write (θ̂, θ̇̂, θ̇_r̂, d̂) into ``out``.

    y_theta: measured pendulum angle [rad] (θ + bias + noise, quantised);
    y_wheel: measured relative wheel angle θ_r [rad]; current: the current
    applied over the sample just ended [A].
    """
    if kind == KIND_TRUE:
        return
    usable = math.isfinite(y_theta) and math.isfinite(y_wheel) and math.isfinite(current)
    if not (usable and math.isfinite(dt) and dt > 0.0):
        for i in range(ESTIMATE_SIZE):
            out[i] = math.nan
        return
    if kind == KIND_HOMD:
        homd_pair_step(state, est_params, y_theta, y_wheel, current, dt, out)
    elif kind == KIND_HOMD_BIAS:
        homd_bias_step(state, est_params, y_theta, y_wheel, current, dt, out)
    elif kind == KIND_CONSTANT_GAIN or kind == KIND_CANONICAL:
        canonical = kind == KIND_CANONICAL
        linear_observer_step(state, est_params, canonical, y_theta, y_wheel, current, dt, out)
    elif kind == KIND_REDUCED:
        reduced_order_step(state, est_params, y_theta, y_wheel, current, dt, out)
    elif kind == KIND_FINITE_DIFFERENCE:
        finite_difference_step(state, est_params, y_theta, y_wheel, current, dt, out)
    else:
        for i in range(ESTIMATE_SIZE):
            out[i] = math.nan
