"""Swing-up trials: when did a run balance, and a Monte Carlo of the whole swing-up.

*Balanced* (issue 10's target): |θ| < ``band`` (θ wrapped into (−π, π], a
pendulum that went over the top is upright too) and staying there for ``hold``
seconds. A run of ``within + hold`` seconds is a success when it balanced from
a time ≤ ``within`` on and stayed balanced to the end (stricter than the
target, which a later fall would still meet).

The Monte Carlo (:func:`swing_up_monte_carlo`) runs the batch simulator
(:func:`rwp_twin.sim.batch.run_batch`, the very kernels of the real-time loop) from
hanging at rest: each scenario's plant has every physical parameter off the
nominal one by a factor drawn uniformly in [1 − spread, 1 + spread] (pendulum
mass, centre-of-mass distance and inertia; flywheel distance, mass and inertia
or diameter; torque constant), while the estimator and the controller are
designed on the nominal model. Sensors as in the parameters (encoder
quantisation), noise σ and a measurement delay of whole samples on top.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from rwp_twin.control.lqr import ControllerConfig
from rwp_twin.estimators import make_estimator
from rwp_twin.params import Params
from rwp_twin.sim.batch import Progress, run_batch
from rwp_twin.sim.metrics import Tolerances

HANGING = math.pi - 1e-9
"""Hanging at rest [rad], just inside (−π, π] where every option accepts it."""


def wrapped(theta: np.ndarray) -> np.ndarray:
    """θ [rad] wrapped into [−π, π)."""
    return np.remainder(np.asarray(theta, dtype=float) + math.pi, 2.0 * math.pi) - math.pi


def balanced_from(t: np.ndarray, theta: np.ndarray, band: float = 0.02,
                  hold: float = 5.0) -> float | None:
    """The first time t [s] from which |θ| < band [rad] held for ``hold`` [s]; None if never.

    A sample at t counts for the interval up to the next one; the hold is judged on the
    samples' own times (not a nominal period).
    """
    inside = np.abs(wrapped(theta)) < band
    t = np.asarray(t, dtype=float)
    start = None
    for i in range(len(t)):
        if not inside[i]:
            start = None
            continue
        if start is None:
            start = i
        if t[i] - t[start] >= hold:
            return float(t[start])
    return None


def perturbed(params: Params, factors: np.ndarray) -> Params:
    """``params`` with its physical parameters multiplied by ``factors`` (7 numbers: pendulum
    mass, com distance, inertia; flywheel distance, mass, inertia (or diameter twice);
    torque constant)."""
    p, w, m = params.pendulum, params.flywheel, params.motor
    pendulum = dataclasses.replace(
        p, mass=p.mass * factors[0], com_distance=p.com_distance * factors[1],
        inertia=p.inertia * factors[2],
    )
    wheel: dict[str, Any] = {"distance": w.distance * factors[3]}
    if w.mass is not None:
        wheel["mass"] = w.mass * factors[4]
    if w.inertia is not None:
        wheel["inertia"] = w.inertia * factors[5]
    if w.mass is None and w.inertia is None and w.diameter is not None:
        wheel["diameter"] = w.diameter * factors[4]
    motor = dataclasses.replace(m, torque_constant=m.torque_constant * factors[6])
    return dataclasses.replace(
        params, pendulum=pendulum, flywheel=dataclasses.replace(w, **wheel), motor=motor
    )


@dataclass(frozen=True)
class MonteCarloResult:
    """The figures of a swing-up Monte Carlo (SI units)."""

    success: np.ndarray
    """Per run: balanced from a time ≤ ``within`` to the end (bool)."""
    balanced_at: np.ndarray
    """Per run: the time from which it stayed balanced to the end [s] (NaN: not at the end)."""
    balance_start: np.ndarray
    """Per run: when the controller last entered balance, on its clock [s] (NaN: never)."""
    max_wheel_speed: np.ndarray
    """Per run: the largest |θ̇_r| [rad/s]."""
    factors: np.ndarray
    """Per run: the 7 parameter factors of the plant (:func:`perturbed`); (runs, 0) when
    the plants were given."""
    within: float
    hold: float
    band: float

    @property
    def success_rate(self) -> float:
        """Fraction of runs balanced within ``within``."""
        return float(np.mean(self.success))

    def swing_up_times(self) -> dict[str, float]:
        """Percentiles of the balanced-from time over the successful runs [s]."""
        times = self.balanced_at[self.success]
        if times.size == 0:
            return {}
        names = ("min", "p5", "p25", "p50", "p75", "p95", "max")
        values = np.percentile(times, (0, 5, 25, 50, 75, 95, 100))
        return {k: float(v) for k, v in zip(names, values, strict=True)}

    def histogram(self, width: float = 1.0) -> dict[str, list[float]]:
        """Counts of the successful runs' balanced-from times in bins of ``width`` [s]."""
        edges = np.arange(0.0, self.within + width, width)
        counts, _ = np.histogram(self.balanced_at[self.success], bins=edges)
        return {"edges": edges.tolist(), "counts": counts.astype(float).tolist()}

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able data: the rate, the time distribution and the per-run figures."""
        return {
            "runs": int(self.success.size),
            "within": self.within,
            "hold": self.hold,
            "band": self.band,
            "success_rate": self.success_rate,
            "swing_up_time": self.swing_up_times(),
            "histogram": self.histogram(),
            "max_wheel_speed": float(np.max(self.max_wheel_speed)),
            "balanced_at": self.balanced_at.tolist(),
            "balance_start": self.balance_start.tolist(),
            "success": self.success.tolist(),
        }


def swing_up_monte_carlo(
    params: Params,
    controller: ControllerConfig,
    *,
    runs: int = 1000,
    spread: float = 0.1,
    estimator: str = "homd-bias",
    rate: float = 1000.0,
    noise: float = 1e-4,
    delay_samples: int = 1,
    within: float = 15.0,
    hold: float = 5.0,
    band: float = 0.02,
    seed: int = 0,
    progress: Progress | None = None,
    plants: Sequence[Params] | None = None,
    pendulum_sensor: str = "encoder",
) -> MonteCarloResult:
    """``runs`` swing-ups from hanging at rest with plants off the model by ±``spread``.

    ``controller`` and the estimator ``estimator`` are designed on ``params`` (the model);
    each plant is :func:`perturbed` from it, with ``noise`` σ [rad] on the encoders and
    ``delay_samples`` of measurement delay. Each run lasts ``within + hold`` seconds.
    ``progress`` is called with the fraction done as the batch goes (Ctrl-C stops it between
    two of its chunks: :func:`rwp_twin.sim.batch.run_batch`). ``plants`` (``runs`` of them,
    e.g. drawn from an identification's covariance) replace the perturbed ones; their
    sensors are the model's with ``noise``, and ``factors`` is then empty, (runs, 0).
    ``pendulum_sensor`` "accelerometers": the pendulum measured by each plant's boards
    through the observer (:func:`rwp_twin.sim.batch.run_batch`); ``noise`` is then the
    wheel encoder's only.
    """
    if not (isinstance(runs, int) and runs >= 1):
        raise ValueError(f"runs must be a whole number >= 1, got {runs!r}")
    if not (math.isfinite(spread) and 0.0 <= spread < 0.5):
        raise ValueError(f"spread must be a fraction in [0, 0.5), got {spread!r}")
    sensors = dataclasses.replace(params.sensors, noise_std=noise)
    if plants is None:
        rng = np.random.default_rng(seed)
        factors = rng.uniform(1.0 - spread, 1.0 + spread, (runs, 7))
        plants = [perturbed(params, f) for f in factors]
    elif len(plants) != runs:
        raise ValueError(f"plants: {len(plants)} given for {runs} runs")
    else:
        factors = np.zeros((runs, 0))
    plants = [dataclasses.replace(plant, sensors=sensors) for plant in plants]
    dt = 1.0 / rate
    result = run_batch(
        plants,
        theta0=HANGING,
        estimator=make_estimator(estimator, params, dt),
        controller=controller,
        rate=rate,
        duration=within + hold,
        seed=seed,
        tolerances=Tolerances(settle_theta=band, steady_window=hold),
        delay_samples=delay_samples,
        progress=progress,
        pendulum_sensor=pendulum_sensor,
    )
    balanced_at = np.where(result.success, result.settling_time, math.nan)
    success = result.success & (balanced_at <= within)
    return MonteCarloResult(
        success=success,
        balanced_at=balanced_at,
        balance_start=result.balance_start,
        max_wheel_speed=result.max_wheel_speed,
        factors=factors,
        within=within,
        hold=hold,
        band=band,
    )
