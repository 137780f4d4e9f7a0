"""The sizing question answered the way a user would write it: scipy ``solve_ivp`` plus bisection.

One diameter at a time, the mass-matrix form of eq. (1) solved with
``numpy.linalg.solve`` at every evaluation, RK45 with events for θ = 0 and
θ̇ = 0. It shares no code with the compiled method besides the parameter
classes, which makes it both the benchmark's baseline and the tests' reference.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.integrate import solve_ivp

from rwp_twin.model import generalized_forces, gravity_vector, linearize_voltage, mass_matrix
from rwp_twin.params import Params
from rwp_twin.sizing.nonlinear import DEFAULT_TOLERANCE, HORIZON_E_FOLDS, upper_bracket

REFERENCE_RTOL = 1e-8
"""Relative tolerance of the reference integration."""
REFERENCE_ATOL = 1e-10
"""Absolute tolerance of the reference integration [rad, rad/s]."""


def _voltage_mode_rhs(params: Params) -> Callable[[float, np.ndarray], np.ndarray]:
    """ẋ for x = (θ_r, θ, θ̇_r, θ̇) at U = −U_max from M·q̈ = T − G."""
    m = mass_matrix(params)
    k, r = params.motor.torque_constant, params.motor.resistance
    voltage = -params.motor.max_voltage

    def rhs(_t: float, x: np.ndarray) -> np.ndarray:
        torque = (k / r) * (voltage - k * x[2])
        forces = generalized_forces(params, x[2:], torque) - gravity_vector(params, x[:2])
        q_ddot = np.linalg.solve(m, forces)
        return np.array([x[2], x[3], q_ddot[0], q_ddot[1]])

    return rhs


def _theta_reaches_zero(_t: float, x: np.ndarray) -> float:
    return float(x[1])


def _theta_dot_reaches_zero(_t: float, x: np.ndarray) -> float:
    return float(x[3])


_theta_reaches_zero.terminal = True  # type: ignore[attr-defined]
_theta_reaches_zero.direction = 1.0  # type: ignore[attr-defined]
_theta_dot_reaches_zero.terminal = True  # type: ignore[attr-defined]
_theta_dot_reaches_zero.direction = -1.0  # type: ignore[attr-defined]


def reference_recovers(
    params: Params,
    theta0: float,
    horizon: float,
    rtol: float = REFERENCE_RTOL,
    atol: float = REFERENCE_ATOL,
) -> bool:
    """Whether θ reaches 0 from θ = −``theta0`` [rad] at rest under full voltage (same rule)."""
    rhs = _voltage_mode_rhs(params)
    x0 = np.array([0.0, -theta0, 0.0, 0.0])
    if rhs(0.0, x0)[3] <= 0.0:
        return False
    solution = solve_ivp(
        rhs,
        (0.0, horizon),
        x0,
        rtol=rtol,
        atol=atol,
        events=(_theta_reaches_zero, _theta_dot_reaches_zero),
    )
    return bool(solution.t_events[0].size > 0)


def reference_max_tilt(
    params: Params,
    diameter: float,
    tolerance: float = DEFAULT_TOLERANCE,
    rtol: float = REFERENCE_RTOL,
    atol: float = REFERENCE_ATOL,
) -> float:
    """Largest recoverable tilt [rad] of ``params`` with its disk at ``diameter`` [m]."""
    p = params.with_diameter(diameter)
    a, _ = linearize_voltage(p)
    horizon = HORIZON_E_FOLDS / float(np.max(np.linalg.eigvals(a).real))
    stall = p.motor.torque_constant / p.motor.resistance * p.motor.max_voltage
    hi = float(upper_bracket(p.ml * p.gravity, stall))
    if reference_recovers(p, hi, horizon, rtol, atol):
        return hi
    lo = 0.0
    while hi - lo > tolerance:
        mid = 0.5 * (lo + hi)
        if reference_recovers(p, mid, horizon, rtol, atol):
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)

