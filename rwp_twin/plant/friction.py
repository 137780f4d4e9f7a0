"""The friction law of a joint (pivot or rotor bearing): one compiled function for every model.

A law is a block of :data:`LAW_SIZE` float64 in a parameter vector, indices ``LAW_*``
below, and its torque at joint speed ω [rad/s] is (docs/design.md §9)

    f(ω) = c_v·ω                                   viscous
         + c_c·tanh(ω/ω_s)                          Coulomb, smoothed over ω_s
         + (c_s − c_c)·exp(−(ω/ω_st)²)·tanh(ω/ω_s)  Stribeck: breakaway c_s at low speed
         + c_d·ω·|ω|                                drag, growing with ω²

It opposes the motion: the joint feels −f(ω). The law is linear in its four
coefficients, so the same block serves in any unit: torques [N·m] in the
simulated plant (c_v in N·m·s/rad, c_c and c_s in N·m, c_d in N·m·s²/rad²), or
the per-inertia units of identification's lumped model (each divided by the
joint's inertia, or expressed as an equivalent current). ω_s and ω_st are
speeds [rad/s] in any case. A term is off when its coefficient is 0 (the Stribeck
slot holds the excess c_s − c_c, 0 without a Stribeck term).

tanh(ω/ω_s) is a smooth stand-in for sign(ω): near ω = 0 it acts as a stiff viscous
friction of slope c_c/ω_s that holds a joint almost still, which fixed-step
integrators must resolve (:func:`slope_bound`).

Every model of the rig calls :func:`friction_torque`: the simulated plant's kernels
(hence the fused runner, the batch, the real-time plant and the CAN emulators), the
emulators' held-pendulum coast, and identification's simulator (hence the fit, the
cross-validation and the dashboard's model-fit monitor).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

LAW_VISCOUS, LAW_COULOMB, LAW_COULOMB_SPEED, LAW_STRIBECK, LAW_STRIBECK_SPEED, LAW_DRAG = range(6)
"""Offsets in a law block: c_v, c_c, ω_s [rad/s], c_s − c_c, ω_st [rad/s], c_d."""
LAW_SIZE = 6
"""Length of a law block."""

TERMS = ("viscous", "coulomb", "stribeck", "drag")
"""The terms a law may combine, in the order a law's name lists them."""

DRAG_SLOPE_SPEED = 1000.0
"""Speed [rad/s] (about 10 000 rpm) up to which :func:`slope_bound` bounds the drag term's
slope 2·c_d·|ω|: beyond any wheel speed the rig's supply allows (k = 0.0369 N·m/A at
24 V gives a no-load speed of 650 rad/s)."""

STRIBECK_SLOPE = math.sqrt(2.0 / math.e)
"""max |d/dω exp(−(ω/ω_st)²)|·ω_st = √(2/e) ≈ 0.858."""


@njit(cache=True)
def friction_torque(law: np.ndarray, start: int, speed: float) -> float:
    """f(ω) of the law block ``law[start:start + LAW_SIZE]`` at ``speed`` ω [rad/s].

    Units are the block's (see the module docstring); the joint feels −f(ω).
    """
    torque: float = law[start + LAW_VISCOUS] * speed
    coulomb = law[start + LAW_COULOMB]
    stribeck = law[start + LAW_STRIBECK]
    # tanh and exp are most of the cost of an evaluation: skip them for an absent term.
    if coulomb != 0.0 or stribeck != 0.0:
        smooth_sign = math.tanh(speed / law[start + LAW_COULOMB_SPEED])
        torque += coulomb * smooth_sign
        if stribeck != 0.0:
            ratio = speed / law[start + LAW_STRIBECK_SPEED]
            torque += stribeck * math.exp(-ratio * ratio) * smooth_sign
    drag = law[start + LAW_DRAG]
    if drag != 0.0:
        torque += drag * speed * abs(speed)
    return torque


def law_block(
    viscous: float = 0.0,
    coulomb: float = 0.0,
    coulomb_speed: float = 1.0,
    static: float | None = None,
    stribeck_speed: float = 1.0,
    drag: float = 0.0,
) -> np.ndarray:
    """A law block from its constants (units as the module docstring).

    ``static`` is the breakaway c_s of a Stribeck term (None: no Stribeck term);
    the block stores c_s − c_c. Raises ValueError naming a bad constant.
    """
    for name, value in (("viscous", viscous), ("coulomb", coulomb), ("drag", drag)):
        if not (math.isfinite(value) and value >= 0.0):
            raise ValueError(f"friction {name} must be finite and >= 0, got {value!r}")
    for name, value in (("coulomb_speed", coulomb_speed), ("stribeck_speed", stribeck_speed)):
        if not (math.isfinite(value) and value > 0.0):
            raise ValueError(f"friction {name} must be finite and > 0, got {value!r}")
    excess = 0.0
    if static is not None:
        if not (math.isfinite(static) and static >= 0.0):
            raise ValueError(f"friction static must be finite and >= 0, got {static!r}")
        excess = static - coulomb
    block = np.zeros(LAW_SIZE)
    block[LAW_VISCOUS], block[LAW_COULOMB], block[LAW_COULOMB_SPEED] = viscous, coulomb, \
        coulomb_speed
    block[LAW_STRIBECK], block[LAW_STRIBECK_SPEED], block[LAW_DRAG] = excess, stribeck_speed, drag
    return block


def slope_bound(law: np.ndarray, start: int = 0, speed: float = DRAG_SLOPE_SPEED) -> float:
    """An upper bound of |df/dω| for |ω| ≤ ``speed`` [rad/s] (block units per rad/s).

    What a fixed-step integrator must resolve: c_v + (c_c + |c_s − c_c|)/ω_s +
    |c_s − c_c|·√(2/e)/ω_st + 2·c_d·speed.
    """
    b = law[start:start + LAW_SIZE]
    excess = abs(float(b[LAW_STRIBECK]))
    slope = float(b[LAW_VISCOUS]) + 2.0 * float(b[LAW_DRAG]) * speed
    if b[LAW_COULOMB] != 0.0 or excess != 0.0:
        slope += (float(b[LAW_COULOMB]) + excess) / float(b[LAW_COULOMB_SPEED])
    if excess != 0.0:
        slope += excess * STRIBECK_SLOPE / float(b[LAW_STRIBECK_SPEED])
    return slope


def scaled(law: np.ndarray, factor: float) -> np.ndarray:
    """The same law in other units: every coefficient times ``factor``, speeds unchanged."""
    out = np.array(law, dtype=float)
    for i in (LAW_VISCOUS, LAW_COULOMB, LAW_STRIBECK, LAW_DRAG):
        out[i] *= factor
    return out


@njit(cache=True)
def spin_down(
    law: np.ndarray, start: int, inertia: float, speed: float, dt: float, max_step: float
) -> tuple[float, float]:
    """(speed [rad/s], angle turned [rad]) of a joint of ``inertia`` [kg·m²] coasting
    ``dt`` [s] on its friction law alone (torques [N·m]), from ``speed`` [rad/s].

    I·ω̇ = −f(ω), RK4 with steps of at most ``max_step`` [s] (as fine as
    :func:`slope_bound` asks, the caller's choice).
    """
    n = max(1, math.ceil(dt / max_step - 1e-9))
    h = dt / n
    w, angle = speed, 0.0
    for _ in range(n):
        k1 = -friction_torque(law, start, w) / inertia
        k2 = -friction_torque(law, start, w + 0.5 * h * k1) / inertia
        k3 = -friction_torque(law, start, w + 0.5 * h * k2) / inertia
        k4 = -friction_torque(law, start, w + h * k3) / inertia
        angle += h * (w + h / 6.0 * (k1 + k2 + k3))
        w += h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return w, angle
