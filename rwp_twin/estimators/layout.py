"""Array layouts shared by every estimator kernel, the dispatcher and the closed loop.

One preallocated ``state`` array of :data:`STATE_SIZE` and one ``est_params``
array of :data:`PARAM_SIZE` fit every estimator, so the loop can switch the
estimator at run time without allocating. The indices below are module-level
integers that numba freezes into the compiled kernels.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

ESTIMATE_SIZE = 4
"""Length of the estimate vector ``out`` written by every step."""
OUT_THETA = 0
"""out[0]: θ̂, estimate of the true pendulum angle [rad] (bias removed when estimated)."""
OUT_THETA_DOT = 1
"""out[1]: estimate of θ̇ [rad/s]."""
OUT_WHEEL_SPEED = 2
"""out[2]: estimate of θ̇_r, wheel speed relative to the pendulum [rad/s]."""
OUT_BIAS = 3
"""out[3]: d̂, estimate of the pendulum encoder bias [rad]; NaN when not estimated."""

KIND_TRUE = 0
KIND_HOMD = 1
KIND_HOMD_BIAS = 2
KIND_CONSTANT_GAIN = 3
KIND_CANONICAL = 4
KIND_REDUCED = 5
KIND_FINITE_DIFFERENCE = 6

ESTIMATOR_NAMES = {
    "true": KIND_TRUE,
    "homd": KIND_HOMD,
    "homd-bias": KIND_HOMD_BIAS,
    "constant-gain": KIND_CONSTANT_GAIN,
    "canonical": KIND_CANONICAL,
    "reduced": KIND_REDUCED,
    "finite-difference": KIND_FINITE_DIFFERENCE,
}
"""CLI name (``--estimator``) → integer kind."""

BIAS_KINDS = (KIND_HOMD_BIAS, KIND_CONSTANT_GAIN, KIND_CANONICAL, KIND_REDUCED)
"""Kinds whose out[3] carries a bias estimate."""



class EstimatorBlock(NamedTuple):
    """An estimator as the compiled loop sees it: its kind, state and parameters."""

    kind: int
    """KIND_*."""
    state: np.ndarray
    """float64, length :data:`STATE_SIZE`; indices S_*."""
    params: np.ndarray
    """float64, length :data:`PARAM_SIZE`; indices P_*."""


# --- state vector -------------------------------------------------------------
STATE_SIZE = 8
S_PENDULUM_1 = 0
"""Pendulum position estimate: x̂1 of the HOMD, or θ̂ of a bias observer [rad]."""
S_PENDULUM_2 = 1
"""Pendulum velocity estimate x̂2 [rad/s]."""
S_BIAS = 2
"""Bias estimate d̂ [rad]."""
S_WHEEL_1 = 3
"""Wheel HOMD position estimate [rad]."""
S_WHEEL_2 = 4
"""Wheel HOMD velocity estimate [rad/s]."""
S_PREVIOUS_THETA = 5
"""Last measured pendulum angle (finite difference) [rad]."""
S_PREVIOUS_WHEEL = 6
"""Last measured wheel angle (finite difference) [rad]."""

# --- parameter vector -----------------------------------------------------------
PARAM_SIZE = 31
P_A1 = 0
"""a1 = ml·g/J [1/s²]."""
P_B1 = 1
"""b1 = −k/J [rad/(s²·A)]."""
P_B2 = 2
"""b2 = (J + J_r)·k/(J·J_r) [rad/(s²·A)]."""
P_SCHEME = 3
"""Discretisation of the differentiators: SCHEME_EULER or SCHEME_IMPLICIT."""
P_MAX_SUBSTEP = 4
"""Largest integration sub-step of the linear bias observers [s]."""
P_PENDULUM_ALPHA = 5
P_PENDULUM_K1 = 6
P_PENDULUM_K2 = 7
P_WHEEL_ALPHA = 8
P_WHEEL_K1 = 9
P_WHEEL_K2 = 10
# Slots 11-14 hold each kind's own gains. One name per meaning: a kind reads
# only its own names, so the slots may be shared between kinds.
P_HOMD_BIAS_L = 11
"""``homd-bias``: bias injection gain L (< 0), d̂' = −L·k2·⌈e_p⌋^(2α−1)."""
P_REDUCED_L0 = 11
"""``reduced``: L0 > 0 of the switching gain L(q) = −L0·sign(cos q)."""
P_OBSERVER_L1, P_OBSERVER_L2, P_OBSERVER_L3 = 11, 12, 13
"""``constant-gain``: the injection L = (l1, l2, l3)."""
P_CANONICAL_C0, P_CANONICAL_C1, P_CANONICAL_C2 = 11, 12, 13
"""``canonical``: the error polynomial s³ + c2·s² + c1·s + c0."""
P_CANONICAL_COS_GUARD = 14
"""``canonical``: ε, the smallest |cos q| the gains are computed with."""
P_PENDULUM_CUTOFF, P_WHEEL_CUTOFF = 11, 12
"""``finite-difference``: low-pass cut-offs ω_c [rad/s]."""
P_BIAS_FROZEN = 15
"""Set by the loop, not by a kind: nonzero holds the bias estimate d̂ (its injection is
stable only near upright, docs/design.md §4), so the controller's mode decides when it learns.
The position and velocity estimates run on as ever."""

P_FRICTION = 16
"""Nonzero: the model parts carry the joints' friction laws (:mod:`rwp_twin.estimators.friction`);
0 (a rig without friction beyond none at all) skips them, so such an estimator is what it
was before friction entered its model part."""
P_INV_J = 17
"""1/J [1/(kg·m²)]: pendulum plus rotor mass about the pivot."""
P_INV_JR = 18
"""1/J_r [1/(kg·m²)]: the rotor."""
P_FRICTION_PENDULUM = 19
"""Start of the pivot's friction law block (``rwp_twin.plant.friction``, LAW_SIZE slots,
torques [N·m]), the plant's own."""
P_FRICTION_WHEEL = 25
"""Start of the rotor bearing's friction law block (LAW_SIZE slots, torques [N·m])."""

SCHEME_EULER = 0.0
"""Explicit Euler: the correction uses the error before the step."""
SCHEME_IMPLICIT = 1.0
"""Implicit: the correction uses the error after the step (solved per sample)."""
SCHEMES = {"euler": SCHEME_EULER, "implicit": SCHEME_IMPLICIT}
"""Name (``discretization=``) → code stored at P_SCHEME."""


@njit(cache=True)
def write_estimate(
    out: np.ndarray, theta: float, theta_dot: float, wheel_speed: float, bias: float
) -> None:
    """Fill an estimate vector: θ̂ [rad], θ̇̂ [rad/s], θ̇_r̂ [rad/s], d̂ [rad] (NaN if not made)."""
    out[OUT_THETA] = theta
    out[OUT_THETA_DOT] = theta_dot
    out[OUT_WHEEL_SPEED] = wheel_speed
    out[OUT_BIAS] = bias
