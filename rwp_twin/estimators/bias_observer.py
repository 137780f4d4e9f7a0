"""Shared machinery of the linear-injection bias observers (seed §5, DESIGN.md §4).

State (θ̂, θ̂', d̂) of the pendulum model with output y = θ + d:

    θ̂'  = θ̂' − l1·ỹ,
    θ̂'' = b1·I + a1·sin(y − d̂) − l2·ỹ,      ỹ = θ̂ + d̂ − y,
    d̂'  = −l3·ỹ.

Linearised in the bias error, the error dynamics is x̃' = (A(q) − L·C)·x̃ with
A(q) = [[0, 1, 0], [0, 0, −a1·cos q], [0, 0, 0]], C = [1, 0, 1], q = y − d̂:
characteristic polynomial s³ + (l1 + l3)·s² + l2·s − a1·cos q·l3.

Each sample is integrated with Heun's method (explicit trapezoid, second
order) in equal sub-steps no longer than P_MAX_SUBSTEP (chosen from the gains
when the observer is built: one sub-step at 1 kHz with the default gains),
with y interpolated linearly between the previous and the new measurement
and I held. First-order Euler would leave a velocity bias of about h·θ̈/2
along accelerating motion (0.025 rad/s at 1 kHz and 50 rad/s²).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from rwp_twin.estimators.layout import (
    P_A1,
    P_B1,
    P_GAIN_0,
    P_GAIN_1,
    P_GAIN_2,
    P_GAIN_3,
    P_MAX_SUBSTEP,
    S_BIAS,
    S_PENDULUM_1,
    S_PENDULUM_2,
)

_MAX_SUBSTEPS = 1000
# Bounds the work per sample if a caller passes an absurd dt.


@njit(cache=True)
def substep_count(h: float, max_substep: float) -> int:
    """Number of equal sub-steps so that each is at most ``max_substep`` [s]."""
    if not max_substep > 0.0:
        return 1
    return max(1, min(_MAX_SUBSTEPS, math.ceil(h / max_substep)))


@njit(cache=True)
def canonical_gains(
    a1: float, cos_q: float, c0: float, c1: float, c2: float, guard: float
) -> tuple[float, float, float]:
    """Injection (l1, l2, l3) = −T⁻¹(q)·L0 with cos q guarded (see ``canonical.py``)."""
    guarded = math.copysign(max(abs(cos_q), guard), cos_q)
    ratio = c0 / (a1 * guarded)
    return ratio + c2, c1, -ratio


@njit(cache=True)
def _derivative(
    p: np.ndarray,
    canonical: bool,
    theta: float,
    rate: float,
    bias: float,
    y: float,
    current: float,
) -> tuple[float, float, float]:
    a1 = p[P_A1]
    q = y - bias
    if canonical:
        l1, l2, l3 = canonical_gains(
            a1, math.cos(q), p[P_GAIN_0], p[P_GAIN_1], p[P_GAIN_2], p[P_GAIN_3]
        )
    else:
        l1, l2, l3 = p[P_GAIN_0], p[P_GAIN_1], p[P_GAIN_2]
    residual = theta + bias - y
    return (
        rate - l1 * residual,
        p[P_B1] * current + a1 * math.sin(q) - l2 * residual,
        -l3 * residual,
    )


@njit(cache=True)
def integrate_observer(
    state: np.ndarray,
    p: np.ndarray,
    canonical: bool,
    y_start: float,
    y_end: float,
    current: float,
    h: float,
) -> None:
    """Advance (θ̂, θ̂', d̂) over a sample of ``h`` [s] from measurement y_start to y_end [rad].

    ``canonical`` selects the gains −T⁻¹(q)·L0 (P_GAIN_0..3 = c0, c1, c2, ε)
    instead of the constant L (P_GAIN_0..2 = l1, l2, l3).
    """
    n = substep_count(h, p[P_MAX_SUBSTEP])
    hs = h / n
    theta, rate, bias = state[S_PENDULUM_1], state[S_PENDULUM_2], state[S_BIAS]
    for i in range(n):
        y0 = y_start + (y_end - y_start) * (i / n)
        y1 = y_start + (y_end - y_start) * ((i + 1) / n)
        d1 = _derivative(p, canonical, theta, rate, bias, y0, current)
        d2 = _derivative(
            p, canonical, theta + hs * d1[0], rate + hs * d1[1], bias + hs * d1[2], y1, current
        )
        theta += 0.5 * hs * (d1[0] + d2[0])
        rate += 0.5 * hs * (d1[1] + d2[1])
        bias += 0.5 * hs * (d1[2] + d2[2])
    state[S_PENDULUM_1], state[S_PENDULUM_2], state[S_BIAS] = theta, rate, bias


def error_matrix(a1: float, cos_q: float, gains: np.ndarray) -> np.ndarray:
    """A(q) − L·C of the linearised error dynamics for injection ``gains`` (l1, l2, l3)."""
    a = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -a1 * cos_q], [0.0, 0.0, 0.0]])
    return a - np.outer(gains, [1.0, 0.0, 1.0])


def max_substep_for(matrices: list[np.ndarray]) -> float:
    """A sub-step [s] keeping h·|λ| ≤ 0.2 for every eigenvalue λ of ``matrices``.

    At h·|λ| = 0.2 Heun's one-step factor 1 + hλ + (hλ)²/2 matches e^{hλ}
    to 0.15 %, far inside its stability region (|hλ| ≤ 2 on the real axis).
    """
    radius = max(float(np.max(np.abs(np.linalg.eigvals(m)))) for m in matrices)
    return 0.2 / radius if radius > 0 else math.inf
