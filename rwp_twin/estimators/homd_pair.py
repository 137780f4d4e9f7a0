"""Kind ``homd``: one 2nd-order HOMD per degree of freedom (seed §4.2), no bias estimate.

Pendulum: model part f_p = b1·I + a1·sin(y_θ). Wheel: f_r = b2·I − a1·sin θ (both plus
the joints' friction laws, :mod:`rwp_twin.estimators.friction`),
with θ the best available angle (the measured one here, the bias-corrected one
in the bias estimators, which reuse :func:`wheel_homd_step`). Both model parts
are evaluated at the previous and at the new measurement (the ``implicit``
scheme interpolates between them); the previous measured angle is kept at
S_PREVIOUS_THETA. Gains and α at P_PENDULUM_* and P_WHEEL_*.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from rwp_twin.estimators.friction import friction_accelerations
from rwp_twin.estimators.homd_kernels import homd2_step
from rwp_twin.estimators.layout import (
    P_A1,
    P_B1,
    P_B2,
    P_PENDULUM_ALPHA,
    P_PENDULUM_K1,
    P_PENDULUM_K2,
    P_SCHEME,
    P_WHEEL_ALPHA,
    P_WHEEL_K1,
    P_WHEEL_K2,
    S_PENDULUM_1,
    S_PENDULUM_2,
    S_PREVIOUS_THETA,
    S_WHEEL_1,
    S_WHEEL_2,
    write_estimate,
)


@njit(cache=True)
def pendulum_homd_step(
    state: np.ndarray, p: np.ndarray, y: float, accel_start: float, accel_end: float, h: float
) -> float:
    """Advance the pendulum HOMD on measurement ``y`` [rad]; model part f_p [rad/s²] at both ends.

    Returns the error the correction used (see ``homd2_step``).
    """
    x1, x2, e = homd2_step(
        state[S_PENDULUM_1],
        state[S_PENDULUM_2],
        y,
        accel_start,
        accel_end,
        p[P_PENDULUM_ALPHA],
        p[P_PENDULUM_K1],
        p[P_PENDULUM_K2],
        h,
        p[P_SCHEME],
    )
    state[S_PENDULUM_1] = x1
    state[S_PENDULUM_2] = x2
    return e


@njit(cache=True)
def wheel_homd_step(
    state: np.ndarray,
    p: np.ndarray,
    y_wheel: float,
    theta_start: float,
    theta_end: float,
    current: float,
    h: float,
    friction: float,
) -> None:
    """Advance the wheel HOMD: f_r = b2·I − a1·sin θ + friction, θ [rad] at both ends.

    ``current`` [A] and ``friction`` [rad/s²] (what the joints' friction laws add,
    :func:`rwp_twin.estimators.friction.friction_accelerations`) are held over the sample
    of ``h`` [s].
    """
    drive = p[P_B2] * current + friction
    x1, x2, _ = homd2_step(
        state[S_WHEEL_1],
        state[S_WHEEL_2],
        y_wheel,
        drive - p[P_A1] * math.sin(theta_start),
        drive - p[P_A1] * math.sin(theta_end),
        p[P_WHEEL_ALPHA],
        p[P_WHEEL_K1],
        p[P_WHEEL_K2],
        h,
        p[P_SCHEME],
    )
    state[S_WHEEL_1] = x1
    state[S_WHEEL_2] = x2


@njit(cache=True)
def homd_pair_step(
    state: np.ndarray,
    p: np.ndarray,
    y_theta: float,
    y_wheel: float,
    current: float,
    h: float,
    out: np.ndarray,
) -> None:
    """One sample of kind ``homd``; θ̂ is x̂1, the filtered *measured* angle."""
    previous = state[S_PREVIOUS_THETA]
    pendulum_friction, wheel_friction = friction_accelerations(
        p, state[S_PENDULUM_2], state[S_WHEEL_2], h
    )
    drive = p[P_B1] * current + pendulum_friction
    a1 = p[P_A1]
    pendulum_homd_step(
        state, p, y_theta, drive + a1 * math.sin(previous), drive + a1 * math.sin(y_theta), h
    )
    wheel_homd_step(state, p, y_wheel, previous, y_theta, current, h, wheel_friction)
    state[S_PREVIOUS_THETA] = y_theta
    write_estimate(out, state[S_PENDULUM_1], state[S_PENDULUM_2], state[S_WHEEL_2], math.nan)
