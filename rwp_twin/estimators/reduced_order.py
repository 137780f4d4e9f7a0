"""Kind ``reduced``: reduced-order bias observer on top of the pendulum HOMD (docs/design.md §4).

With the velocity x_2 taken from the HOMD, the bias estimate is

    d̂ = L·(x_2 + z),   ż = −a1·sin q − b1·I,   q = y − d̂

(plus the friction the model part knows, :mod:`rwp_twin.estimators.friction`, in ż and in
the HOMD alike).

Sign convention, worked out: along the plant, ẋ_2 = b1·I + a1·sin(y − d), so
d̂' = L·(ẋ_2 + ż) = L·a1·(sin(y − d) − sin q) ≈ L·a1·cos q·(d̂ − d). The bias
error therefore decays when L·a1·cos q < 0, and L(q) = −L0·sign(cos q) with
L0 > 0 makes the rate L0·a1·|cos q| on every trajectory (it vanishes only
where cos q = 0, where the bias is unobservable). L0 is stored at P_REDUCED_L0.

Because L switches, d̂ is propagated in increments, d̂ += L·(Δx̂_2 + Δz), which
is d̂ = L·(x_2 + z) wherever L is constant and stays continuous where it
flips. The HOMD's model part uses the bias-corrected angle q, so its velocity
loses the bias-induced error as d̂ converges; its x̂1 estimates the measured
angle y, and θ̂ = x̂1 − d̂.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from rwp_twin.estimators.friction import friction_accelerations
from rwp_twin.estimators.homd_kernels import velocity_drift
from rwp_twin.estimators.homd_pair import pendulum_homd_step, wheel_homd_step
from rwp_twin.estimators.layout import (
    P_A1,
    P_B1,
    P_BIAS_FROZEN,
    P_REDUCED_L0,
    P_SCHEME,
    S_BIAS,
    S_PENDULUM_1,
    S_PENDULUM_2,
    S_PREVIOUS_THETA,
    S_WHEEL_2,
    write_estimate,
)


@njit(cache=True)
def reduced_order_step(
    state: np.ndarray,
    p: np.ndarray,
    y_theta: float,
    y_wheel: float,
    current: float,
    h: float,
    out: np.ndarray,
) -> None:
    """One sample of kind ``reduced``."""
    a1, b1 = p[P_A1], p[P_B1]
    bias = state[S_BIAS]
    q_start = state[S_PREVIOUS_THETA] - bias
    q_end = y_theta - bias
    gain = -p[P_REDUCED_L0] if math.cos(q_end) >= 0.0 else p[P_REDUCED_L0]
    if p[P_BIAS_FROZEN] != 0.0:
        gain = 0.0  # the loop holds d̂ (layout.P_BIAS_FROZEN)
    pendulum_friction, wheel_friction = friction_accelerations(
        p, state[S_PENDULUM_2], state[S_WHEEL_2], h
    )
    drive = b1 * current + pendulum_friction
    accel_start = drive + a1 * math.sin(q_start)
    accel_end = drive + a1 * math.sin(q_end)
    velocity_before = state[S_PENDULUM_2]
    pendulum_homd_step(state, p, y_theta, accel_start, accel_end, h)
    # ż = −a1·sin q − b1·I, integrated exactly as the HOMD integrates its model part.
    z_increment = -h * velocity_drift(accel_start, accel_end, p[P_SCHEME])
    state[S_BIAS] = bias + gain * (state[S_PENDULUM_2] - velocity_before + z_increment)
    wheel_homd_step(state, p, y_wheel, q_start, q_end, current, h, wheel_friction)
    state[S_PREVIOUS_THETA] = y_theta
    bias = state[S_BIAS]
    write_estimate(out, state[S_PENDULUM_1] - bias, state[S_PENDULUM_2], state[S_WHEEL_2], bias)
