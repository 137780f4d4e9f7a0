"""The lumped current-input model that identification fits, and its compiled simulator.

Lumped constants (SI): a1 [1/s²], b1 and b2 [rad/(s²·A)], friction per unit
of the joint's mobility, viscous [1/s], Coulomb [rad/s²] and drag [1/rad]. Each
joint's friction is the law of :mod:`rwp_twin.plant.friction` (the very compiled
function the simulated plant runs), f(ω) = c·ω + F·σ(ω/v) + d·ω·|ω|, in these
units. With the bearing's friction expressed as an equivalent current
f_r = f_w(θ̇_r)/b2 (the torque it takes away from the motor, divided by k), the
seed's eq. (1) with friction at both joints reads, free to swing,

    θ̈   =  a1·sin θ + b1·(I − f_r) − f_p(θ̇)
    θ̈_r = −a1·sin θ + b2·(I − f_r) + f_p(θ̇)

and, the pendulum clamped (θ̇ = 0), θ̈_r = (b1 + b2)·(I − f_r), since
b1 + b2 = k/J_r. σ = tanh smooths the sign. This is exactly the simulated
plant's physics (rwp_twin.plant.kernels) rewritten in lumped constants:
c_p = C_p/J, F_p = τ_p/J, d_p = D_p/J, c_w = C_r·b2/k, F_w = τ_r·b2/k, d_w = D_r·b2/k.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from rwp_twin import checks
from rwp_twin.plant.friction import (
    LAW_COULOMB,
    LAW_COULOMB_SPEED,
    LAW_DRAG,
    LAW_SIZE,
    LAW_VISCOUS,
    friction_torque,
    slope_bound,
)

LUMPED_NAMES = (
    "a1",
    "b1",
    "b2",
    "pendulum_viscous",
    "pendulum_coulomb",
    "wheel_viscous",
    "wheel_coulomb",
    "pendulum_drag",
    "wheel_drag",
)
"""The fitted constants, in the order of the parameter vector (the drag terms last: they came
later, and a vector of the first seven still reads)."""
LUMPED_UNITS = {
    "a1": "1/s^2",
    "b1": "rad/(s^2*A)",
    "b2": "rad/(s^2*A)",
    "pendulum_viscous": "1/s",
    "pendulum_coulomb": "rad/s^2",
    "wheel_viscous": "1/s",
    "wheel_coulomb": "rad/s^2",
    "pendulum_drag": "1/rad",
    "wheel_drag": "1/rad",
}

PHYSICAL = {
    "a1": (0.0, 1e4),
    "b1": (-1e4, -1e-6),
    "b2": (1e-6, 1e5),
    "pendulum_viscous": (0.0, 100.0),
    "pendulum_coulomb": (0.0, 1e3),
    "wheel_viscous": (0.0, 100.0),
    "wheel_coulomb": (0.0, 1e4),
    "pendulum_drag": (0.0, 10.0),
    "wheel_drag": (0.0, 0.1),
}
"""Range of each lumped constant that a rig can have (units as LUMPED_UNITS); the fit's
bounds and what ``--fix`` accepts. The authors' rig: a1 = 49, b1 = −1.5, b2 = 31,
viscous 0.04 and 0.02, Coulomb 0 and 2.2. a1 = g/l of a point pendulum is 1e4 at l = 1 mm;
|b1| = k/J and b2 reach 1e4–1e5 only for a pendulum of a few grams; a viscous rate of
100/s stops a joint in 10 ms; Coulomb decelerations of 1e3 (pivot, 20× the rig's gravity
term) and 1e4 rad/s² (bearing) hold any rig still. They also bound a simulation's cost:
the friction slopes set the RK4 sub-steps (:func:`stable_step`), ≤ 200 per 1 ms sample.
The drag terms d·ω·|ω|: 10/rad at the pivot is 10× gravity at 7 rad/s; 0.1/rad at the
bearing takes 3600 rad/s² at 190 rad/s, 100× what the rig's 5 A gives (b2·5 ≈ 150)."""


def check_fixed(fixed: dict[str, float], where: str = "--fix") -> dict[str, float]:
    """``fixed`` with every value inside its :data:`PHYSICAL` range, else a UserError
    (``where`` names the option or field for the user)."""
    for name, value in fixed.items():
        low, high = PHYSICAL[name]
        checks.in_range(f"{where} {name}", value, low, high, LUMPED_UNITS[name])
    return fixed


PENDULUM_COULOMB_SPEED = 0.01
"""v_p: velocity scale of the pivot's tanh friction law [rad/s]; the pendulum encoder
resolves 6.3e-4 rad, so below 0.01 rad/s the sign of θ̇ is not measurable anyway."""
WHEEL_COULOMB_SPEED = 0.1
"""v_w: velocity scale of the bearing's tanh law [rad/s]; the 48-count wheel encoder
cannot tell speeds this small from rest over a 10 s log."""
STIFFNESS_STEP_FACTOR = 0.5
"""h·(largest friction slope) is kept below this, well inside RK4's stability (≈ 2.8)."""

FREE, CLAMPED = 0, 1
"""Log kinds as the compiled simulator knows them."""


@dataclass(frozen=True)
class Lumped:
    """The lumped constants of the current-input model (SI units, see the module docstring)."""

    a1: float
    b1: float
    b2: float
    pendulum_viscous: float = 0.0
    pendulum_coulomb: float = 0.0
    wheel_viscous: float = 0.0
    wheel_coulomb: float = 0.0
    pendulum_drag: float = 0.0
    wheel_drag: float = 0.0

    def vector(self) -> np.ndarray:
        """The constants in :data:`LUMPED_NAMES` order."""
        return np.array([getattr(self, n) for n in LUMPED_NAMES], dtype=float)

    @classmethod
    def from_vector(cls, v: np.ndarray) -> Lumped:
        """Inverse of :meth:`vector`."""
        return cls(*(float(x) for x in v))

    def as_dict(self) -> dict[str, float]:
        """Name → value."""
        return {n: getattr(self, n) for n in LUMPED_NAMES}


MAX_SUBSTEPS = 1000
"""Most RK4 sub-steps one sample interval takes: a bound on the cost of one simulation
(with the fit's friction bounds and the logs cut at gaps, no real interval needs it; an
interval that would is integrated with this many and may diverge, which the fit reads as a
miss, rather than run for hours)."""


PENDULUM_SPEED_BOUND = 50.0
"""|θ̇| [rad/s] up to which :func:`stable_step` bounds the pivot's drag slope 2·d_p·|θ̇| (the
shared chirps swing at most ~15 rad/s)."""
WHEEL_SPEED_BOUND = 1000.0
"""|θ̇_r| [rad/s] up to which :func:`stable_step` bounds the bearing's drag slope."""
P_LAWS = len(LUMPED_NAMES)
"""Where :func:`simulate`'s two law blocks start in its work vector (pivot, then bearing)."""


def laws(p: np.ndarray) -> np.ndarray:
    """(pivot, bearing) friction law blocks of the constants ``p``, concatenated (lumped
    units: the pivot's in rad/s², the bearing's in rad/s² of b2·current)."""
    out = np.zeros(2 * LAW_SIZE)
    for start, (viscous, coulomb, drag, speed) in (
        (0, (p[3], p[4], p[7], PENDULUM_COULOMB_SPEED)),
        (LAW_SIZE, (p[5], p[6], p[8], WHEEL_COULOMB_SPEED)),
    ):
        out[start + LAW_VISCOUS], out[start + LAW_COULOMB] = viscous, coulomb
        out[start + LAW_COULOMB_SPEED], out[start + LAW_DRAG] = speed, drag
    return out


def full_vector(p: np.ndarray) -> np.ndarray:
    """``p`` with every constant of :data:`LUMPED_NAMES` (the drag terms 0 if absent)."""
    out = np.zeros(len(LUMPED_NAMES))
    out[: len(p)] = p
    return out


def stable_step(p: np.ndarray) -> float:
    """Longest RK4 sub-step [s] the friction slopes of ``p`` allow (STIFFNESS_STEP_FACTOR
    over the largest slope of the friction laws, drag bounded at the speed bounds)."""
    blocks = laws(full_vector(np.abs(p)))
    slope_p = slope_bound(blocks, 0, PENDULUM_SPEED_BOUND)
    # The bearing's friction reaches the wheel through (b1 + b2)/b2 ≤ 1 when clamped, 1 free.
    slope_w = slope_bound(blocks, LAW_SIZE, WHEEL_SPEED_BOUND)
    slope = max(slope_p, slope_w, 1e-12)
    return STIFFNESS_STEP_FACTOR / slope


def substeps_for(p: np.ndarray, dt_max: float) -> int:
    """RK4 sub-steps for one sample interval of ``dt_max`` [s] with the friction slopes of
    ``p``, at most :data:`MAX_SUBSTEPS`."""
    ratio = dt_max / stable_step(p)
    return int(max(1, min(MAX_SUBSTEPS, math.ceil(ratio)))) if math.isfinite(ratio) \
        else MAX_SUBSTEPS


@njit(cache=True)
def _accel(p: np.ndarray, kind: int, theta: float, theta_dot: float, wheel_speed: float,
           current: float) -> tuple[float, float]:
    """(θ̈, θ̈_r) [rad/s²] of the lumped model at current ``current`` [A]; ``p`` is
    :func:`simulate`'s work vector (the constants, then the law blocks at P_LAWS)."""
    a1, b1, b2 = p[0], p[1], p[2]
    bearing = friction_torque(p, P_LAWS + LAW_SIZE, wheel_speed) / b2
    effective = current - bearing
    if kind == CLAMPED:
        return 0.0, (b1 + b2) * effective
    pivot = friction_torque(p, P_LAWS, theta_dot)
    gravity = a1 * math.sin(theta)
    return gravity + b1 * effective - pivot, -gravity + b2 * effective + pivot


def work_vector(p: np.ndarray) -> np.ndarray:
    """What the compiled simulator reads: the constants ``p`` (:data:`LUMPED_NAMES`), then
    their friction law blocks (:func:`laws`)."""
    full = full_vector(p)
    return np.concatenate([full, laws(full)])


def simulate(p: np.ndarray, kind: int, t: np.ndarray, current: np.ndarray, x0: np.ndarray,
             substeps: int, max_step: float = math.inf) -> np.ndarray:
    """Open-loop response on the log's own time stamps; rows (θ, θ̇, θ_r, θ̇_r).

    ``p`` holds the constants (:data:`LUMPED_NAMES`); see :func:`simulate_work`.
    """
    return simulate_work(work_vector(p), kind, t, current, x0, substeps, max_step)


@njit(cache=True)
def simulate_work(p: np.ndarray, kind: int, t: np.ndarray, current: np.ndarray, x0: np.ndarray,
             substeps: int, max_step: float = math.inf) -> np.ndarray:
    """Open-loop response on the log's own time stamps; rows (θ, θ̇, θ_r, θ̇_r).

    The current is linear between its samples (the drive reports it at the
    sample times). Each interval takes at least ``substeps`` RK4 steps, and as many
    more as keep each step within ``max_step`` [s] (:func:`stable_step`), sized to
    that interval alone: one long interval no longer multiplies the cost of all the
    others. At most :data:`MAX_SUBSTEPS` per interval. A state that leaves the finite
    numbers stays NaN (the optimiser reads that as a miss).
    """
    n = t.shape[0]
    out = np.empty((n, 4))
    th, thd, wh, whd = x0[0], x0[1], x0[2], x0[3]
    out[0, 0], out[0, 1], out[0, 2], out[0, 3] = th, thd, wh, whd
    for i in range(n - 1):
        dt = t[i + 1] - t[i]
        need = float(substeps)
        if dt / max_step > need:  # a float: an enormous ratio cannot overflow an int
            need = dt / max_step
        interval_steps = MAX_SUBSTEPS if need >= MAX_SUBSTEPS else max(1, math.ceil(need))
        h = dt / interval_steps
        substeps_here = interval_steps
        i0, i1 = current[i], current[i + 1]
        for s in range(substeps_here):
            f0 = s / substeps_here
            fm = (s + 0.5) / substeps_here
            f1 = (s + 1.0) / substeps_here
            c0 = i0 + (i1 - i0) * f0
            cm = i0 + (i1 - i0) * fm
            c1 = i0 + (i1 - i0) * f1
            k1t, k1w = _accel(p, kind, th, thd, whd, c0)
            k2t, k2w = _accel(p, kind, th + 0.5 * h * thd, thd + 0.5 * h * k1t,
                              whd + 0.5 * h * k1w, cm)
            v2t, v2w = thd + 0.5 * h * k1t, whd + 0.5 * h * k1w
            k3t, k3w = _accel(p, kind, th + 0.5 * h * v2t, thd + 0.5 * h * k2t,
                              whd + 0.5 * h * k2w, cm)
            v3t, v3w = thd + 0.5 * h * k2t, whd + 0.5 * h * k2w
            k4t, k4w = _accel(p, kind, th + h * v3t, thd + h * k3t, whd + h * k3w, c1)
            v4t, v4w = thd + h * k3t, whd + h * k3w
            th += h / 6.0 * (thd + 2.0 * v2t + 2.0 * v3t + v4t)
            wh += h / 6.0 * (whd + 2.0 * v2w + 2.0 * v3w + v4w)
            thd += h / 6.0 * (k1t + 2.0 * k2t + 2.0 * k3t + k4t)
            whd += h / 6.0 * (k1w + 2.0 * k2w + 2.0 * k3w + k4w)
        out[i + 1, 0], out[i + 1, 1], out[i + 1, 2], out[i + 1, 3] = th, thd, wh, whd
    return out


def derivative(p: np.ndarray, kind: int, x: np.ndarray, current: float) -> np.ndarray:
    """ẋ of x = (θ, θ̇, θ_r, θ̇_r) at ``current`` [A] (for scipy's integrators and tests)."""
    return derivative_work(work_vector(p), kind, x, current)


def derivative_work(work: np.ndarray, kind: int, x: np.ndarray, current: float) -> np.ndarray:
    """:func:`derivative` from a :func:`work_vector` made once (an integrator's many calls)."""
    theta_ddot, wheel_ddot = _accel(work, kind, x[0], x[1], x[3], current)
    return np.array([x[1], theta_ddot, x[3], wheel_ddot])
