"""The closed loop as a user would write it with scipy: the baseline of ``bench sim``.

``solve_ivp`` integrates eq. (1) over each sample with the current held; the
encoders, the HOMD with bias estimation (explicit Euler, the note's gains) and
the clamped LQR are plain Python and numpy. Deliberately straightforward, not
tuned: it is what the fused kernels are measured against.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp

from rwp_twin.params import Params


def _rhs(params: Params):
    jr, j, mlg = params.rotor_inertia, params.J, params.ml * params.gravity
    k, cp, cr = params.motor.torque_constant, params.pendulum.friction, params.flywheel.friction
    mass_inverse = np.linalg.inv(np.array([[jr, jr], [jr, jr + j]]))

    def rhs(_t: float, x: np.ndarray, current: float) -> np.ndarray:
        forces = np.array([-cr * x[2] + k * current, mlg * np.sin(x[1]) - cp * x[3]])
        q_ddot = mass_inverse @ forces
        return np.array([x[2], x[3], q_ddot[0], q_ddot[1]])

    return rhs


def _quantize(angle: float, cpr: int) -> float:
    if cpr == 0:
        return angle
    step = 2 * np.pi / cpr
    return step * np.round(angle / step)


def _spow(e: float, p: float) -> float:
    return math.copysign(abs(e) ** p, e)


def scipy_closed_loop(
    params: Params,
    gains: np.ndarray,
    dt: float,
    steps: int,
    theta0: float,
    alpha: float = 0.75,
    k: tuple[float, float] = (7.0, 12.0),
    bias_gain: float = -0.033,
    tilt_limit: float = 0.3,
) -> np.ndarray:
    """Run ``steps`` samples from θ = ``theta0``; returns rows (θ, θ̇_r, d̂) per sample."""
    rhs = _rhs(params)
    sensors, limit = params.sensors, params.motor.max_current
    a1, b1, b2 = params.a1, params.b1, params.b2
    beta = 2 * alpha - 1
    x = np.array([0.0, theta0, 0.0, 0.0])
    y = _quantize(theta0 + sensors.pendulum_bias, sensors.pendulum_cpr)
    p1, p2, d, w1, w2 = y, 0.0, 0.0, 0.0, 0.0
    current = 0.0
    out = np.empty((steps, 3))
    for i in range(steps):
        y = _quantize(x[1] + sensors.pendulum_bias, sensors.pendulum_cpr)
        yw = _quantize(x[0], sensors.wheel_cpr)
        if i == 0:
            # The estimator starts from this very reading: nothing to integrate, no
            # estimate yet, hold 0 A.
            out[i] = (x[1], x[2], np.nan)
            x = solve_ivp(rhs, (0.0, dt), x, args=(current,)).y[:, -1]
            continue
        theta = y - d
        e = p1 - theta
        p1, p2 = (
            p1 + dt * (p2 - k[0] * _spow(e, alpha)),
            p2 + dt * (b1 * current + a1 * np.sin(theta) - k[1] * _spow(e, beta)),
        )
        d -= dt * bias_gain * k[1] * _spow(e, beta)
        ew = w1 - yw
        w1, w2 = (
            w1 + dt * (w2 - k[0] * _spow(ew, alpha)),
            w2 + dt * (b2 * current - a1 * np.sin(theta) - k[1] * _spow(ew, beta)),
        )
        state = np.array([p1, p2, w2])
        current = float(np.clip(-gains @ state, -limit, limit)) if abs(p1) <= tilt_limit else 0.0
        out[i] = (x[1], x[2], d)
        # scipy's default tolerances: the cheapest integration a user would accept.
        x = solve_ivp(rhs, (0.0, dt), x, args=(current,)).y[:, -1]
    return out
