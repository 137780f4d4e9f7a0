"""The linear-injection bias observers, kinds ``constant-gain`` and ``canonical`` (seed §5).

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

**Kind ``constant-gain``**: bias observer with a constant injection L = (l1, l2, l3).

No constant L is stable for both cos q = +1 and −1 (the constant term of the
error polynomial, −a1·cos q·l3, changes sign); for the upper half-plane the
note's LMI design gives L = (546, 1100, −508). L at P_OBSERVER_L1..L3.

Below the horizontal (cos q < 0) the kernel injects l3·sign(cos q), i.e. −l3 (issue 18
item 5: with the constant l3 the replay of the rig's hanging chirp-b ended at
d̂ = −2.01 rad). With the note's l3 < 0 the polynomial below the horizontal is then
s³ + (l1 + |l3|)·s² + l2·s + a1·|cos q|·|l3|, Hurwitz for the note's L at hanging
((546 + 508)·1100 > 49.9·508); upright the gains are the note's, unchanged.

**Kind ``canonical``**: bias observer through the observable canonical form (seed §5.0.2).

With z = T(q)·x, T(q) = [[0, 0, −a1·cos q], [0, 1, 0], [1, 0, 1]], the error
system becomes a constant triple integrator in canonical form, so a constant
L0 places its poles. Back in x the injection is L(q) = −T⁻¹(q)·L0; written
with the desired error polynomial s³ + c2·s² + c1·s + c0 it is

    l1 = c0/(a1·cos q) + c2,   l2 = c1,   l3 = −c0/(a1·cos q),

and the frozen-q error polynomial s³ + (l1 + l3)·s² + l2·s − a1·cos q·l3 is
exactly the desired one for every q with cos q ≠ 0.

Guard near cos q = 0 (T(q) singular, the bias unobservable, the gains 1/cos q
unbounded): cos q is replaced by cₛ = sign(cos q)·max(|cos q|, ε). For
|cos q| ≥ ε nothing changes. For |cos q| < ε the frozen-q polynomial becomes
s³ + c2·s² + c1·s + c0·|cos q|/ε: the velocity modes keep their design, the
bias mode slows down towards 0 as the information vanishes, the polynomial
stays Hurwitz (c2·c1 > c0 ≥ c0·|cos q|/ε), and |l1|, |l3| stay below
c0/(a1·ε) + c2.

With P_BIAS_FROZEN set (the controller is not balancing) d̂ is held (l3 = 0) and
the remaining (θ̃, θ̃') error has the polynomial s² + l1·s + l2; the canonical
l1 is then c2 + |c0/(a1·cₛ)|, positive on the whole circle.

c0, c1, c2 at P_CANONICAL_C0..C2, ε at P_CANONICAL_COS_GUARD; the gains are
recomputed from q = y − d̂ at every stage of the integration (``canonical_gains``
below).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from rwp_twin.estimators.friction import friction_accelerations
from rwp_twin.estimators.homd_pair import wheel_homd_step
from rwp_twin.estimators.layout import (
    P_A1,
    P_B1,
    P_BIAS_FROZEN,
    P_CANONICAL_C0,
    P_CANONICAL_C1,
    P_CANONICAL_C2,
    P_CANONICAL_COS_GUARD,
    P_MAX_SUBSTEP,
    P_OBSERVER_L1,
    P_OBSERVER_L2,
    P_OBSERVER_L3,
    S_BIAS,
    S_PENDULUM_1,
    S_PENDULUM_2,
    S_PREVIOUS_THETA,
    S_WHEEL_2,
    write_estimate,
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
    """Injection (l1, l2, l3) = −T⁻¹(q)·L0 with cos q guarded (module docstring)."""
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
    friction: float,
) -> tuple[float, float, float]:
    a1 = p[P_A1]
    q = y - bias
    if canonical:
        l1, l2, l3 = canonical_gains(
            a1,
            math.cos(q),
            p[P_CANONICAL_C0],
            p[P_CANONICAL_C1],
            p[P_CANONICAL_C2],
            p[P_CANONICAL_COS_GUARD],
        )
    else:
        l1, l2, l3 = p[P_OBSERVER_L1], p[P_OBSERVER_L2], p[P_OBSERVER_L3]
        if math.cos(q) < 0.0:
            l3 = -l3  # l3·sign(cos q): the constant l3 runs away hanging (module docstring)
    if p[P_BIAS_FROZEN] != 0.0:
        # d̂ held: what is left is s² + l1·s + l2 on (θ̃, θ̃'), Hurwitz for l1, l2 > 0;
        # the canonical l1 = c0/(a1·cos q) + c2 may be negative hanging, so its size is used.
        if canonical:
            l1 = p[P_CANONICAL_C2] + abs(l1 - p[P_CANONICAL_C2])
        l3 = 0.0
    residual = theta + bias - y
    return (
        rate - l1 * residual,
        p[P_B1] * current + friction + a1 * math.sin(q) - l2 * residual,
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
    friction: float,
) -> None:
    """Advance (θ̂, θ̂', d̂) over a sample of ``h`` [s] from measurement y_start to y_end [rad].

    ``friction`` [rad/s²] is what the joints' friction laws add to θ̈, held over the sample
    (:func:`rwp_twin.estimators.friction.friction_accelerations`). ``canonical`` selects
    the gains −T⁻¹(q)·L0 (P_CANONICAL_*: c0, c1, c2, ε)
    instead of the constant L (P_OBSERVER_L1..L3).
    """
    n = substep_count(h, p[P_MAX_SUBSTEP])
    hs = h / n
    theta, rate, bias = state[S_PENDULUM_1], state[S_PENDULUM_2], state[S_BIAS]
    for i in range(n):
        y0 = y_start + (y_end - y_start) * (i / n)
        y1 = y_start + (y_end - y_start) * ((i + 1) / n)
        d1 = _derivative(p, canonical, theta, rate, bias, y0, current, friction)
        d2 = _derivative(
            p, canonical, theta + hs * d1[0], rate + hs * d1[1], bias + hs * d1[2], y1, current,
            friction,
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


@njit(cache=True)
def linear_observer_step(
    state: np.ndarray,
    p: np.ndarray,
    canonical: bool,
    y_theta: float,
    y_wheel: float,
    current: float,
    h: float,
    out: np.ndarray,
) -> None:
    """One sample of kind ``constant-gain`` (``canonical`` False) or ``canonical`` (True).

    The observer gives (θ̂, θ̇̂, d̂); the wheel speed comes from the wheel HOMD,
    whose model part uses the bias-corrected angle y − d̂.
    """
    bias = state[S_BIAS]
    y_previous = state[S_PREVIOUS_THETA]
    pendulum_friction, wheel_friction = friction_accelerations(
        p, state[S_PENDULUM_2], state[S_WHEEL_2], h
    )
    integrate_observer(state, p, canonical, y_previous, y_theta, current, h, pendulum_friction)
    wheel_homd_step(state, p, y_wheel, y_previous - bias, y_theta - bias, current, h,
                    wheel_friction)
    state[S_PREVIOUS_THETA] = y_theta
    write_estimate(out, state[S_PENDULUM_1], state[S_PENDULUM_2], state[S_WHEEL_2], state[S_BIAS])
