"""Equations of motion of the reaction-wheel pendulum (seed §1–2, docs/design.md §2).

Coordinates q = (θ_r, θ): θ_r is the rotor angle relative to the pendulum, θ the
pendulum angle from upright. The full nonlinear state is

    x = (θ_r, θ, θ̇_r, θ̇)          current or voltage input,
    x = (θ_r, θ, θ̇_r, θ̇, I)       voltage input with the winding inductance kept.

The linear-design state is X = (θ, θ̇, θ̇_r). Eq. (1) of the note,

    M q̈ + G(q) = T(q̇, τ),  M = [[J_r, J_r], [J_r, J_r + J]],
    G = (0, −ml·g·sin θ),     T = (−C_r θ̇_r + τ, −C_p θ̇),

is solved for q̈ with the analytic inverse of M (det M = J_r·J).

The scalar kernels are compiled with numba so that the sizing sweep, the
simulated plant and the closed loop share one implementation of the physics.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from rwp_twin.params import Params


class PlantConstants(NamedTuple):
    """The constants the equations of motion need, flat for compiled kernels (SI units)."""

    J: float
    """J = J_p + m_p l_p² + m_r l_r² [kg·m²]."""
    Jr: float
    """J_r, rotor inertia [kg·m²]."""
    mlg: float
    """ml·g [N·m]."""
    Cp: float
    """Pivot viscous friction [N·m·s/rad]."""
    Cr: float
    """Rotor viscous friction [N·m·s/rad]."""
    k: float
    """Torque constant [N·m/A]."""
    R: float
    """Winding resistance [Ω]."""
    L: float
    """Winding inductance [H]."""


def plant_constants(params: Params) -> PlantConstants:
    """Flatten ``params`` into :class:`PlantConstants`."""
    return PlantConstants(
        J=params.J,
        Jr=params.rotor_inertia,
        mlg=params.ml * params.gravity,
        Cp=params.pendulum.friction,
        Cr=params.flywheel.friction,
        k=params.motor.torque_constant,
        R=params.motor.resistance,
        L=params.motor.inductance,
    )


@njit(cache=True)
def accelerations(
    c: PlantConstants, theta: float, theta_dot: float, wheel_speed: float, torque: float
) -> tuple[float, float]:
    """(θ̈_r, θ̈) [rad/s²] for motor torque ``torque`` [N·m]; ``wheel_speed`` is θ̇_r [rad/s]."""
    rotor = torque - c.Cr * wheel_speed
    pendulum = c.mlg * math.sin(theta) - c.Cp * theta_dot
    theta_ddot = (pendulum - rotor) / c.J
    wheel_ddot = rotor / c.Jr - theta_ddot
    return wheel_ddot, theta_ddot


@njit(cache=True)
def voltage_mode_torque(c: PlantConstants, voltage: float, wheel_speed: float) -> float:
    """Motor torque [N·m] at terminal voltage [V], inductance neglected: (k/R)·U − (k²/R)·θ̇_r."""
    return (c.k / c.R) * (voltage - c.k * wheel_speed)


def mass_matrix(params: Params) -> np.ndarray:
    """M of eq. (1) [kg·m²]."""
    jr, j = params.rotor_inertia, params.J
    return np.array([[jr, jr], [jr, jr + j]])


def gravity_vector(params: Params, q: np.ndarray) -> np.ndarray:
    """G(q) of eq. (1) [N·m]."""
    return np.array([0.0, -params.ml * params.gravity * math.sin(q[1])])


def generalized_forces(params: Params, q_dot: np.ndarray, torque: float) -> np.ndarray:
    """T(q̇, τ) of eq. (1) [N·m]."""
    return np.array(
        [
            -params.flywheel.friction * q_dot[0] + torque,
            -params.pendulum.friction * q_dot[1],
        ]
    )


def derivative_current(params: Params, x: np.ndarray, current: float) -> np.ndarray:
    """ẋ for x = (θ_r, θ, θ̇_r, θ̇) with motor current ``current`` [A] (ideal current loop)."""
    c = plant_constants(params)
    wheel_ddot, theta_ddot = accelerations(c, x[1], x[3], x[2], c.k * current)
    return np.array([x[2], x[3], wheel_ddot, theta_ddot])


def derivative_voltage(params: Params, x: np.ndarray, voltage: float) -> np.ndarray:
    """ẋ for x = (θ_r, θ, θ̇_r, θ̇) with terminal voltage [V], inductance neglected."""
    c = plant_constants(params)
    torque = voltage_mode_torque(c, voltage, x[2])
    wheel_ddot, theta_ddot = accelerations(c, x[1], x[3], x[2], torque)
    return np.array([x[2], x[3], wheel_ddot, theta_ddot])


def derivative_voltage_inductance(params: Params, x: np.ndarray, voltage: float) -> np.ndarray:
    """ẋ for x = (θ_r, θ, θ̇_r, θ̇, I) with terminal voltage [V]: L·İ = U − R·I − k·θ̇_r.

    Needs a positive inductance in ``params``.
    """
    if params.motor.inductance <= 0:
        raise ValueError("the electrical state needs motor.inductance > 0")
    c = plant_constants(params)
    wheel_ddot, theta_ddot = accelerations(c, x[1], x[3], x[2], c.k * x[4])
    current_dot = (voltage - c.R * x[4] - c.k * x[2]) / c.L
    return np.array([x[2], x[3], wheel_ddot, theta_ddot, current_dot])


def energy(params: Params, x: np.ndarray) -> float:
    """Total mechanical energy [J] of x = (θ_r, θ, θ̇_r, θ̇, ...); potential zero at the pivot."""
    jr, j = params.rotor_inertia, params.J
    kinetic = 0.5 * j * x[3] ** 2 + 0.5 * jr * (x[2] + x[3]) ** 2
    return float(kinetic + params.ml * params.gravity * math.cos(x[1]))


def linearize_current(params: Params) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of Ẋ = A·X + B·I about upright, X = (θ, θ̇, θ̇_r), input current [A].

    Friction is kept; with C_p = C_r = 0 this is the note's §3.2 model.
    """
    return _linearize(params, params.flywheel.friction, params.motor.torque_constant)


def linearize_voltage(params: Params) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of Ẋ = A·X + B·U about upright, input terminal voltage [V], inductance neglected.

    The back-EMF acts as extra rotor damping k²/R; with no friction this is the
    note's §2.2 model.
    """
    k, r = params.motor.torque_constant, params.motor.resistance
    return _linearize(params, params.flywheel.friction + k * k / r, k / r)


def _linearize(
    params: Params, rotor_damping: float, torque_gain: float
) -> tuple[np.ndarray, np.ndarray]:
    j, jr, a1, cp = params.J, params.rotor_inertia, params.a1, params.pendulum.friction
    ratio = (j + jr) / (j * jr)
    a = np.array(
        [
            [0.0, 1.0, 0.0],
            [a1, -cp / j, rotor_damping / j],
            [-a1, cp / j, -ratio * rotor_damping],
        ]
    )
    b = np.array([0.0, -torque_gain / j, ratio * torque_gain])
    return a, b


def voltage_characteristic_polynomial(params: Params) -> np.ndarray:
    """Coefficients (highest power first) of det(λE − A) for the voltage-mode A.

    With C_e = C_r + k²/R:
    λ³ + (C_p/J + (J+J_r)·C_e/(J·J_r))·λ² + (C_p·C_e/(J·J_r) − a1)·λ − a1·C_e/J_r.
    Without friction it is −χ(λ) of the note's §2.2.
    """
    j, jr, a1, cp = params.J, params.rotor_inertia, params.a1, params.pendulum.friction
    k, r = params.motor.torque_constant, params.motor.resistance
    ce = params.flywheel.friction + k * k / r
    return np.array(
        [1.0, cp / j + (j + jr) * ce / (j * jr), cp * ce / (j * jr) - a1, -a1 * ce / jr]
    )
