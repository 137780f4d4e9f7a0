"""Compiled one-sample steps of the homogeneous differentiator (seed §4.1, docs/design.md §4).

For a chain ẋ_i = x_{i+1} + f_i(y, u), ẋ_n = f_n(y, u), y = x_1, the
differentiator is

    x̂_i' = x̂_{i+1} + f_i(y, u) − k_i·⌈e⌋^α_i,   e = x̂_1 − y,

with ⌈e⌋^p = |e|^p·sign(e) and α_i = i·α − (i − 1). The sign convention
e = x̂ − y is the note's. A sample of length h ends with the measurement y;
the input u is held over it.

Two discretisations (``scheme``):

- ``euler``: x̂ += h·(x̂_{i+1} + f_i − k_i·⌈e⌋^α_i), with e = x̂_1 − y before
  the step and f at the new measurement: what one writes by hand. Near e = 0
  the correction's slope α·k·|e|^(α−1) is unbounded, so the iteration settles
  on a limit cycle; for n = 2 and gains (λ·k1, λ²·k2) its velocity amplitude
  scales as λ·(λh)^(α/(1−α)) (docs/estimators.md has the figures).
- ``implicit`` (default): a splitting. The known part (the chain with f
  interpolated linearly between its values at the two measurements) is
  integrated exactly; the correction is backward Euler, i.e. it uses the
  error *after* the step. Eliminating the chain leaves one scalar equation

      e + Σ_j h^j·k_j·⌈e⌋^α_j = c,

  where c is the error the model alone predicts. Its left side is odd and
  strictly increasing, so e is unique, has the sign of c and |e| ≤ |c|: the
  step cannot overshoot e = 0, hence no chatter. The exact drift removes the
  O(h) velocity bias that any Euler variant has along accelerating motion.
  (Holding the correction exactly over the sample instead, h^j/j! above,
  would make the velocity update overshoot twofold at small errors: a
  marginal period-2 oscillation. Backward Euler is dead-beat there.)
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from rwp_twin.estimators.layout import SCHEME_IMPLICIT

_NEWTON_ITERATIONS = 40
# Newton converges quadratically here (see implicit_error): after a relative
# step of 1e-7 the iterate is within ~1e-14 of the root.
_NEWTON_RELATIVE_STEP = 1e-7


@njit(cache=True)
def signed_power(e: float, p: float) -> float:
    """⌈e⌋^p = |e|^p·sign(e) (0 at e = 0, NaN for NaN)."""
    return math.copysign(abs(e) ** p, e)


@njit(cache=True)
def implicit_error(c: float, h: float, gains: np.ndarray, exponents: np.ndarray) -> float:
    """The e that solves e + Σ_j h^j·k_j·⌈e⌋^α_j = c (j = 1..n), for any order n.

    Newton's method in u = |e|^α_n: every power of u is ≥ 1, so the equation is
    convex and increasing in u, and Newton started right of the root decreases
    monotonically onto it. The start is the smallest u at which one term alone
    equals |c|, so the root lies within a factor n + 1 below it.
    """
    magnitude = abs(c)
    if magnitude == 0.0 or not math.isfinite(c):
        return c
    n = gains.shape[0]
    last = exponents[n - 1]
    u = magnitude**last
    scale = 1.0
    for j in range(n):
        scale *= h
        u = min(u, (magnitude / (scale * gains[j])) ** (last / exponents[j]))
    for _ in range(_NEWTON_ITERATIONS):
        value = u ** (1.0 / last)
        slope = value / (last * u)
        scale = 1.0
        for j in range(n):
            scale *= h
            power = exponents[j] / last
            term = scale * gains[j] * u**power
            value += term
            slope += power * term / u
        step = (value - magnitude) / slope
        u = max(u - step, 0.5 * u)
        if abs(step) <= _NEWTON_RELATIVE_STEP * u:
            break
    return math.copysign(u ** (1.0 / last), c)


@njit(cache=True)
def implicit_error_2(c: float, alpha: float, a1: float, a2: float) -> tuple[float, float]:
    """Order 2 of :func:`implicit_error`: e + a1·⌈e⌋^α + a2·⌈e⌋^(2α−1) = c, a1, a2 > 0.

    Returns (e, ⌈e⌋^(2α−1)); the second is the Newton variable itself.
    """
    magnitude = abs(c)
    if magnitude == 0.0 or not math.isfinite(c):
        return c, c
    beta = 2.0 * alpha - 1.0
    p0 = 1.0 / beta
    p1 = alpha / beta
    u = min(magnitude**beta, (magnitude / a1) ** (beta / alpha), magnitude / a2)
    for _ in range(_NEWTON_ITERATIONS):
        t0 = _power(u, p0)
        t1 = a1 * _power(u, p1)
        slope = (p0 * t0 + p1 * t1) / u + a2
        step = (t0 + t1 + a2 * u - magnitude) / slope
        u = max(u - step, 0.5 * u)
        if abs(step) <= _NEWTON_RELATIVE_STEP * u:
            break
    return math.copysign(_power(u, p0), c), math.copysign(u, c)


@njit(cache=True)
def _power(u: float, p: float) -> float:
    """u^p for u ≥ 0, without the general pow for the exponents of the note's α = 0.75.

    α = 0.75 gives p = 2 and 1.5 in :func:`implicit_error_2`; pow costs ~20 ns
    a call and the Newton solve makes two per iteration on every tick.
    """
    if p == 2.0:
        return u * u
    if p == 1.5:
        return u * math.sqrt(u)
    power: float = u**p
    return power


@njit(cache=True)
def homd2_step(
    x1: float,
    x2: float,
    y: float,
    accel_start: float,
    accel_end: float,
    alpha: float,
    k1: float,
    k2: float,
    h: float,
    scheme: float,
) -> tuple[float, float, float]:
    """One sample of a 2nd-order HOMD (f_1 = 0, f_2 = accel) ending with measurement ``y``.

    ``accel_start``/``accel_end``: the model part f_2 at the previous and at
    this measurement [units of y/s²]; ``h`` [s]; ``scheme`` SCHEME_EULER or
    SCHEME_IMPLICIT. Returns the new (x̂1, x̂2) and the error e the correction
    used (after the step for ``implicit``, before it for ``euler``).
    """
    beta = 2.0 * alpha - 1.0
    if scheme == SCHEME_IMPLICIT:
        predicted = x1 + h * x2 + h * h * (2.0 * accel_start + accel_end) / 6.0
        e, e_beta = implicit_error_2(predicted - y, alpha, h * k1, h * h * k2)
        mean_accel = 0.5 * (accel_start + accel_end)
        # By construction of e the exact chain update of x̂1 lands on y + e.
        return y + e, x2 + h * (mean_accel - k2 * e_beta), e
    e = x1 - y
    return (
        x1 + h * (x2 - k1 * signed_power(e, alpha)),
        x2 + h * (accel_end - k2 * signed_power(e, beta)),
        e,
    )


@njit(cache=True)
def velocity_drift(accel_start: float, accel_end: float, scheme: float) -> float:
    """The mean of f_2 over the sample that :func:`homd2_step` integrates into x̂2."""
    if scheme == SCHEME_IMPLICIT:
        return 0.5 * (accel_start + accel_end)
    return accel_end


@njit(cache=True)
def homd_step(
    x: np.ndarray,
    gains: np.ndarray,
    exponents: np.ndarray,
    model_start: np.ndarray,
    model_end: np.ndarray,
    y: float,
    h: float,
    scheme: float,
) -> None:
    """One sample of an n-th order HOMD, updating ``x`` (length n) in place.

    ``model_start``/``model_end`` hold f_i(y, u) at the previous and at this
    measurement; ``exponents`` the α_i.
    """
    n = x.shape[0]
    if scheme != SCHEME_IMPLICIT:
        e = x[0] - y
        for j in range(n):
            drift = x[j + 1] if j + 1 < n else 0.0
            x[j] += h * (drift + model_end[j] - gains[j] * signed_power(e, exponents[j]))
        return
    predicted = _drift_end(x, model_start, model_end, 0, h)
    e = implicit_error(predicted - y, h, gains, exponents)
    # Ascending i reads only x[j >= i], which are still the values before the step.
    for i in range(n):
        x[i] = _drift_end(x, model_start, model_end, i, h)
    correction = 0.0
    for j in range(n - 1, -1, -1):
        correction = h * (correction - gains[j] * signed_power(e, exponents[j]))
        x[j] += correction
    x[0] = y + e


@njit(cache=True)
def _drift_end(
    x: np.ndarray, model_start: np.ndarray, model_end: np.ndarray, i: int, h: float
) -> float:
    """x_i after h of the exact chain without correction, f linear in time."""
    total = 0.0
    factor = 1.0  # h^(j−i) / (j−i)!
    for j in range(i, x.shape[0]):
        m = j - i + 1
        held = factor * h / m  # h^m / m!
        total += factor * x[j] + held * model_start[j]
        total += held / (m + 1) * (model_end[j] - model_start[j])
        factor = held
    return total
