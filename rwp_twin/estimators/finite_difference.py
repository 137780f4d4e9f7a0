"""Kind ``finite-difference``: the baseline a user would otherwise write; no bias estimate.

Each velocity is the backward difference of the measured angle, (y_k − y_{k−1})/h,
through a first-order low-pass v' = ω_c·(raw − v). The low-pass is discretised
exactly for an input held over the sample: v += (1 − exp(−ω_c·h))·(raw − v).
Cut-offs ω_c [rad/s]: P_PENDULUM_CUTOFF and P_WHEEL_CUTOFF (defaults and
why in docs/estimators.md).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from rwp_twin.estimators.layout import (
    P_PENDULUM_CUTOFF,
    P_WHEEL_CUTOFF,
    S_PENDULUM_2,
    S_PREVIOUS_THETA,
    S_PREVIOUS_WHEEL,
    S_WHEEL_2,
    write_estimate,
)


@njit(cache=True)
def filtered_difference(
    velocity: float, y: float, previous: float, cutoff: float, h: float
) -> float:
    """The low-passed backward difference after one sample [units of y per s]."""
    raw = (y - previous) / h
    return velocity + (1.0 - math.exp(-cutoff * h)) * (raw - velocity)


@njit(cache=True)
def finite_difference_step(
    state: np.ndarray,
    p: np.ndarray,
    y_theta: float,
    y_wheel: float,
    current: float,
    h: float,
    out: np.ndarray,
) -> None:
    """One sample of kind ``finite-difference``; ``current`` is not used."""
    state[S_PENDULUM_2] = filtered_difference(
        state[S_PENDULUM_2], y_theta, state[S_PREVIOUS_THETA], p[P_PENDULUM_CUTOFF], h
    )
    state[S_WHEEL_2] = filtered_difference(
        state[S_WHEEL_2], y_wheel, state[S_PREVIOUS_WHEEL], p[P_WHEEL_CUTOFF], h
    )
    state[S_PREVIOUS_THETA] = y_theta
    state[S_PREVIOUS_WHEEL] = y_wheel
    write_estimate(out, y_theta, state[S_PENDULUM_2], state[S_WHEEL_2], math.nan)
