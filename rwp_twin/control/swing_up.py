"""Energy pumping for a torque-limited reaction wheel: the swing-up law (docs/design.md §8).

Per unit of J, the pendulum's energy with 0 on the orbit through upright is

    E = ½·θ̇² + a1·(cos θ − 1)   [rad²/s²]   (−2·a1 hanging at rest),

and along the current-input model θ̈ = a1·sin θ + b1·I (friction neglected)

    Ė = θ̇·θ̈ − a1·sin θ·θ̇ = b1·I·θ̇.

With I = G·(E − E*)·θ̇ (G > 0), d(E − E*)/dt = b1·G·θ̇²·(E − E*) and b1 < 0: the
distance to the target energy E* never grows and shrinks whenever the pendulum
moves, and clipping I to what the drive can give keeps its sign, so saturation
only slows the approach. At rest the law gives 0, so below ``start_speed`` it
pushes with the whole available current against the velocity's sign (the
pendulum leaves the bottom, and each swing is pumped from then on).

What the drive can give shrinks with the wheel: the terminal voltage is
R·I + k·θ̇_r (inductance neglected), so at wheel speed θ̇_r only currents in
[(−U_max − k·θ̇_r)/R, (U_max − k·θ̇_r)/R] ∩ [−I_max, I_max] are reachable
(:func:`current_window`); and a current that would spin the wheel further out is
scaled down linearly from ``wheel_soft`` to zero at ``wheel_limit`` so the
supervisor's wheel-speed cut-off is never reached by pumping. The derivation and
its limits are in docs/swing-up.md. Everything here is a compiled scalar function
the loop's step can call.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

LAW_GAIN, LAW_TARGET, LAW_START_SPEED, LAW_WHEEL_SOFT, LAW_WHEEL_LIMIT = range(5)
"""Slots of :meth:`SwingUpLaw.as_array`."""
LAW_SIZE = 5
REST_SPEED = 1e-4
"""|θ̇| [rad/s] at or below which the pendulum is at rest for the push from rest, which then
goes forward. Against the velocity's sign below it, the push's direction would be a few
rounding errors' sign (a float build and a double build pushed opposite ways from rest,
docs/firmware.md); a real rig's estimate at rest is noise far above it."""


@dataclass(frozen=True)
class SwingUpLaw:
    """Tunables of the energy-pumping law, in SI units."""

    gain: float = 0.05
    """G of I = G·(E − E*)·θ̇ [A·s³/rad³]."""
    target_factor: float = 1.0
    """E* = (factor − 1)·2·a1: 1 aims at the orbit through upright, above 1 overshoots it to
    make up for friction."""
    start_speed: float = 0.5
    """Below this |θ̇| [rad/s] (and short of E*) the law pushes with the whole window."""
    wheel_soft: float = 300.0
    """|θ̇_r| [rad/s] from which a current spinning the wheel further out is scaled down."""
    wheel_limit: float = 450.0
    """|θ̇_r| [rad/s] at which that current reaches zero (keep it below the supervisor's)."""

    def __post_init__(self) -> None:
        for name in ("gain", "target_factor", "start_speed", "wheel_soft", "wheel_limit"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise ValueError(f"swing-up {name} must be a finite number >= 0, got {value!r}")
        if not self.wheel_limit > self.wheel_soft:
            raise ValueError(
                f"swing-up wheel_limit ({self.wheel_limit:g} rad/s) must exceed wheel_soft "
                f"({self.wheel_soft:g} rad/s)"
            )

    def as_array(self, a1: float) -> np.ndarray:
        """The law's slots for :func:`swing_up_current`, with E* computed from a1 [1/s²]."""
        law = np.zeros(LAW_SIZE)
        law[LAW_GAIN] = self.gain
        law[LAW_TARGET] = (self.target_factor - 1.0) * 2.0 * a1
        law[LAW_START_SPEED] = self.start_speed
        law[LAW_WHEEL_SOFT] = self.wheel_soft
        law[LAW_WHEEL_LIMIT] = self.wheel_limit
        return law


@njit(cache=True)
def pendulum_energy(a1: float, theta: float, theta_dot: float) -> float:
    """E/J = ½·θ̇² + a1·(cos θ − 1) [rad²/s²]: 0 on the orbit through upright."""
    return 0.5 * theta_dot * theta_dot + a1 * (math.cos(theta) - 1.0)


@njit(cache=True)
def current_window(
    max_current: float,
    max_voltage: float,
    resistance: float,
    torque_constant: float,
    wheel_speed: float,
) -> tuple[float, float]:
    """(lowest, highest) current [A] the drive can reach at wheel speed θ̇_r [rad/s].

    Both ends are clipped to ±max_current; at the no-load speed U_max/k the window
    no longer contains currents that would spin the wheel further.
    """
    back_emf = torque_constant * wheel_speed
    high = min(max_current, (max_voltage - back_emf) / resistance)
    low = max(-max_current, (-max_voltage - back_emf) / resistance)
    return low, high


@njit(cache=True)
def swing_up_current(
    law: np.ndarray,
    a1: float,
    b2: float,
    theta: float,
    theta_dot: float,
    wheel_speed: float,
    low: float,
    high: float,
) -> float:
    """The pumping current [A] within [low, high] (from :func:`current_window`).

    ``law`` is :meth:`SwingUpLaw.as_array`; a1 [1/s²] and b2 [rad/(s²·A)] are the model's.
    Returns 0 on a non-finite state.
    """
    if not (math.isfinite(theta) and math.isfinite(theta_dot) and math.isfinite(wheel_speed)):
        return 0.0
    excess = pendulum_energy(a1, theta, theta_dot) - law[LAW_TARGET]
    return current_for_excess(law, excess, b2, theta_dot, wheel_speed, low, high)


@njit(cache=True)
def current_for_excess(
    law: np.ndarray,
    excess: float,
    b2: float,
    theta_dot: float,
    wheel_speed: float,
    low: float,
    high: float,
) -> float:
    """The law for a given energy excess E − E* [rad²/s²] (however the energy was judged).

    :func:`swing_up_current` judges it on the present state; a caller may hold a value
    judged where the model's error does not enter it (see rwp_twin.control.modes).
    """
    if abs(theta_dot) < law[LAW_START_SPEED] and excess < 0.0:
        # From rest the law gives nothing: push against the velocity (or forward at rest).
        current = -high if theta_dot >= -REST_SPEED else -low
    else:
        current = law[LAW_GAIN] * excess * theta_dot
    # Spinning the wheel further out is scaled down near its limit; braking it never is.
    if current * b2 * wheel_speed > 0.0:
        speed = abs(wheel_speed)
        soft, limit = law[LAW_WHEEL_SOFT], law[LAW_WHEEL_LIMIT]
        if speed >= limit:
            return 0.0
        if speed > soft:
            current *= (limit - speed) / (limit - soft)
    return min(max(current, low), high)
