"""Flywheel sizing (seed §2, docs/design.md §3): the largest recoverable tilt versus wheel diameter.

The pendulum rests at θ = −θ0 with the wheel at rest; the motor gets full
voltage U = −U_max (back-EMF kept, inductance neglected). For each diameter the
study finds the largest θ0 from which θ reaches 0, by two methods that must
agree: the semi-analytic eigen-decomposition of the linearised plant
(:mod:`.linear`) and simulation of the nonlinear eq. (1) with bisection
(:mod:`.nonlinear`). :mod:`.reference` answers the same question with scipy's
``solve_ivp``, for tests and the benchmark. The stopping rule and its proof are
in ``docs/sizing.md``.
"""

from rwp_twin.sizing.linear import (
    LinearSizing,
    linear_max_tilt,
    voltage_mode_eigenvalues,
    voltage_mode_matrices,
)
from rwp_twin.sizing.nonlinear import (
    DEFAULT_TOLERANCE,
    FAILURE,
    SUCCESS,
    UNDECIDED,
    NonlinearSizing,
    nonlinear_max_tilt,
    trajectory_outcome,
)
from rwp_twin.sizing.study import METHODS, Optimum, SizingStudy, size_flywheel
from rwp_twin.sizing.sweep import FlywheelSweep, flywheel_sweep

__all__ = [
    "DEFAULT_TOLERANCE",
    "FAILURE",
    "METHODS",
    "SUCCESS",
    "UNDECIDED",
    "FlywheelSweep",
    "LinearSizing",
    "NonlinearSizing",
    "Optimum",
    "SizingStudy",
    "flywheel_sweep",
    "linear_max_tilt",
    "nonlinear_max_tilt",
    "size_flywheel",
    "trajectory_outcome",
    "voltage_mode_eigenvalues",
    "voltage_mode_matrices",
]
