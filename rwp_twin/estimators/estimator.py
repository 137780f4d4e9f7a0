"""Typed, validated estimator objects over the compiled kernels.

Each class checks its gains, packs them into the flat ``params_array()`` that
the kernels (and the closed loop) take, and offers ``reset``/``step`` for
tests and scripts. All quantities are SI: angles [rad], speeds [rad/s],
current [A], sample time [s].
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from rwp_twin.checks import MAX_GAIN
from rwp_twin.errors import UserError
from rwp_twin.estimators.bias_observer import error_matrix, max_substep_for
from rwp_twin.estimators.dispatch import estimator_reset, estimator_step
from rwp_twin.estimators.friction import fill_friction
from rwp_twin.estimators.homogeneous import (
    as_number,
    check_alpha,
    check_hurwitz_gains,
    check_sample_time,
    check_scheme,
)
from rwp_twin.estimators.layout import (
    ESTIMATE_SIZE,
    KIND_CANONICAL,
    KIND_CONSTANT_GAIN,
    KIND_FINITE_DIFFERENCE,
    KIND_HOMD,
    KIND_HOMD_BIAS,
    KIND_REDUCED,
    KIND_TRUE,
    P_A1,
    P_B1,
    P_B2,
    P_CANONICAL_C0,
    P_CANONICAL_C1,
    P_CANONICAL_C2,
    P_CANONICAL_COS_GUARD,
    P_HOMD_BIAS_L,
    P_MAX_SUBSTEP,
    P_OBSERVER_L1,
    P_OBSERVER_L2,
    P_OBSERVER_L3,
    P_PENDULUM_ALPHA,
    P_PENDULUM_CUTOFF,
    P_PENDULUM_K1,
    P_PENDULUM_K2,
    P_REDUCED_L0,
    P_SCHEME,
    P_WHEEL_ALPHA,
    P_WHEEL_CUTOFF,
    P_WHEEL_K1,
    P_WHEEL_K2,
    PARAM_SIZE,
    STATE_SIZE,
)
from rwp_twin.params import Params
from rwp_twin.plant.simulated import friction_laws

NOTE_ALPHA = 0.75
"""α of the note's differentiators (seed §4.2)."""
NOTE_GAINS = (7.0, 12.0)
"""k of the note's differentiators: estimates converge in about 1 s."""


class Estimator:
    """Base of every estimator: a kind, a packed parameter array, a state and a sample time."""

    kind: int = KIND_TRUE
    name: str = "true"

    def __init__(self, params: Params, dt: float) -> None:
        self.dt = check_sample_time(dt, self.name)
        self._params = np.zeros(PARAM_SIZE)
        self._params[P_A1] = params.a1
        self._params[P_B1] = params.b1
        self._params[P_B2] = params.b2
        # The plant's own friction laws in the known model part (estimators/friction.py).
        fill_friction(self._params, *friction_laws(params), params.J, params.rotor_inertia)
        self.state = np.zeros(STATE_SIZE)
        self.out = np.full(ESTIMATE_SIZE, math.nan)
        """(θ̂, θ̇̂, θ̇_r̂, d̂) after the last step; NaN where not estimated."""

    def params_array(self) -> np.ndarray:
        """A copy of the flat parameter vector the kernels take (layout in ``layout.py``)."""
        return self._params.copy()

    def reset(self, y_theta: float, y_wheel: float) -> None:
        """Start from the first measured angles [rad]."""
        self.out[:] = math.nan
        estimator_reset(self.kind, self.state, self._params, float(y_theta), float(y_wheel))

    def step(
        self, y_theta: float, y_wheel: float, current: float, dt: float | None = None
    ) -> np.ndarray:
        """One sample: measured angles [rad], current applied over it [A] → a copy of ``out``.

        ``dt`` [s] is the measured time since the previous sample (default: the nominal
        ``self.dt``); every kernel integrates whatever it is given (docs/simulation.md).
        """
        estimator_step(
            self.kind,
            self.state,
            self._params,
            float(y_theta),
            float(y_wheel),
            float(current),
            self.dt if dt is None else float(dt),
            self.out,
        )
        return self.out.copy()

    def _set_differentiator(self, prefix: str, alpha: float, gains: Sequence[float]) -> None:
        where = f"{self.name}: {prefix} HOMD"
        k = check_hurwitz_gains(gains, 2, where)
        slots = {
            "pendulum": (P_PENDULUM_ALPHA, P_PENDULUM_K1, P_PENDULUM_K2),
            "wheel": (P_WHEEL_ALPHA, P_WHEEL_K1, P_WHEEL_K2),
        }[prefix]
        self._params[slots[0]] = check_alpha(alpha, 2, where)
        self._params[slots[1]], self._params[slots[2]] = k

    def _set_scheme(self, discretization: str) -> None:
        self._params[P_SCHEME] = check_scheme(discretization, self.name)


class TrueStateEstimator(Estimator):
    """Kind ``true``: no estimation; the closed loop feeds the controller the true state.

    ``step`` leaves ``out`` at NaN: nothing is estimated from the measurements.
    """


class HomdEstimator(Estimator):
    """Kind ``homd``: a 2nd-order HOMD for the pendulum and one for the wheel (seed §4.2)."""

    kind = KIND_HOMD
    name = "homd"

    def __init__(
        self,
        params: Params,
        dt: float,
        alpha: float = NOTE_ALPHA,
        gains: Sequence[float] = NOTE_GAINS,
        wheel_alpha: float = NOTE_ALPHA,
        wheel_gains: Sequence[float] = NOTE_GAINS,
        discretization: str = "implicit",
    ) -> None:
        super().__init__(params, dt)
        self._set_differentiator("pendulum", alpha, gains)
        self._set_differentiator("wheel", wheel_alpha, wheel_gains)
        self._set_scheme(discretization)


class HomdBiasObserver(HomdEstimator):
    """Kind ``homd-bias``: HOMD with bias estimation, d̂' = −L·sign(cos q)·k2·⌈e_p⌋^(2α−1);
    L < 0 (the sign makes it valid hanging as well as upright: homd_bias.py)."""

    kind = KIND_HOMD_BIAS
    name = "homd-bias"

    def __init__(
        self,
        params: Params,
        dt: float,
        bias_gain: float = -0.033,
        alpha: float = NOTE_ALPHA,
        gains: Sequence[float] = NOTE_GAINS,
        wheel_alpha: float = NOTE_ALPHA,
        wheel_gains: Sequence[float] = NOTE_GAINS,
        discretization: str = "implicit",
    ) -> None:
        super().__init__(params, dt, alpha, gains, wheel_alpha, wheel_gains, discretization)
        bias_gain = as_number(bias_gain, f"{self.name}: bias_gain")
        if not (math.isfinite(bias_gain) and -MAX_GAIN <= bias_gain < 0):
            raise UserError(
                f"{self.name}: bias_gain L must be negative (the error polynomial's constant "
                f"term is -a1*L*k2) and at least -{MAX_GAIN:g}, got {bias_gain!r}"
            )
        self._params[P_HOMD_BIAS_L] = bias_gain


class ReducedOrderBiasObserver(HomdEstimator):
    """Kind ``reduced``: d̂ = L·(x_2 + z) with L(q) = −L0·sign(cos q), velocity from the HOMD."""

    kind = KIND_REDUCED
    name = "reduced"

    def __init__(
        self,
        params: Params,
        dt: float,
        bias_gain: float = 0.033,
        alpha: float = NOTE_ALPHA,
        gains: Sequence[float] = NOTE_GAINS,
        wheel_alpha: float = NOTE_ALPHA,
        wheel_gains: Sequence[float] = NOTE_GAINS,
        discretization: str = "implicit",
    ) -> None:
        super().__init__(params, dt, alpha, gains, wheel_alpha, wheel_gains, discretization)
        bias_gain = as_number(bias_gain, f"{self.name}: bias_gain")
        if not (math.isfinite(bias_gain) and 0 < bias_gain <= MAX_GAIN):
            raise UserError(
                f"{self.name}: bias_gain L0 must be positive and at most {MAX_GAIN:g} "
                "(L = -L0*sign(cos q)), "
                f"got {bias_gain!r}"
            )
        self._params[P_REDUCED_L0] = bias_gain


class ConstantGainBiasObserver(Estimator):
    """Kind ``constant-gain``: bias observer with injection L = (l1, l2, l3·sign(cos q)): the
    note's constant L in the upper half-plane, l3 mirrored below it (bias_observer.py)."""

    kind = KIND_CONSTANT_GAIN
    name = "constant-gain"

    def __init__(
        self,
        params: Params,
        dt: float,
        observer_gains: Sequence[float] = (546.0, 1100.0, -508.0),
        wheel_alpha: float = NOTE_ALPHA,
        wheel_gains: Sequence[float] = NOTE_GAINS,
        discretization: str = "implicit",
    ) -> None:
        super().__init__(params, dt)
        gains = _finite_vector(observer_gains, 3, f"{self.name}: observer_gains")
        upright = error_matrix(params.a1, 1.0, gains)
        worst = np.max(np.linalg.eigvals(upright).real)
        if worst >= 0:
            raise UserError(
                f"{self.name}: observer_gains {tuple(gains.tolist())} are unstable at upright "
                f"(error eigenvalue with real part {worst:.4g} >= 0)"
            )
        self._params[[P_OBSERVER_L1, P_OBSERVER_L2, P_OBSERVER_L3]] = gains
        # Below the horizontal the kernel injects l3·sign(cos q) (bias_observer.py), so
        # the sub-step covers both halves with the gains each one uses.
        flipped = gains * np.array([1.0, 1.0, -1.0])
        cosines = np.linspace(-1.0, 1.0, 41)
        self._params[P_MAX_SUBSTEP] = max_substep_for(
            [error_matrix(params.a1, c, gains if c >= 0 else flipped) for c in cosines]
        )
        self._set_differentiator("wheel", wheel_alpha, wheel_gains)
        self._set_scheme(discretization)


class CanonicalBiasObserver(Estimator):
    """Kind ``canonical``: injection −T⁻¹(q)·L0 placing the error poles; guarded near cos q = 0."""

    kind = KIND_CANONICAL
    name = "canonical"

    def __init__(
        self,
        params: Params,
        dt: float,
        poles: Sequence[complex] = (-10.0, -12.0, -14.0),
        cos_guard: float = 0.2,
        wheel_alpha: float = NOTE_ALPHA,
        wheel_gains: Sequence[float] = NOTE_GAINS,
        discretization: str = "implicit",
    ) -> None:
        super().__init__(params, dt)
        c2, c1, c0 = _polynomial_from_poles(poles, f"{self.name}: poles")
        cos_guard = as_number(cos_guard, f"{self.name}: cos_guard")
        if not (math.isfinite(cos_guard) and 0 < cos_guard <= 1):
            raise UserError(f"{self.name}: cos_guard must lie in (0, 1], got {cos_guard!r}")
        slots = [P_CANONICAL_C0, P_CANONICAL_C1, P_CANONICAL_C2, P_CANONICAL_COS_GUARD]
        self._params[slots] = (c0, c1, c2, cos_guard)
        a1 = params.a1
        matrices = []
        for c in np.linspace(-1.0, 1.0, 41):
            guarded = math.copysign(max(abs(c), cos_guard), c)
            ratio = c0 / (a1 * guarded)
            matrices.append(error_matrix(a1, c, np.array([ratio + c2, c1, -ratio])))
        self._params[P_MAX_SUBSTEP] = max_substep_for(matrices)
        self._set_differentiator("wheel", wheel_alpha, wheel_gains)
        self._set_scheme(discretization)


class FiniteDifferenceEstimator(Estimator):
    """Kind ``finite-difference``: backward differences through first-order low-passes."""

    kind = KIND_FINITE_DIFFERENCE
    name = "finite-difference"

    def __init__(
        self,
        params: Params,
        dt: float,
        pendulum_cutoff_hz: float = 10.0,
        wheel_cutoff_hz: float = 5.0,
    ) -> None:
        super().__init__(params, dt)
        for slot, label, value in (
            (P_PENDULUM_CUTOFF, "pendulum", pendulum_cutoff_hz),
            (P_WHEEL_CUTOFF, "wheel", wheel_cutoff_hz),
        ):
            hz = as_number(value, f"{self.name}: {label}_cutoff_hz")
            if not (math.isfinite(hz) and hz > 0):
                raise UserError(
                    f"{self.name}: {label}_cutoff_hz must be positive and finite, got {value!r}"
                )
            self._params[slot] = 2.0 * math.pi * hz


def _finite_vector(values: Sequence[float], size: int, where: str) -> np.ndarray:
    try:
        array = np.asarray(values, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise UserError(f"{where}: expected {size} finite numbers, got {values!r}") from None
    if array.shape[0] != size or not np.all(np.isfinite(array)):
        raise UserError(f"{where}: expected {size} finite numbers, got {values!r}")
    if np.any(np.abs(array) > MAX_GAIN):
        raise UserError(f"{where}: each must be at most {MAX_GAIN:g} in magnitude, got {values!r}")
    return array


def _polynomial_from_poles(poles: Sequence[complex], where: str) -> tuple[float, float, float]:
    """(c2, c1, c0) of (s − p1)(s − p2)(s − p3) for stable poles closed under conjugation."""
    try:
        roots = np.asarray(poles, dtype=complex).reshape(-1)
    except (TypeError, ValueError):
        raise UserError(f"{where}: expected 3 finite poles, got {poles!r}") from None
    if roots.shape[0] != 3 or not np.all(np.isfinite(roots)):
        raise UserError(f"{where}: expected 3 finite poles, got {poles!r}")
    if np.any(roots.real >= 0):
        raise UserError(f"{where}: every pole needs a negative real part, got {poles!r}")
    coefficients = np.poly(roots)
    if np.max(np.abs(coefficients.imag)) > 1e-9 * np.max(np.abs(coefficients)):
        raise UserError(f"{where}: complex poles must come in conjugate pairs, got {poles!r}")
    _, c2, c1, c0 = coefficients.real
    return float(c2), float(c1), float(c0)
