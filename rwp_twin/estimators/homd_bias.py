"""Kind ``homd-bias``: the HOMD with bias estimation, the authors' final design (docs/design.md §4).

    e_p = x̂1 + d̂ − y,
    x̂1' = x̂2 − k1·⌈e_p⌋^α,
    x̂2' = f_p(y − d̂, I) − k2·⌈e_p⌋^(2α−1),
    d̂'  = −L·k2·⌈e_p⌋^(2α−1).

Linearised about upright the error polynomial is
s³ + (k1 + L·k2)·s² + k2·s − a1·L·k2, so L must be negative (the authors ran
L = −0.033 with α = 0.75, k = (7, 12)). L is stored at P_HOMD_BIAS_L.

**Over the whole circle** (issue 18 item 5): about any q the constant term is
−a1·cos q·L·k2, which changes sign below the horizontal, so the authors' constant L
runs away hanging (a final d̂ of 3.55 rad on the rig's hanging chirp-b). The kernel
injects L·sign(cos q), q = y − d̂, as the reduced-order observer does: the constant
term is a1·|cos q|·|L|·k2 > 0 on every trajectory, and the s² term k1 − |L|·k2 hanging
stays positive (k1 = 7 > 0.4). Upright nothing changes; at cos q = 0 the bias is
unobservable whatever the gain.

Discretisation: within a sample d̂ is held, so the pendulum HOMD runs on the
bias-corrected measurement y − d̂ (its x̂1 then estimates the true angle), and
d̂ is updated afterwards with the error the HOMD step used. Treating d̂
implicitly too would put h·(h + L)·k2 in front of ⌈e⌋^(2α−1) in the implicit
equation, which is negative for L < −h and would break its uniqueness.

With P_BIAS_FROZEN set (the controller is not balancing) d̂ is held and the
HOMD runs on y − d̂ alone: its model part a1·sin θ holds over the full circle.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from rwp_twin.estimators.friction import friction_accelerations
from rwp_twin.estimators.homd_kernels import signed_power
from rwp_twin.estimators.homd_pair import pendulum_homd_step, wheel_homd_step
from rwp_twin.estimators.layout import (
    P_A1,
    P_B1,
    P_BIAS_FROZEN,
    P_HOMD_BIAS_L,
    P_PENDULUM_ALPHA,
    P_PENDULUM_K2,
    S_BIAS,
    S_PENDULUM_1,
    S_PENDULUM_2,
    S_PREVIOUS_THETA,
    S_WHEEL_2,
    write_estimate,
)


@njit(cache=True)
def homd_bias_step(
    state: np.ndarray,
    p: np.ndarray,
    y_theta: float,
    y_wheel: float,
    current: float,
    h: float,
    out: np.ndarray,
) -> None:
    """One sample of kind ``homd-bias``."""
    bias = state[S_BIAS]
    theta_start = state[S_PREVIOUS_THETA] - bias
    theta_end = y_theta - bias
    pendulum_friction, wheel_friction = friction_accelerations(
        p, state[S_PENDULUM_2], state[S_WHEEL_2], h
    )
    drive = p[P_B1] * current + pendulum_friction
    a1 = p[P_A1]
    e = pendulum_homd_step(
        state, p, theta_end, drive + a1 * math.sin(theta_start), drive + a1 * math.sin(theta_end), h
    )
    if p[P_BIAS_FROZEN] == 0.0:
        beta = 2.0 * p[P_PENDULUM_ALPHA] - 1.0
        # L·sign(cos q): the constant L is unstable below the horizontal (module docstring).
        gain = p[P_HOMD_BIAS_L] if math.cos(theta_end) >= 0.0 else -p[P_HOMD_BIAS_L]
        state[S_BIAS] = bias - h * gain * p[P_PENDULUM_K2] * signed_power(e, beta)
    wheel_homd_step(state, p, y_wheel, theta_start, theta_end, current, h, wheel_friction)
    state[S_PREVIOUS_THETA] = y_theta
    write_estimate(out, state[S_PENDULUM_1], state[S_PENDULUM_2], state[S_WHEEL_2], state[S_BIAS])
