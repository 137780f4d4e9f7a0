"""Kind ``constant-gain``: bias observer with a constant injection L = (l1, l2, l3).

No constant L is stable for both cos q = +1 and −1 (the constant term of the
error polynomial, −a1·cos q·l3, changes sign); for the upper half-plane the
note's LMI design gives L = (546, 1100, −508). L at P_GAIN_0..2.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from rwp_twin.estimators.bias_observer import integrate_observer
from rwp_twin.estimators.homd_pair import wheel_homd_step
from rwp_twin.estimators.layout import (
    OUT_BIAS,
    OUT_THETA,
    OUT_THETA_DOT,
    OUT_WHEEL_SPEED,
    S_BIAS,
    S_PENDULUM_1,
    S_PENDULUM_2,
    S_PREVIOUS_THETA,
    S_WHEEL_2,
)


@njit(cache=True)
def constant_gain_step(
    state: np.ndarray,
    p: np.ndarray,
    y_theta: float,
    y_wheel: float,
    current: float,
    h: float,
    out: np.ndarray,
) -> None:
    """One sample of kind ``constant-gain``."""
    bias = state[S_BIAS]
    y_previous = state[S_PREVIOUS_THETA]
    integrate_observer(state, p, False, y_previous, y_theta, current, h)
    wheel_homd_step(state, p, y_wheel, y_previous - bias, y_theta - bias, current, h)
    state[S_PREVIOUS_THETA] = y_theta
    out[OUT_THETA] = state[S_PENDULUM_1]
    out[OUT_THETA_DOT] = state[S_PENDULUM_2]
    out[OUT_WHEEL_SPEED] = state[S_WHEEL_2]
    out[OUT_BIAS] = state[S_BIAS]
