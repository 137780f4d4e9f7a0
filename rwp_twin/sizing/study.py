"""A sizing study: one parameter set, a list of diameters, one or both methods, the optimum."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from rwp_twin.errors import UserError
from rwp_twin.params import Params
from rwp_twin.sizing.linear import LinearSizing, linear_max_tilt
from rwp_twin.sizing.nonlinear import DEFAULT_TOLERANCE, NonlinearSizing, nonlinear_max_tilt
from rwp_twin.sizing.sweep import FlywheelSweep, flywheel_sweep

METHODS = ("linear", "nonlinear")
"""The two methods; the nonlinear one is the ground truth when both ran."""


@dataclass(frozen=True)
class Optimum:
    """The best swept diameter of one method."""

    method: str
    """"linear" or "nonlinear"."""
    diameter: float
    """D with the largest recoverable tilt [m]."""
    theta: float
    """That tilt θ0 [rad]."""


@dataclass(frozen=True)
class SizingStudy:
    """Largest recoverable tilt versus flywheel diameter by the methods that ran."""

    sweep: FlywheelSweep
    linear: LinearSizing | None
    nonlinear: NonlinearSizing | None

    @property
    def diameters(self) -> np.ndarray:
        """Swept diameters [m]."""
        return self.sweep.diameters

    def curves(self) -> dict[str, np.ndarray]:
        """θ0 [rad] per diameter by method name, only for the methods that ran."""
        out = {}
        if self.linear is not None:
            out["linear"] = self.linear.theta
        if self.nonlinear is not None:
            out["nonlinear"] = self.nonlinear.theta
        return out

    def optimum(self, method: str | None = None) -> Optimum:
        """The best diameter by ``method``; by default nonlinear if it ran, else linear.

        The optimum is the best swept point (no interpolation between points).
        """
        curves = self.curves()
        if method is None:
            method = "nonlinear" if "nonlinear" in curves else "linear"
        theta = curves[method]
        if np.all(np.isnan(theta)):
            raise UserError(f"{method} sizing found no recoverable tilt at any diameter")
        best = int(np.nanargmax(theta))
        return Optimum(method, float(self.diameters[best]), float(theta[best]))

    def rows(self) -> list[dict[str, float]]:
        """One dict per diameter: ``diameter`` [m] and ``theta_<method>`` [rad]."""
        curves = self.curves()
        return [
            {"diameter": float(d), **{f"theta_{m}": float(c[i]) for m, c in curves.items()}}
            for i, d in enumerate(self.diameters)
        ]


def size_flywheel(
    params: Params,
    diameters: np.ndarray,
    methods: Sequence[str] = METHODS,
    source: str = "<parameters>",
    tolerance: float = DEFAULT_TOLERANCE,
    on_progress: Callable[[int], None] | None = None,
) -> SizingStudy:
    """Run ``methods`` over ``diameters`` [m] for ``params`` (``source`` names it in errors).

    ``tolerance`` is the nonlinear bisection tolerance [rad]; ``on_progress`` is
    passed to :func:`nonlinear_max_tilt`.
    """
    unknown = sorted(set(methods) - set(METHODS))
    if unknown or not methods:
        raise UserError(f"method: expected linear, nonlinear or both, got {list(methods)!r}")
    sweep = flywheel_sweep(params, diameters, source)
    linear = linear_max_tilt(sweep) if "linear" in methods else None
    nonlinear = (
        nonlinear_max_tilt(sweep, tolerance, on_progress=on_progress)
        if "nonlinear" in methods
        else None
    )
    return SizingStudy(sweep, linear, nonlinear)
