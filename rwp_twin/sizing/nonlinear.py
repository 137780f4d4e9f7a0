"""Nonlinear sizing (seed §2.1): integrate eq. (1) under full voltage and bisect on θ0.

Start: θ = −θ0, θ̇ = 0, wheel at rest, U = −U_max, inductance neglected. The
trajectory is decided by the stopping rule proved in ``docs/sizing.md``:

- success as soon as θ ≥ 0;
- failure if θ̈(0) ≤ 0, or as soon as θ̇ ≤ 0 at t > 0 (from then on θ̇ ≤ 0
  while the pendulum is above horizontal, so θ never reaches 0);
- failure if undecided at the horizon T = 30/λ1: such a θ0 lies within
  ~e⁻³⁰ rad of the boundary, far inside the bisection tolerance.

Fixed-step RK4 with h = 0.25/ρ(A), ρ the spectral radius of the voltage-mode A
(the fastest rate of the plant, the wheel's electrical damping on a small hub);
halving h moves θ0 by about 5e-8 rad over the design sweep (the test allows 1e-6).

Speed: the 3-state right-hand side, RK4, the stopping rule, the bisection and the
loop over diameters all run in one compiled numba function over plain floats,
and a trajectory stops the instant it is decided.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numba import njit

from rwp_twin.model import PlantConstants, accelerations, voltage_mode_torque
from rwp_twin.sizing.linear import voltage_mode_eigenvalues
from rwp_twin.sizing.sweep import FlywheelSweep

DEFAULT_TOLERANCE = 1e-4
"""Largest width of the final bisection bracket [rad]; θ0 is its midpoint."""
STEP_SCALE = 0.25
"""RK4 step h as a fraction of the plant's fastest time constant 1/ρ(A)."""
HORIZON_E_FOLDS = 30.0
"""Horizon T as a number of unstable time constants 1/λ1."""

SUCCESS, FAILURE, UNDECIDED = 1, 0, -1
"""Outcomes of one trajectory."""


@dataclass(frozen=True)
class NonlinearSizing:
    """Result of the nonlinear method over a sweep."""

    theta: np.ndarray
    """Largest recoverable tilt θ0 at each diameter [rad], ±tolerance/2."""
    step: np.ndarray
    """RK4 step used at each diameter [s]."""
    horizon: np.ndarray
    """Decision horizon T at each diameter [s]."""
    undecided: np.ndarray
    """Trajectories per diameter that reached the horizon undecided (counted as failures)."""
    tolerance: float
    """Bisection tolerance [rad]."""


@njit(cache=True)
def _derivative(
    c: PlantConstants, voltage: float, theta: float, theta_dot: float, wheel_speed: float
) -> tuple[float, float, float]:
    """d/dt (θ, θ̇, θ̇_r) at terminal voltage ``voltage`` [V]; θ_r itself does not enter."""
    torque = voltage_mode_torque(c, voltage, wheel_speed)
    wheel_ddot, theta_ddot = accelerations(c, theta, theta_dot, wheel_speed, torque)
    return theta_dot, theta_ddot, wheel_ddot


@njit(cache=True)
def _rk4_step(
    c: PlantConstants, voltage: float, h: float, th: float, p: float, w: float
) -> tuple[float, float, float]:
    """One classical RK4 step of length ``h`` [s] from (θ, θ̇, θ̇_r) = (th, p, w)."""
    d1 = _derivative(c, voltage, th, p, w)
    d2 = _derivative(c, voltage, th + 0.5 * h * d1[0], p + 0.5 * h * d1[1], w + 0.5 * h * d1[2])
    d3 = _derivative(c, voltage, th + 0.5 * h * d2[0], p + 0.5 * h * d2[1], w + 0.5 * h * d2[2])
    d4 = _derivative(c, voltage, th + h * d3[0], p + h * d3[1], w + h * d3[2])
    return (
        th + h / 6.0 * (d1[0] + 2.0 * d2[0] + 2.0 * d3[0] + d4[0]),
        p + h / 6.0 * (d1[1] + 2.0 * d2[1] + 2.0 * d3[1] + d4[1]),
        w + h / 6.0 * (d1[2] + 2.0 * d2[2] + 2.0 * d3[2] + d4[2]),
    )


@njit(cache=True)
def _outcome(
    c: PlantConstants, voltage: float, theta0: float, h: float, max_steps: int
) -> tuple[int, int]:
    """(outcome, steps taken) of the trajectory from θ = −θ0 at rest."""
    th, p, w = -theta0, 0.0, 0.0
    if _derivative(c, voltage, th, p, w)[1] <= 0.0:
        return FAILURE, 0
    for n in range(1, max_steps + 1):
        th, p, w = _rk4_step(c, voltage, h, th, p, w)
        if th >= 0.0:
            return SUCCESS, n
        if p <= 0.0:
            return FAILURE, n
    return UNDECIDED, max_steps


@njit(cache=True)
def _bisect(
    c: PlantConstants, voltage: float, upper: float, tol: float, h: float, max_steps: int
) -> tuple[float, int]:
    """(θ0 [rad], undecided count): bisection on [0, upper]; θ0 = 0 is upright, a success."""
    undecided = 0
    outcome, _ = _outcome(c, voltage, upper, h, max_steps)
    if outcome == SUCCESS:
        return upper, 0
    if outcome == UNDECIDED:
        undecided += 1
    lo, hi = 0.0, upper
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        outcome, _ = _outcome(c, voltage, mid, h, max_steps)
        if outcome == UNDECIDED:
            undecided += 1
        if outcome == SUCCESS:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi), undecided


@njit(cache=True)
def upper_bracket(mlg: float, stall_torque: float) -> float:
    """Smallest tilt that certainly fails [rad], or π/2 if the motor beats gravity everywhere.

    At rest J·θ̈(0) = (k/R)·U_max − ml·g·sin θ0, so sin θ0 ≥ stall/(ml·g) fails at once.
    Above horizontal the stopping rule no longer holds, so π/2 caps the question.
    """
    if stall_torque < mlg:
        return math.asin(stall_torque / mlg)
    return 0.5 * math.pi


@njit(cache=True)
def _sweep_kernel(
    J: np.ndarray,
    Jr: np.ndarray,
    mlg: np.ndarray,
    h: np.ndarray,
    max_steps: np.ndarray,
    Cp: float,
    Cr: float,
    k: float,
    R: float,
    max_voltage: float,
    tol: float,
) -> tuple[np.ndarray, np.ndarray]:
    """(θ0 [rad], undecided counts) for each diameter's J, J_r, ml·g, step and step budget."""
    theta = np.empty(J.shape[0])
    undecided = np.empty(J.shape[0], dtype=np.int64)
    stall = k / R * max_voltage
    for i in range(J.shape[0]):
        c = PlantConstants(J[i], Jr[i], mlg[i], Cp, Cr, k, R, 0.0)
        upper = upper_bracket(mlg[i], stall)
        theta[i], undecided[i] = _bisect(c, -max_voltage, upper, tol, h[i], max_steps[i])
    return theta, undecided


def integration_settings(sweep: FlywheelSweep) -> tuple[np.ndarray, np.ndarray]:
    """(RK4 step h [s], horizon T [s]) at each diameter, from the voltage-mode eigenvalues."""
    lam = voltage_mode_eigenvalues(sweep)
    fastest = np.max(np.abs(lam), axis=1)
    unstable = lam[:, 0].real
    return STEP_SCALE / fastest, HORIZON_E_FOLDS / unstable


def nonlinear_max_tilt(
    sweep: FlywheelSweep,
    tolerance: float = DEFAULT_TOLERANCE,
    step_scale: float = STEP_SCALE,
    on_progress: Callable[[int], None] | None = None,
    chunk: int = 16,
) -> NonlinearSizing:
    """The largest recoverable tilt θ0 [rad] at every diameter, by simulation and bisection.

    ``step_scale`` rescales the RK4 step (the convergence test halves it).
    ``on_progress(done)`` is called with the number of diameters done after each
    ``chunk`` of them.
    """
    if not (math.isfinite(tolerance) and tolerance > 0):
        raise ValueError(f"tolerance must be a positive number of radians, got {tolerance!r}")
    step, horizon = integration_settings(sweep)
    step = step * (step_scale / STEP_SCALE)
    max_steps = np.ceil(horizon / step).astype(np.int64)
    theta = np.empty(len(sweep))
    undecided = np.empty(len(sweep), dtype=np.int64)
    for start in range(0, len(sweep), chunk):
        part = slice(start, min(start + chunk, len(sweep)))
        theta[part], undecided[part] = _sweep_kernel(
            sweep.J[part],
            sweep.rotor_inertia[part],
            sweep.mlg[part],
            step[part],
            max_steps[part],
            sweep.pivot_friction,
            sweep.rotor_friction,
            sweep.torque_constant,
            sweep.resistance,
            sweep.max_voltage,
            tolerance,
        )
        if on_progress is not None:
            on_progress(part.stop)
    return NonlinearSizing(theta, step, horizon, undecided, tolerance)


def trajectory_outcome(
    sweep: FlywheelSweep, index: int, theta0: float, step_scale: float = STEP_SCALE
) -> tuple[int, float]:
    """(SUCCESS | FAILURE | UNDECIDED, decision time [s]) from tilt ``theta0`` [rad]."""
    step, horizon = integration_settings(sweep)
    h = float(step[index]) * step_scale / STEP_SCALE
    max_steps = math.ceil(float(horizon[index]) / h)
    outcome, steps = _outcome(
        sweep.plant_constants(index), -sweep.max_voltage, theta0, h, max_steps
    )
    return int(outcome), steps * h
