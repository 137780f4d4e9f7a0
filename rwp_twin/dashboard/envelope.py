"""What the running configuration survives: the bounds of the dashboard's disturbance inputs.

A 5 A clamp holds only so much tilt: the pendulum stays up while the motor's
torque can outweigh gravity, |b1|·I_max ≥ a1·sin θ, so no controller holds a
tilt beyond ``asin(|b1|·I_max/a1)`` (0.048 rad on the design study, 0.139 rad
on the rig). An encoder bias δ moves the loop's equilibrium to a wheel spinning
at −δ·k1/k3 (seed §3.3), which must stay inside the supervisor's wheel-speed
limit; and the step from one equilibrium to the other, like a reset tilt or a
kick, is a transient the clamped controller must ride out.

:func:`envelope` answers all of these for the parameters, gains and limits in
force by simulating the nonlinear pendulum (current input, eq. (1) of the seed)
under the clamped state feedback I = sat(−K·(θ + δ, θ̇, θ̇_r)) for
:data:`HORIZON` seconds from each candidate disturbance, all candidates at once.
The loop itself runs an estimator, quantised encoders and a sampled controller,
so each bound is the largest survivable candidate times a margin: measured with
the project's own closed loop (``rwp_twin.sim.runner.simulate``, homd-bias estimator,
10000/48 counts/rev), the loop survives about 0.6 of the ideal-state bias bound
and 0.7–1 of the tilt and kick bounds on both presets (tests/test_dashboard_envelope.py
checks the offered bounds against it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rwp_twin.params import Params

HORIZON = 3.0
"""Simulated time after the disturbance [s]: the clamped transients are over by then."""
STEP = 1e-3
"""Integration step [s] (semi-implicit Euler; the loop's own rate is 1 kHz)."""
CANDIDATES = 48
"""Disturbance sizes tried per input, evenly up to the input's own range."""
BIAS_MARGIN = 0.5
"""Share of the ideal-state bias bound offered: a bias also misleads the estimator's
model term a1·sin(y − d̂), which the ideal-state model leaves out."""
MARGIN = 0.7
"""Share of the ideal-state tilt and kick bounds offered."""
WHEEL_MARGIN = 0.9
"""Share of the bias whose steady wheel speed reaches the wheel-speed limit offered."""


@dataclass(frozen=True)
class Envelope:
    """Bounds of the disturbances the running configuration survives (all ≥ 0)."""

    holdable_tilt: float
    """asin(|b1|·I_max/a1): the largest tilt the current clamp can hold at all [rad]."""
    bias_at_wheel_limit: float
    """|δ| whose steady wheel speed |δ·k1/k3| reaches the wheel-speed limit [rad]."""
    bias: float
    """Largest encoder-bias step offered [rad]."""
    tilt: float
    """Largest reset tilt (at rest) offered [rad]."""
    kick: float
    """Largest kick impulse offered [N·m·s]."""


def holdable_tilt(params: Params, max_current: float) -> float:
    """asin(|b1|·I_max/a1) [rad]: beyond it gravity outweighs the full motor torque."""
    ratio = abs(params.b1) * max_current / params.a1
    return math.asin(ratio) if ratio < 1.0 else math.pi / 2


def survives(params: Params, gains: tuple[float, float, float], max_current: float,
             tilt_limit: float, wheel_speed_limit: float, *, theta0: np.ndarray | float = 0.0,
             theta_dot0: np.ndarray | float = 0.0, wheel_speed0: np.ndarray | float = 0.0,
             bias: np.ndarray | float = 0.0) -> np.ndarray:
    """Per candidate: does the clamped loop keep |θ + δ| within ``tilt_limit`` [rad] and
    |θ̇_r| within ``wheel_speed_limit`` [rad/s] for :data:`HORIZON` s, and end upright?

    Initial state (θ0 [rad], θ̇0 [rad/s], θ̇_r0 [rad/s]) and bias δ [rad] broadcast
    against each other; the result has their common shape.
    """
    theta, theta_dot, wheel_speed, delta = np.broadcast_arrays(
        *(np.array(v, dtype=float) for v in (theta0, theta_dot0, wheel_speed0, bias)))
    theta, theta_dot, wheel_speed = theta.copy(), theta_dot.copy(), wheel_speed.copy()
    k1, k2, k3 = gains
    a1, b1, b2 = params.a1, params.b1, params.b2
    alive = np.ones(theta.shape, dtype=bool)
    for _ in range(round(HORIZON / STEP)):
        current = np.clip(-(k1 * (theta + delta) + k2 * theta_dot + k3 * wheel_speed),
                          -max_current, max_current)
        gravity = a1 * np.sin(theta)
        theta_dot += STEP * (gravity + b1 * current)
        wheel_speed += STEP * (-gravity + b2 * current)
        theta += STEP * theta_dot
        # The supervisor sees the biased reading, as the loop does.
        alive &= (np.abs(theta + delta) <= tilt_limit) & (np.abs(wheel_speed) <= wheel_speed_limit)
    upright = np.abs(theta) < 0.5 * tilt_limit
    return alive & upright


def _largest(ok: np.ndarray, values: np.ndarray) -> float:
    """The largest value such that it and every smaller candidate survive (0 if none)."""
    failed = np.flatnonzero(~ok)
    last = (failed[0] - 1) if len(failed) else len(values) - 1
    return float(values[last]) if last >= 0 else 0.0


def envelope(params: Params, gains: tuple[float, float, float], max_current: float,
             tilt_limit: float, wheel_speed_limit: float, *, max_bias: float,
             max_kick: float) -> Envelope:
    """The bounds for these parameters, gains K [A/rad, A·s/rad, A·s/rad], controller clamp
    [A], tilt cut-off [rad] and wheel-speed limit [rad/s]; ``max_bias`` [rad] and
    ``max_kick`` [N·m·s] are the inputs' own ranges (the bounds never exceed them)."""
    fraction = np.linspace(1.0 / CANDIDATES, 1.0, CANDIDATES)
    biases, tilts, kicks = max_bias * fraction, tilt_limit * fraction, max_kick * fraction
    zero = np.zeros(CANDIDATES)
    # One batch: both signs of each input, the three inputs side by side.
    theta0 = np.concatenate([zero, zero, tilts, -tilts, zero, zero])
    theta_dot0 = np.concatenate([zero, zero, zero, zero, kicks, -kicks]) / params.J
    wheel_speed0 = -theta_dot0  # a kick leaves the rotor's absolute speed unchanged
    bias = np.concatenate([biases, -biases, zero, zero, zero, zero])
    ok = survives(params, gains, max_current, tilt_limit, wheel_speed_limit, theta0=theta0,
                  theta_dot0=theta_dot0, wheel_speed0=wheel_speed0, bias=bias)
    both = ok.reshape(6, CANDIDATES)
    ratio = float(abs(gains[0] / gains[2])) if gains[2] != 0 else math.inf
    wheel_limit_bias = wheel_speed_limit / ratio if ratio > 0 else math.inf
    return Envelope(
        holdable_tilt=holdable_tilt(params, max_current),
        bias_at_wheel_limit=wheel_limit_bias,
        bias=min(BIAS_MARGIN * _largest(both[0] & both[1], biases),
                 WHEEL_MARGIN * wheel_limit_bias),
        tilt=MARGIN * _largest(both[2] & both[3], tilts),
        kick=MARGIN * _largest(both[4] & both[5], kicks),
    )
