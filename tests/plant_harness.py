"""A true nonlinear plant for the estimator and controller tests (ideal current loop).

RK4 of the frictionless-or-not equations of motion (``model.accelerations``)
with the current held over each sample, either under true-state LQR feedback
or with a prescribed zero current (free swinging). Results are returned as a
:class:`rwp_twin.bench.chatter.Motion`, so ``run_estimator`` can replay them.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from rwp_twin.bench.chatter import Motion
from rwp_twin.control.lqr import control_current
from rwp_twin.model import PlantConstants, accelerations, plant_constants
from rwp_twin.params import Params


@njit(cache=True)
def _derivative(c: PlantConstants, x: np.ndarray, current: float) -> np.ndarray:
    wheel_ddot, theta_ddot = accelerations(c, x[1], x[3], x[2], c.k * current)
    return np.array([x[2], x[3], wheel_ddot, theta_ddot])


@njit(cache=True)
def _rk4(c: PlantConstants, x: np.ndarray, current: float, h: float) -> np.ndarray:
    k1 = _derivative(c, x, current)
    k2 = _derivative(c, x + 0.5 * h * k1, current)
    k3 = _derivative(c, x + 0.5 * h * k2, current)
    k4 = _derivative(c, x + h * k3, current)
    return x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


@njit(cache=True)
def _trajectory(
    c: PlantConstants,
    ctrl: np.ndarray,
    x0: np.ndarray,
    bias: float,
    dt: float,
    steps: int,
    substeps: int,
) -> tuple[np.ndarray, np.ndarray]:
    states = np.zeros((steps + 1, 4))
    currents = np.zeros(steps + 1)
    x = x0.copy()
    states[0] = x
    for k in range(steps):
        current = control_current(ctrl, x[1] + bias, x[3], x[2])
        for _ in range(substeps):
            x = _rk4(c, x, current, dt / substeps)
        states[k + 1] = x
        currents[k + 1] = current
    return states, currents


def simulate(
    params: Params,
    x0: tuple[float, float, float, float],
    duration: float,
    dt: float = 1e-3,
    ctrl: np.ndarray | None = None,
    bias: float = 0.0,
    substeps: int = 4,
) -> Motion:
    """The plant from x0 = (θ_r, θ, θ̇_r, θ̇) under I = control_current(ctrl, θ + bias, θ̇, θ̇_r).

    ``ctrl=None`` means zero current (free motion).
    """
    if ctrl is None:
        ctrl = np.array([0.0, 0.0, 0.0, 1.0, np.inf])
    states, currents = _trajectory(
        plant_constants(params),
        np.asarray(ctrl, dtype=float),
        np.asarray(x0, dtype=float),
        bias,
        dt,
        round(duration / dt),
        substeps,
    )
    return Motion(
        dt=dt,
        theta=states[:, 1],
        theta_dot=states[:, 3],
        wheel=states[:, 0],
        wheel_speed=states[:, 2],
        current=currents,
    )


def settling_time(dt: float, error: np.ndarray, tolerance: float) -> float:
    """First time [s] after which |error| stays within ``tolerance`` (inf if it never does).

    NaN samples (the estimate before the first step) count as outside.
    """
    outside = ~(np.abs(error) <= tolerance)
    if not outside.any():
        return 0.0
    last = int(np.nonzero(outside)[0][-1])
    return (last + 1) * dt if last + 1 < error.shape[0] else float("inf")
