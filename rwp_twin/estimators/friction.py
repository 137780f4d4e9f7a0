"""Friction in the estimators' known model part: the plant's compiled law, in accelerations.

The plant (``rwp_twin.plant.kernels``) feels the pivot's law f_p(θ̇) and the rotor
bearing's f_r(θ̇_r) through the inverse mass matrix of eq. (1):

    θ̈   ⊃ (f_r(θ̇_r) − f_p(θ̇)) / J,
    θ̈_r ⊃ −f_r(θ̇_r) / J_r − (f_r(θ̇_r) − f_p(θ̇)) / J,

(θ̇_r relative to the pendulum: the bearing's torque acts between rotor and pendulum as
the motor's does, with the opposite sign). Every estimator adds these terms to its
model parts f_p = b1·I + a1·sin θ and f_r = b2·I − a1·sin θ, with the torques from
:func:`rwp_twin.plant.friction.friction_torque` on the same law blocks the plant uses
(:func:`rwp_twin.plant.simulated.friction_laws` of the same parameter file), so the
simulated plant and the model the estimator knows cannot disagree about friction.

The speeds are the estimator's own at the start of the sample (its velocity estimates
before the step), held over the sample: the known model part is a function of the
state estimate, as a1·sin θ is of the angle. A law block of zeros (no friction in the
file, as in both shipped presets) leaves the flag P_FRICTION at 0 and the kernels skip
the terms: such an estimator computes exactly what it did before friction entered.

Within a sample the law may not more than stop the joint: a smoothed Coulomb term
c_c·tanh(ω/ω_s) with the plant's ω_s = 1e-3 rad/s has a slope c_c/ω_s that an explicit
sample of 1 ms cannot resolve (h·slope·(1/J_r + 1/J) ≈ 2.5 for the identified bearing's
0.00295 N·m), so an estimate near ω = 0 would flip sign every sample. The change the
friction makes to a speed estimate over one sample is therefore bounded by that speed
itself (:func:`friction_accelerations`' ``h``): the discrete form of "friction stops a
joint, it never reverses it"; away from zero speed the bound is inactive and the term is
the law's.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from rwp_twin.estimators.layout import (
    P_FRICTION,
    P_FRICTION_PENDULUM,
    P_FRICTION_WHEEL,
    P_INV_J,
    P_INV_JR,
)
from rwp_twin.plant.friction import (
    LAW_COULOMB,
    LAW_DRAG,
    LAW_SIZE,
    LAW_STRIBECK,
    LAW_VISCOUS,
    friction_torque,
)


def fill_friction(p: np.ndarray, pivot: np.ndarray, bearing: np.ndarray, inertia: float,
                  rotor_inertia: float) -> None:
    """Write both law blocks [N·m] and 1/J, 1/J_r [1/(kg·m²)] into the parameter vector ``p``;
    set P_FRICTION only when a law has a nonzero coefficient."""
    p[P_FRICTION_PENDULUM:P_FRICTION_PENDULUM + LAW_SIZE] = pivot
    p[P_FRICTION_WHEEL:P_FRICTION_WHEEL + LAW_SIZE] = bearing
    p[P_INV_J] = 1.0 / inertia
    p[P_INV_JR] = 1.0 / rotor_inertia
    # ω_s and ω_st are speeds, not coefficients: a law is absent when its coefficients are 0.
    coefficients = [law[i] for law in (pivot, bearing)
                    for i in (LAW_VISCOUS, LAW_COULOMB, LAW_STRIBECK, LAW_DRAG)]
    p[P_FRICTION] = 1.0 if any(c != 0.0 for c in coefficients) else 0.0


@njit(cache=True)
def friction_torques(p: np.ndarray, theta_dot: float, wheel_speed: float) -> tuple[float, float]:
    """(f_p(θ̇), f_r(θ̇_r)) [N·m] of the model's laws at θ̇ and θ̇_r [rad/s]; (0, 0) without."""
    if p[P_FRICTION] == 0.0:
        return 0.0, 0.0
    return (friction_torque(p, P_FRICTION_PENDULUM, theta_dot),
            friction_torque(p, P_FRICTION_WHEEL, wheel_speed))


@njit(cache=True)
def friction_accelerations(
    p: np.ndarray, theta_dot: float, wheel_speed: float, h: float
) -> tuple[float, float]:
    """What friction adds to the model parts (θ̈, θ̈_r) [rad/s²] at θ̇, θ̇_r [rad/s].

    ``h`` [s] is the sample the terms are held over: each is bounded so that alone it
    changes its speed by at most that speed (module docstring); ``h`` = 0 gives the law's
    terms unbounded.
    """
    if p[P_FRICTION] == 0.0:
        return 0.0, 0.0
    pivot = friction_torque(p, P_FRICTION_PENDULUM, theta_dot)
    bearing = friction_torque(p, P_FRICTION_WHEEL, wheel_speed)
    inv_j, inv_jr = p[P_INV_J], p[P_INV_JR]
    if h > 0.0:
        # The joint's own deceleration is the diagonal term: pivot/J on θ̇, bearing·(1/J_r +
        # 1/J) on θ̇_r; each may at most stop its joint within the sample.
        pivot = _at_most_stops(pivot, theta_dot, h * inv_j)
        bearing = _at_most_stops(bearing, wheel_speed, h * (inv_jr + inv_j))
    pendulum = (bearing - pivot) * inv_j
    return pendulum, -bearing * inv_jr - pendulum


@njit(cache=True)
def _at_most_stops(torque: float, speed: float, mobility: float) -> float:
    """``torque`` [N·m] limited so that ``mobility``·torque [rad/s] (its speed change over a
    sample) is not larger than |speed| [rad/s]."""
    limit = abs(speed) / mobility
    if torque > limit:
        return limit
    if torque < -limit:
        return -limit
    return torque
