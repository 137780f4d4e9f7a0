"""Compiled kernels of the simulated plant: the nonlinear model between two samples.

Plant state (float64 array of :data:`PLANT_STATE_SIZE`)::

    x = (θ_r, θ, θ̇_r, θ̇, I)    [rad, rad, rad/s, rad/s, A]

θ_r is the rotor angle relative to the pendulum, θ the pendulum angle from
upright, I the motor current the current loop actually delivers.

Between two samples the current command is held (zero-order hold), clamped to
±max_current, and the current loop follows it with a first-order lag of time
constant τ_I: I(s) = I_c + (I_0 − I_c)·exp(−s/τ_I). That solution is evaluated
exactly at every Runge–Kutta stage, so a fast current loop never makes the
integration stiff. The mechanics, eq. (1) of the note through
:func:`rwp_twin.model.accelerations`, are integrated with fixed-step RK4.

Friction (pivot and rotor bearing) is each joint's law of
:mod:`rwp_twin.plant.friction`, in torques [N·m]: viscous, Coulomb smoothed as
c_c·tanh(ω/ω_s), Stribeck and ω·|ω| drag. The smooth Coulomb sign's slope c_c/ω_s
near ω = 0 acts as a very stiff viscous friction that holds the joint almost
still ("stick") instead of chattering. The sub-step is shortened until RK4
resolves the laws' steepest slope accurately (see :func:`substep_limit` and
:data:`FRICTION_STEP_FACTOR`). The viscous coefficients are the laws' own: the
C_p and C_r slots of the constants are 0, so no friction is applied twice.

Parameter vector (float64 array of :data:`PLANT_PARAM_SIZE`), indices below.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from rwp_twin.model import PlantConstants, accelerations
from rwp_twin.plant.friction import LAW_SIZE, friction_torque, slope_bound

PLANT_STATE_SIZE = 5
"""Length of the plant state x = (θ_r, θ, θ̇_r, θ̇, I)."""
X_WHEEL_ANGLE, X_THETA, X_WHEEL_SPEED, X_THETA_DOT, X_CURRENT = range(5)
"""Indices of the plant state: θ_r [rad], θ [rad], θ̇_r [rad/s], θ̇ [rad/s], I [A]."""

P_J, P_JR, P_MLG, P_CP, P_CR, P_K, P_R, P_L = range(8)
"""Indices of the :class:`~rwp_twin.model.PlantConstants` fields, in their order."""
P_MAX_CURRENT = 8
"""Current limit of the driver [A]."""
P_CURRENT_LAG = 9
"""Time constant τ_I of the current loop [s]; 0 = ideal."""
P_FRICTION_PENDULUM = 10
"""Start of the pivot's friction law block (LAW_SIZE slots, torques [N·m])."""
P_FRICTION_WHEEL = P_FRICTION_PENDULUM + LAW_SIZE
"""Start of the rotor bearing's friction law block (LAW_SIZE slots, torques [N·m])."""
P_SUBSTEP = P_FRICTION_WHEEL + LAW_SIZE
"""Largest RK4 sub-step [s]."""
PLANT_PARAM_SIZE = P_SUBSTEP + 1

FRICTION_STEP_FACTOR = 0.25
"""h·(friction slope) is kept below this. RK4 is stable up to ≈ 2.79, but crossing
the narrow tanh zone accurately needs a finer step: at 0.25 a Coulomb closed loop
stays within 1e-8 rad of solve_ivp (tests/test_plant.py), at 0.5 only 3e-7."""


def substep_limit(constants: PlantConstants, max_substep: float, p: np.ndarray) -> float:
    """Largest RK4 sub-step [s] that is ≤ ``max_substep`` and fine enough for the friction laws.

    The laws' steepest slopes (:func:`rwp_twin.plant.friction.slope_bound`, torque per
    speed) act on θ̇ through 1/J and on the relative wheel speed through
    (J + J_r)/(J·J_r) (the inverse mass matrix). ``p`` is the parameter vector with
    both law blocks filled.
    """
    rate_pendulum = slope_bound(p, P_FRICTION_PENDULUM) / constants.J
    wheel_mobility = (constants.J + constants.Jr) / (constants.J * constants.Jr)
    rate_wheel = slope_bound(p, P_FRICTION_WHEEL) * wheel_mobility
    rate = max(rate_pendulum, rate_wheel)
    if rate <= 0.0:
        return max_substep
    return min(max_substep, FRICTION_STEP_FACTOR / rate)


@njit(cache=True)
def constants_of(p: np.ndarray) -> PlantConstants:
    """The :class:`PlantConstants` stored at the head of the parameter vector ``p``."""
    return PlantConstants(p[P_J], p[P_JR], p[P_MLG], p[P_CP], p[P_CR], p[P_K], p[P_R], p[P_L])


@njit(cache=True)
def mechanics_derivative(
    c: PlantConstants,
    p: np.ndarray,
    theta: float,
    theta_dot: float,
    wheel_speed: float,
    current: float,
) -> tuple[float, float]:
    """(θ̈_r, θ̈) [rad/s²] with motor current [A] and both joints' friction laws."""
    wheel_friction = friction_torque(p, P_FRICTION_WHEEL, wheel_speed)
    pivot = -friction_torque(p, P_FRICTION_PENDULUM, theta_dot) / c.J
    # Bearing friction acts between rotor and pendulum exactly like the motor torque.
    wheel_ddot, theta_ddot = accelerations(
        c, theta, theta_dot, wheel_speed, c.k * current - wheel_friction
    )
    # A pivot torque τ_p enters as M⁻¹·(0, τ_p) = (−τ_p/J, τ_p/J).
    return wheel_ddot - pivot, theta_ddot + pivot


@njit(cache=True)
def current_at(p: np.ndarray, start: float, target: float, elapsed: float) -> float:
    """Current [A] ``elapsed`` seconds after the command stepped to ``target`` from ``start``."""
    lag = p[P_CURRENT_LAG]
    if lag <= 0.0:
        return target
    return target + (start - target) * math.exp(-elapsed / lag)


@njit(cache=True)
def mean_current(p: np.ndarray, start: float, target: float, dt: float) -> float:
    """Mean current [A] over a sample of ``dt`` seconds (the integral of :func:`current_at`)."""
    lag: float = p[P_CURRENT_LAG]
    if lag <= 0.0:
        return target
    return target + (start - target) * lag / dt * -math.expm1(-dt / lag)


@njit(cache=True)
def _rk4_substep(
    c: PlantConstants,
    p: np.ndarray,
    x: np.ndarray,
    h: float,
    start: float,
    target: float,
    t0: float,
) -> None:
    """One RK4 step of length ``h`` of the mechanics in place, the sub-step starting at t0."""
    th, thd, wd = x[1], x[3], x[2]
    i0 = current_at(p, start, target, t0)
    im = current_at(p, start, target, t0 + 0.5 * h)
    i1 = current_at(p, start, target, t0 + h)
    a1w, a1t = mechanics_derivative(c, p, th, thd, wd, i0)
    a2w, a2t = mechanics_derivative(
        c, p, th + 0.5 * h * thd, thd + 0.5 * h * a1t, wd + 0.5 * h * a1w, im
    )
    v2t, v2w = thd + 0.5 * h * a1t, wd + 0.5 * h * a1w
    a3w, a3t = mechanics_derivative(
        c, p, th + 0.5 * h * v2t, thd + 0.5 * h * a2t, wd + 0.5 * h * a2w, im
    )
    v3t, v3w = thd + 0.5 * h * a2t, wd + 0.5 * h * a2w
    a4w, a4t = mechanics_derivative(c, p, th + h * v3t, thd + h * a3t, wd + h * a3w, i1)
    v4t, v4w = thd + h * a3t, wd + h * a3w
    x[0] += h / 6.0 * (wd + 2.0 * v2w + 2.0 * v3w + v4w)
    x[1] += h / 6.0 * (thd + 2.0 * v2t + 2.0 * v3t + v4t)
    x[2] += h / 6.0 * (a1w + 2.0 * a2w + 2.0 * a3w + a4w)
    x[3] += h / 6.0 * (a1t + 2.0 * a2t + 2.0 * a3t + a4t)


@njit(cache=True)
def clamp_command(p: np.ndarray, command: float) -> float:
    """The current command [A] limited to ±max_current."""
    limit: float = p[P_MAX_CURRENT]
    return min(max(command, -limit), limit)


@njit(cache=True)
def plant_advance(p: np.ndarray, x: np.ndarray, command: float, dt: float) -> float:
    """Advance ``x`` in place by ``dt`` [s] under the held current ``command`` [A].

    Returns the mean current actually applied over the interval [A] (what an
    estimator's model part should be fed at the next sample).
    """
    c = constants_of(p)
    target = clamp_command(p, command)
    start = x[4]
    n = max(1, math.ceil(dt / p[P_SUBSTEP] - 1e-9))
    h = dt / n
    for i in range(n):
        _rk4_substep(c, p, x, h, start, target, i * h)
    x[4] = current_at(p, start, target, dt)
    return mean_current(p, start, target, dt)


@njit(cache=True)
def plant_kick(p: np.ndarray, x: np.ndarray, impulse: float) -> None:
    """Apply an angular impulse [N·m·s] to the pendulum: M·Δq̇ = (0, impulse).

    The rotor's absolute speed θ̇_r + θ̇ is unchanged, so θ̇_r moves opposite to θ̇.
    """
    change = impulse / p[P_J]
    x[3] += change
    x[2] -= change
