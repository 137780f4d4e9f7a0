"""Kind ``canonical``: bias observer through the observable canonical form (seed §5.0.2).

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
c0/(a1·ε) + c2. c0, c1, c2 at P_GAIN_0..2, ε at P_GAIN_3; the gains are
recomputed from q = y − d̂ at every stage of the integration
(``bias_observer.canonical_gains``).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from rwp_twin.estimators.bias_observer import integrate_observer
from rwp_twin.estimators.homd_pair import wheel_homd_step
from rwp_twin.estimators.layout import (
    OUT_BIAS,
    OUT_THETA,
    OUT_THETA_DOT,
    OUT_WHEEL_SPEED,
    S_BIAS,
    S_PENDULUM_1,
    S_PENDULUM_2,
    S_PREVIOUS_THETA,
    S_WHEEL_2,
)


@njit(cache=True)
def canonical_step(
    state: np.ndarray,
    p: np.ndarray,
    y_theta: float,
    y_wheel: float,
    current: float,
    h: float,
    out: np.ndarray,
) -> None:
    """One sample of kind ``canonical``."""
    bias = state[S_BIAS]
    y_previous = state[S_PREVIOUS_THETA]
    integrate_observer(state, p, True, y_previous, y_theta, current, h)
    wheel_homd_step(state, p, y_wheel, y_previous - bias, y_theta - bias, current, h)
    state[S_PREVIOUS_THETA] = y_theta
    out[OUT_THETA] = state[S_PENDULUM_1]
    out[OUT_THETA_DOT] = state[S_PENDULUM_2]
    out[OUT_WHEEL_SPEED] = state[S_WHEEL_2]
    out[OUT_BIAS] = state[S_BIAS]
