"""Checks on values typed or dragged in the dashboard (viser clamps and checks nothing).

Each check returns the accepted value in SI units or raises
:class:`~rwp_twin.errors.UserError` with one line saying which input, what was
wrong and what would be accepted. Checks that need the model say so in terms of
the math (a gain vector that does not stabilise the linearised plant is
rejected with its unstable eigenvalue). The estimators' own checks (α, Hurwitz
gains, the sign of L) run where they are built (``rwp_twin.estimators``) and
the LQR's in ``rwp_twin.controller``; they are not repeated here.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from rwp_twin.errors import UserError
from rwp_twin.model import linearize_current
from rwp_twin.params import Params


def _fmt(value: float) -> str:
    return f"{value:.6g}"


def finite_number(label: str, value: Any) -> float:
    """``value`` as a finite float, else a UserError naming ``label``."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        raise UserError(f"{label}: expected a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise UserError(f"{label}: must be finite, got {value!r}")
    return value


def in_range(
    label: str,
    value: Any,
    low: float,
    high: float,
    unit: str = "",
    *,
    low_open: bool = False,
    high_open: bool = False,
) -> float:
    """A finite number in [low, high] (an open end excludes its bound)."""
    number = finite_number(label, value)
    below = number <= low if low_open else number < low
    above = number >= high if high_open else number > high
    if below or above:
        unit_text = f" {unit}" if unit else ""
        left, right = "(" if low_open else "[", ")" if high_open else "]"
        raise UserError(
            f"{label}: {_fmt(number)}{unit_text} is outside "
            f"{left}{_fmt(low)}, {_fmt(high)}{right}{unit_text}"
        )
    return number


def whole_number(label: str, value: Any, low: int, high: int) -> int:
    """An integer in [low, high]; a float with a fractional part is rejected."""
    number = finite_number(label, value)
    if not number.is_integer():
        raise UserError(f"{label}: must be a whole number, got {_fmt(number)}")
    if not low <= number <= high:  # every digit shown: 16777217 is not 1.67772e+07
        raise UserError(f"{label}: {int(number)} is outside [{low}, {high}]")
    return int(number)


def choice(label: str, value: Any, options: Sequence[str]) -> str:
    """One of ``options``."""
    if value not in options:
        raise UserError(f"{label}: {value!r} is not one of {', '.join(options)}")
    return str(value)


def closed_loop_eigenvalues(params: Params, gains: Sequence[float]) -> np.ndarray:
    """Eigenvalues of A − B·K of the current-input linearisation [1/s]."""
    a, b = linearize_current(params)
    k = np.asarray(gains, dtype=float).reshape(1, 3)
    return np.linalg.eigvals(a - b.reshape(3, 1) @ k)


def stabilising_gains(params: Params, gains: Sequence[float]) -> tuple[float, float, float]:
    """K = (k1, k2, k3) [A/rad, A·s/rad, A·s/rad] if A − B·K is Hurwitz, else a UserError."""
    k = tuple(finite_number(f"K[{i + 1}]", g) for i, g in enumerate(gains))
    if len(k) != 3:
        raise UserError(f"K: expected 3 gains (θ, θ̇, θ̇r), got {len(k)}")
    worst = max(closed_loop_eigenvalues(params, k), key=lambda e: e.real)
    if worst.real >= 0:
        raise UserError(
            f"K = ({', '.join(_fmt(g) for g in k)}): does not stabilise the linearised plant "
            f"(closed-loop eigenvalue {worst.real:.3g}{worst.imag:+.3g}j has real part ≥ 0)"
        )
    return k  # type: ignore[return-value]
