"""The catching region: from which (θ0, θ̇0), wheel at W, the running balance loop catches.

Every cell of a grid is one closed-loop scenario of the batch (:mod:`rwp_twin.sim.batch`):
the nonlinear plant with the LQR, its clamp, rate, encoder quantisation and the
chosen estimator. A cell is **caught** when the pendulum is inside the settling
band over the final window of the horizon (the batch's success) and its tilt never
passed the cut-off on the way (the supervisor trips there and stays disarmed; the
batch, which has no supervisor, would let it swing round and try again).

With ``early=True`` (the default) each scenario stops as soon as the proved rule of
:mod:`rwp_twin.sim.stop_rule` decides it; ``early=False`` runs every scenario over the
full horizon and decides it the same way at the end, which is what the tests
compare the early map with, cell by cell. The semi-analytic slab of
:mod:`rwp_twin.control.catching_bound` (current input) is the outer bound drawn over it.

Layout: ``caught[i][j]`` is the cell at ``theta_dot[i]``, ``theta[j]`` (rows θ̇0,
columns θ0), in the arrays and in the JSON.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from rwp_twin.control.catching_bound import CatchingBound, current_catching_bound
from rwp_twin.control.lqr import ControllerConfig
from rwp_twin.control.step import EstimatorLike
from rwp_twin.estimators import ESTIMATOR_NAMES
from rwp_twin.params import Params
from rwp_twin.sim.batch import Progress, run_batch
from rwp_twin.sim.metrics import Tolerances
from rwp_twin.sim.stop_rule import StopRule, cutoff_rule, design_stop_rule

LAYOUT = "caught[i][j] is theta_dot[i], theta[j]"
"""The grid layout, said in the JSON too."""


@dataclass(frozen=True)
class RegionMap:
    """Caught or not over a (θ̇0 × θ0) grid (SI units); arrays have shape (len(θ̇0), len(θ0))."""

    theta: np.ndarray
    """Initial tilts θ0 [rad] (columns)."""
    theta_dot: np.ndarray
    """Initial tilt rates θ̇0 [rad/s] (rows)."""
    wheel_speed: float
    """Initial wheel speed θ̇_r0 [rad/s] of every cell."""
    caught: np.ndarray
    """The loop brought the pendulum to balance without passing the cut-off (bool)."""
    settle_time: np.ndarray
    """Time after which |θ| stayed in the settling band [s]; NaN where not caught."""
    decided_early: np.ndarray
    """The stop rule decided the cell before the horizon (bool)."""
    steps_run: np.ndarray
    """Samples simulated per cell."""
    bound: CatchingBound
    """The semi-analytic slab of the clamped current-input plant."""
    rule: StopRule
    """The stop rule of this design (its bounds and budgets)."""
    horizon: float
    """Simulated time per cell [s]."""
    rate: float
    """Loop rate [Hz]."""
    estimator: str
    """Estimator name."""
    probability: np.ndarray | None = None
    """With plants drawn (:func:`catching_probability`): the fraction of them on which the
    cell is caught, shape as ``caught``; None otherwise."""
    plants: int = 0
    """Plants drawn per cell for ``probability`` (0: none)."""
    pendulum_sensor: str = "encoder"
    """What measured the pendulum: "encoder" or "accelerometers"."""

    def to_json(self) -> dict[str, Any]:
        """The JSON document of ``rwp-twin region --json`` (NaN becomes null on writing)."""
        low, high = self.bound.theta_limits(self.theta_dot, self.wheel_speed)
        return {
            "layout": LAYOUT,
            "theta": self.theta.tolist(),
            "theta_dot": self.theta_dot.tolist(),
            "wheel_speed": self.wheel_speed,
            "caught": self.caught.tolist(),
            "settle_time": self.settle_time.tolist(),
            "decided_early": self.decided_early.tolist(),
            "bound": {
                "row": self.bound.row.tolist(),
                "reach": self.bound.reach,
                "theta_low": low.tolist(),
                "theta_high": high.tolist(),
            },
            "horizon": self.horizon,
            "rate": self.rate,
            "estimator": self.estimator,
            "pendulum_sensor": self.pendulum_sensor,
            "caught_cells": int(self.caught.sum()),
            "samples": int(self.steps_run.sum()),
            **({} if self.probability is None else {
                "probability": self.probability.tolist(), "plants": self.plants}),
        }


def catching_map(
    params: Params,
    theta: np.ndarray | list[float],
    theta_dot: np.ndarray | list[float],
    *,
    wheel_speed: float = 0.0,
    estimator: str | EstimatorLike = "homd-bias",
    rate: float = 1000.0,
    horizon: float = 5.0,
    controller: ControllerConfig | None = None,
    early: bool = True,
    tolerances: Tolerances | None = None,
    progress: Progress | None = None,
    plant: Params | None = None,
    pendulum_sensor: str = "encoder",
) -> RegionMap:
    """The catching region of ``params``' loop over the grid ``theta`` × ``theta_dot``.

    ``controller`` defaults to the LQR designed for ``rate`` [Hz]; ``horizon`` [s] is the
    simulated time per cell (it must exceed the settling window, 1 s by default);
    ``estimator`` a name (default options) or an estimator object (the options in force);
    ``progress`` is called with the fraction done as the batch goes (Ctrl-C stops it between
    two of its chunks: :func:`rwp_twin.sim.batch.run_batch`). ``plant`` is the rig the loop
    runs on (default ``params``, the model the controller and the estimator are designed on);
    the stop rule is derived for it. ``pendulum_sensor`` "accelerometers" measures the
    pendulum with the plant's boards through the observer (:func:`rwp_twin.sim.batch.run_batch`);
    the stop rule's proof covers the encoder only, so every cell then runs the full horizon.
    """
    plant = params if plant is None else plant
    if isinstance(estimator, str):
        if estimator not in ESTIMATOR_NAMES:
            raise ValueError(
                f"unknown estimator {estimator!r}; one of {', '.join(ESTIMATOR_NAMES)}"
            )
        kind, name = ESTIMATOR_NAMES[estimator], estimator
    else:
        kind = int(estimator.kind)
        name = str(getattr(estimator, "name", kind))
    tol = tolerances or Tolerances()
    if not (math.isfinite(horizon) and horizon > tol.steady_window):
        raise ValueError(
            f"horizon must be finite and longer than the {tol.steady_window:g} s settling "
            f"window, got {horizon!r}"
        )
    dt = 1.0 / rate
    config = controller or ControllerConfig.from_params(params, dt=dt)
    if (config.start_mode, config.after_fall) != ("balance", "stay"):
        # The map is the balance controller's: from each cell it balances or it falls; a
        # swing-up after a fall is another question (and outside the stop rule's proof).
        config = dataclasses.replace(config, start_mode="balance", after_fall="stay")
    theta = np.asarray(theta, dtype=np.float64)
    theta_dot = np.asarray(theta_dot, dtype=np.float64)
    grid_theta, grid_rate = np.meshgrid(theta, theta_dot)
    # At very slow rates a bound of the rule is infinite on the way (np.where computes both
    # branches); the rule then certifies nothing, which it says itself (why_no_certificate).
    if isinstance(estimator, str) and plant is not params:
        # Designed on the model, not on the rig it runs on.
        from rwp_twin.estimators import make_estimator

        estimator = make_estimator(estimator, params, dt)
    with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
        rule = design_stop_rule(plant, config, dt, kind, tol.settle_theta)
    result = run_batch(
        plant,
        theta0=grid_theta.ravel(),
        theta_dot0=grid_rate.ravel(),
        wheel_speed0=float(wheel_speed),
        estimator=estimator,
        controller=config,
        rate=rate,
        duration=horizon,
        tolerances=tol,
        # The rule's proof holds for viscous friction only: with another law, no early stop.
        stop_rule=rule.vector if early and not params.friction.beyond_viscous()
        and pendulum_sensor == "encoder" else None,
        progress=progress,
        pendulum_sensor=pendulum_sensor,
    )
    # A lost verdict already fails the batch's success; a caught one never passed the cut-off.
    caught = result.success & (result.max_abs_theta <= config.tilt_limit)
    shape = grid_theta.shape
    settle = np.where(caught, result.settling_time, np.nan).reshape(shape)
    return RegionMap(
        theta=theta,
        theta_dot=theta_dot,
        wheel_speed=float(wheel_speed),
        caught=caught.reshape(shape),
        settle_time=settle,
        decided_early=(result.verdict != 0).reshape(shape),
        steps_run=result.steps_run.reshape(shape),
        bound=current_catching_bound(params, config.max_current),
        rule=rule,
        horizon=float(horizon),
        rate=float(rate),
        estimator=name,
        pendulum_sensor=pendulum_sensor,
    )


def catching_probability(
    params: Params,
    plants: Sequence[Params],
    theta: np.ndarray | list[float],
    theta_dot: np.ndarray | list[float],
    *,
    estimator: str | EstimatorLike = "homd-bias",
    rate: float = 1000.0,
    controller: ControllerConfig | None = None,
    progress: Progress | None = None,
    **options: Any,
) -> RegionMap:
    """:func:`catching_map` of the model ``params`` with, per cell, the fraction of
    ``plants`` (rigs drawn from what the logs allow) on which the same loop catches it.

    The controller and the estimator are designed once, on ``params``; each plant runs the
    whole grid as one batch with the stop rule proved for that plant. Where no proved rule
    can run (a friction law beyond viscous in the model or a plant, the accelerometers,
    ``early=False``), every plant's grid is one batch instead, whose scenarios stop only
    once their tilt passes the cut-off (not with ``early=False``): the counts are the
    full horizon's. ``caught`` and the
    other fields are the model's own map; ``probability`` counts every plant equally.
    ``options`` go to :func:`catching_map` (``wheel_speed``, ``horizon``, ``early``, …).
    """
    if not plants:
        raise ValueError("catching_probability needs at least one plant")
    dt = 1.0 / rate
    config = controller or ControllerConfig.from_params(params, dt=dt)
    if isinstance(estimator, str):
        if estimator not in ESTIMATOR_NAMES:
            raise ValueError(
                f"unknown estimator {estimator!r}; one of {', '.join(ESTIMATOR_NAMES)}"
            )
        from rwp_twin.estimators import make_estimator

        estimator_object: EstimatorLike = make_estimator(estimator, params, dt)
    else:
        estimator_object = estimator
    total = len(plants) + 1

    def part(index: int) -> Progress | None:
        if progress is None:
            return None
        report = progress
        return lambda fraction: report((index + fraction) / total)

    nominal = catching_map(params, theta, theta_dot, estimator=estimator_object, rate=rate,
                           controller=config, progress=part(0), **options)
    beyond = params.friction.beyond_viscous() or any(p.friction.beyond_viscous() for p in plants)
    if beyond or not options.get("early", True) \
            or options.get("pendulum_sensor", "encoder") != "encoder":
        # No proved early stop can run (the rule's proof is for viscous friction and the
        # encoder), so no plant needs its rule designed: every plant's grid goes into one
        # batch. Its scenarios are those of the per-plant batches, each with the noise
        # stream it had there (its cell's index), so the counts are the same; the batch's
        # Python work is paid once.
        count = _caught_together(plants, theta, theta_dot, estimator_object, rate, config,
                                 part(1), len(plants), **options)
        return dataclasses.replace(nominal, probability=count / len(plants),
                                   plants=len(plants))
    count = np.zeros(nominal.caught.shape)
    for i, plant in enumerate(plants, start=1):
        drawn = catching_map(params, theta, theta_dot, estimator=estimator_object, rate=rate,
                             controller=config, progress=part(i), plant=plant, **options)
        count += drawn.caught
    return dataclasses.replace(nominal, probability=count / len(plants), plants=len(plants))


def _caught_together(
    plants: Sequence[Params],
    theta: np.ndarray | list[float],
    theta_dot: np.ndarray | list[float],
    estimator: EstimatorLike,
    rate: float,
    config: ControllerConfig,
    progress: Progress | None,
    parts: int,
    *,
    wheel_speed: float = 0.0,
    horizon: float = 5.0,
    tolerances: Tolerances | None = None,
    early: bool = True,
    pendulum_sensor: str = "encoder",
) -> np.ndarray:
    """Per cell, how many of ``plants`` catch it: :func:`catching_map`'s batch for every
    plant at once, the pendulum measured by ``pendulum_sensor`` (each plant's own boards
    and observer with "accelerometers", as in its own map). No proved rule runs; a
    scenario stops at the first sample its tilt passes the cut-off
    (:func:`rwp_twin.sim.stop_rule.cutoff_rule`), where it is lost for good, which counts
    what the full horizon counts, to the bit; ``early=False`` runs every scenario over the
    full horizon. ``progress`` gets the fraction of ``parts`` map runs done (the plants')."""
    if (config.start_mode, config.after_fall) != ("balance", "stay"):
        config = dataclasses.replace(config, start_mode="balance", after_fall="stay")
    grid_theta, grid_rate = np.meshgrid(np.asarray(theta, dtype=np.float64),
                                        np.asarray(theta_dot, dtype=np.float64))
    cells = grid_theta.size
    m = len(plants)
    # Cell i of every plant draws stream i of seed 0, as in a batch of one plant's grid.
    streams = np.random.SeedSequence(0).generate_state(cells, np.uint64)
    report = None if progress is None else (lambda fraction: progress(fraction * parts))
    result = run_batch(
        [plant for plant in plants for _ in range(cells)],
        theta0=np.tile(grid_theta.ravel(), m),
        theta_dot0=np.tile(grid_rate.ravel(), m),
        wheel_speed0=float(wheel_speed),
        estimator=estimator,
        controller=config,
        rate=rate,
        duration=horizon,
        tolerances=tolerances or Tolerances(),
        noise_seeds=np.tile(streams, m),
        stop_rule=cutoff_rule(config.tilt_limit) if early else None,
        progress=report,
        pendulum_sensor=pendulum_sensor,
    )
    caught = result.success & (result.max_abs_theta <= config.tilt_limit)
    return caught.reshape(m, *grid_theta.shape).sum(axis=0).astype(float)
