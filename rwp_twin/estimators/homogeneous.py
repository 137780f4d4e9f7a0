"""Homogeneous differentiator (HOMD) of any order n: validation and the generic object.

The math and both discretisations are in :mod:`rwp_twin.estimators.homd_kernels`.
Gains are validated here: α ∈ ((n−1)/n, 1) and pⁿ + k_1 pⁿ⁻¹ + … + k_n Hurwitz.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from rwp_twin.checks import MAX_GAIN
from rwp_twin.errors import UserError
from rwp_twin.estimators.homd_kernels import homd_step
from rwp_twin.estimators.layout import SCHEMES

# --- validation ---------------------------------------------------------------


def as_number(value: object, where: str) -> float:
    """``value`` as a float, or a UserError naming ``where`` (NaN passes; callers check range)."""
    if isinstance(value, bool):
        raise UserError(f"{where}: expected a number, got {value!r}")
    try:
        return float(value)  # type: ignore[arg-type]  # anything float() refuses is reported
    except (TypeError, ValueError):
        raise UserError(f"{where}: expected a number, got {value!r}") from None


def homd_exponents(order: int, alpha: float) -> np.ndarray:
    """α_i = i·α − (i − 1), i = 1..n."""
    i = np.arange(1, order + 1, dtype=float)
    return i * alpha - (i - 1.0)


def check_alpha(alpha: float, order: int, where: str = "HOMD") -> float:
    """``alpha`` as a float if it lies in ((n−1)/n, 1); else a UserError."""
    alpha = as_number(alpha, f"{where}: alpha")
    low = (order - 1) / order
    if not (math.isfinite(alpha) and low < alpha < 1.0):
        raise UserError(
            f"{where}: alpha must lie in ({low:.6g}, 1) for order {order}, got {alpha!r}"
        )
    return alpha


def check_hurwitz_gains(gains: Sequence[float], order: int, where: str = "HOMD") -> np.ndarray:
    """``gains`` as an array if pⁿ + k_1 pⁿ⁻¹ + … + k_n is Hurwitz; else a UserError."""
    try:
        k = np.asarray(gains, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise UserError(f"{where}: gains must be {order} numbers, got {gains!r}") from None
    if k.shape[0] != order:
        raise UserError(f"{where}: expected {order} gains for order {order}, got {k.shape[0]}")
    if not np.all(np.isfinite(k)):
        raise UserError(f"{where}: gains must be finite, got {tuple(k.tolist())}")
    if np.any(np.abs(k) > MAX_GAIN):
        raise UserError(
            f"{where}: gains {tuple(k.tolist())} exceed {MAX_GAIN:g} (they overflow the "
            "differentiator's state to NaN)"
        )
    roots = np.roots(np.concatenate(([1.0], k)))
    # Positive coefficients are necessary for Hurwitz; checking them first also
    # keeps a root at exactly 0 (k_n = 0) from hiding behind round-off.
    if np.any(k <= 0) or np.any(roots.real >= 0):
        worst = roots[np.argmax(roots.real)] if roots.size else 0.0
        raise UserError(
            f"{where}: gains {tuple(k.tolist())} do not make p^{order} + k1 p^{order - 1} + ... "
            f"Hurwitz (root {complex(worst):.4g} has real part >= 0)"
        )
    return k


def check_scheme(name: str, where: str = "HOMD") -> float:
    """The scheme code for ``euler`` or ``implicit``; else a UserError."""
    try:
        return SCHEMES[name]
    except KeyError:
        raise UserError(
            f"{where}: unknown discretization {name!r} (expected one of {', '.join(SCHEMES)})"
        ) from None


def check_sample_time(dt: float, where: str) -> float:
    """``dt`` as a float if finite and positive; else a UserError."""
    dt = as_number(dt, f"{where}: dt")
    if not (math.isfinite(dt) and dt > 0):
        raise UserError(f"{where}: sample time dt must be positive and finite, got {dt!r}")
    return dt


ModelPart = Callable[[float, float], Sequence[float]]
"""f(y, u) → (f_1, …, f_n): the known part of the chain's dynamics."""


class HomogeneousDifferentiator:
    """n-th order HOMD of one scalar signal, stepped once per sample of ``dt`` seconds.

    ``model`` is the optional known part f(y, u) (None: a pure differentiator).
    The estimate x̂ = (x̂_1, …, x̂_n) approximates (y, ẏ − f_1, …) — for f = 0,
    the signal and its first n − 1 derivatives in units of y per sᶦ.
    """

    def __init__(
        self,
        dt: float,
        order: int = 2,
        alpha: float = 0.75,
        gains: Sequence[float] | None = None,
        model: ModelPart | None = None,
        discretization: str = "implicit",
    ) -> None:
        if isinstance(order, bool) or not isinstance(order, int) or order < 1:
            raise UserError(f"HOMD: order must be a whole number >= 1, got {order!r}")
        if gains is None:
            if order != 2:
                raise UserError(
                    f"HOMD: give gains for order {order} (the note's (7, 12) is for order 2)"
                )
            gains = (7.0, 12.0)
        self.dt = check_sample_time(dt, "HOMD")
        self.order = order
        self.alpha = check_alpha(alpha, order)
        self.gains = check_hurwitz_gains(gains, order)
        self.exponents = homd_exponents(order, self.alpha)
        self.scheme = check_scheme(discretization)
        self.model = model
        self._model_start = np.zeros(order)
        self._model_end = np.zeros(order)
        self._previous_y = 0.0
        self.estimate = np.zeros(order)
        """x̂ after the last step."""

    def reset(self, y: float, derivatives: Sequence[float] | None = None) -> None:
        """Start at x̂_1 = ``y`` and x̂_2..n = ``derivatives`` (default zeros)."""
        self.estimate[:] = 0.0
        self.estimate[0] = y
        if derivatives is not None:
            self.estimate[1:] = np.asarray(derivatives, dtype=float)
        self._previous_y = float(y)

    def step(self, y: float, u: float = 0.0, dt: float | None = None) -> np.ndarray:
        """One sample ending with measurement ``y``, input ``u`` held over it; a copy of x̂.

        ``dt`` [s]: the measured length of the sample (default: the nominal ``self.dt``).
        """
        if self.model is not None:
            self._model_start[:] = self._evaluate(self._previous_y, u)
            self._model_end[:] = self._evaluate(y, u)
        homd_step(
            self.estimate,
            self.gains,
            self.exponents,
            self._model_start,
            self._model_end,
            y,
            self.dt if dt is None else float(dt),
            self.scheme,
        )
        self._previous_y = float(y)
        return self.estimate.copy()

    def _evaluate(self, y: float, u: float) -> np.ndarray:
        assert self.model is not None  # called only with a model part
        values = np.asarray(self.model(y, u), dtype=float)
        if values.shape != (self.order,):
            raise UserError(
                f"HOMD: model must return {self.order} values, got shape {values.shape}"
            )
        return values
