"""Per-run figures of a closed-loop trajectory: settling, estimator convergence, wheel, current.

Definitions (t counted from the start of the run):

- *settling time*: the first sample time after which |θ| ≤ ``settle_tolerance``
  for the rest of the run (so, to one sample, the last time |θ| exceeded it);
  0 if it never did, ``None`` if |θ| is still outside at the last sample.
- *convergence time* of an estimated quantity: the same rule applied to the
  estimation error (θ̂ − θ, θ̇̂ − θ̇, θ̇_r̂ − θ̇_r, d̂ − δ) with that quantity's
  tolerance. Quantities the estimator does not make are absent.
- *steady wheel speed*: the mean of θ̇_r over the last ``steady_window``
  seconds (the whole run if shorter).
- *RMS current*: the root mean square of the current that flowed, whole run.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from rwp_twin.estimators import KIND_TRUE
from rwp_twin.sim.runner import Trajectory

ESTIMATED_QUANTITIES = ("theta", "theta_dot", "wheel_speed", "bias")
"""Names of the estimate columns, in the order of the estimate vector."""


@dataclass(frozen=True)
class Tolerances:
    """Bands for the settling and convergence times (SI units)."""

    settle_theta: float = 0.01
    """|θ| band of the settling time [rad] (0.57°)."""
    theta: float = 1e-3
    """|θ̂ − θ| band [rad]: under two counts of a 10 000-count encoder."""
    theta_dot: float = 0.02
    """|θ̇̂ − θ̇| band [rad/s]."""
    wheel_speed: float = 0.5
    """|θ̇_r̂ − θ̇_r| band [rad/s]; a 48-count motor encoder resolves only 0.13 rad."""
    bias_relative: float = 0.01
    """|d̂ − δ| band as a fraction of |δ| (the 1% target) ..."""
    bias_floor: float = 1e-4
    """... but never tighter than this [rad] (for δ = 0)."""
    steady_window: float = 1.0
    """Averaging window of the steady wheel speed [s]."""

    def band(self, quantity: str, bias: float) -> float:
        """The error band of one of :data:`ESTIMATED_QUANTITIES`."""
        if quantity == "bias":
            return max(self.bias_relative * abs(bias), self.bias_floor)
        return float(getattr(self, quantity))


@dataclass(frozen=True)
class LoopMetrics:
    """Figures of one run; times in s from the start, ``None`` = not reached."""

    settling_time: float | None
    max_abs_theta: float
    """Largest |θ| of the run [rad]."""
    steady_wheel_speed: float
    """Mean θ̇_r over the last window [rad/s]."""
    rms_current: float
    """[A]."""
    convergence_time: dict[str, float | None] = field(default_factory=dict)
    """Per estimated quantity (keys from :data:`ESTIMATED_QUANTITIES`)."""
    final_estimate_error: dict[str, float] = field(default_factory=dict)
    """Estimation error at the last sample, per estimated quantity."""

    def to_dict(self) -> dict[str, Any]:
        """Plain data for JSON."""
        return asdict(self)


def time_within(t: np.ndarray, values: np.ndarray, band: float) -> float | None:
    """First time (from t[0]) after which |values| ≤ band for good; None if not at the end.

    A NaN counts as outside the band.
    """
    outside = ~(np.abs(values) <= band)
    if not outside.any():
        return 0.0
    last = int(np.flatnonzero(outside)[-1])
    if last == len(t) - 1:
        return None
    return float(t[last + 1] - t[0])


def estimation_errors(trajectory: Trajectory) -> dict[str, np.ndarray]:
    """Error series of each quantity the estimator makes (none for the ``true`` kind)."""
    if trajectory.estimator_kind == KIND_TRUE:
        return {}
    truth = (
        trajectory.theta,
        trajectory.theta_dot,
        trajectory.wheel_speed,
        np.full(len(trajectory.t), trajectory.bias),
    )
    errors = {}
    for column, (name, true) in enumerate(zip(ESTIMATED_QUANTITIES, truth, strict=True)):
        estimate = trajectory.estimate[:, column]
        if np.isfinite(estimate).any():
            errors[name] = estimate - true
    return errors


def loop_metrics(trajectory: Trajectory, tolerances: Tolerances | None = None) -> LoopMetrics:
    """The figures of the module docstring for one run."""
    tol = tolerances or Tolerances()
    t = trajectory.t
    window = t >= t[-1] - tol.steady_window + 0.5 * trajectory.dt if len(t) > 1 else t == t
    convergence: dict[str, float | None] = {}
    final: dict[str, float] = {}
    for name, error in estimation_errors(trajectory).items():
        convergence[name] = time_within(t, error, tol.band(name, trajectory.bias))
        final[name] = float(error[-1])
    return LoopMetrics(
        settling_time=time_within(t, trajectory.theta, tol.settle_theta),
        max_abs_theta=float(np.max(np.abs(trajectory.theta))),
        steady_wheel_speed=float(np.mean(trajectory.wheel_speed[window])),
        rms_current=float(math.sqrt(np.mean(trajectory.current**2))),
        convergence_time=convergence,
        final_estimate_error=final,
    )
