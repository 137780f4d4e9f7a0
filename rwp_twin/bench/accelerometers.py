"""``rwp-twin bench accelerometers``: the pendulum on the accelerometers against the encoder.

Measured in one run, the two paths' repeats interleaved (encoder, accelerometers,
encoder, …) so that a change of the machine's load falls on both alike; medians:

1. the fused runner (:meth:`rwp_twin.sim.runner.ClosedLoop.run`) per sample: plant, encoders,
   the chosen estimator and the LQR, and with the accelerometers the boards' model after
   each step and the model-based observer before the estimator
   (:mod:`rwp_twin.control.pendulum_sensor`);
2. the batch (:func:`rwp_twin.sim.batch.run_batch`) at N scenarios, on all numba threads:
   scenario-steps per second;
3. what the accelerometers add per sample: (1)'s difference and ratio.

The issue's target is the accelerometer step within 2× the encoder step (figures, never a
timed test).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numba
import numpy as np

from rwp_twin.bench.timing import median
from rwp_twin.commands import options
from rwp_twin.commands.common import add_params_options, params_from_args
from rwp_twin.control.pendulum_sensor import PENDULUM_SENSORS, sensor_block
from rwp_twin.control.step import ControlStep
from rwp_twin.estimators import Estimator, make_estimator
from rwp_twin.params import Params
from rwp_twin.plant.simulated import SimulatedPlant
from rwp_twin.sim.batch import run_batch
from rwp_twin.sim.runner import ClosedLoop

THETA0 = 0.02
"""Initial tilt of every run [rad]: inside the catching region on either sensor."""


def register(targets: argparse._SubParsersAction) -> None:
    """Add the ``accelerometers`` target."""
    parser = targets.add_parser(
        "accelerometers", help="per-step cost of the accelerometer path against the encoder's"
    )
    add_params_options(parser)
    add = parser.add_argument
    options.add_estimator(parser, default="homd-bias")
    options.add_simulated_rate(parser)
    add("--steps", type=int, default=10_000, help="samples per fused run (default 10000)")
    add("--batch-size", type=int, default=256, help="scenarios per batch (default 256)")
    add("--batch-steps", type=int, default=1000, help="samples per scenario (default 1000)")
    options.add_repeats(parser, 7, "timed repeats of each figure and path (default 7)")
    parser.set_defaults(func=run)


def _interleaved(runs: dict[str, Callable[[], object]], repeats: int) -> dict[str, float]:
    """Median seconds of each of ``runs``, their repeats taken in turn (after one untimed
    call each: compiling or loading the cache)."""
    for once in runs.values():
        once()
    times: dict[str, list[float]] = {name: [] for name in runs}
    for _ in range(repeats):
        for name, once in runs.items():
            start = time.perf_counter()
            once()
            times[name].append(time.perf_counter() - start)
    return {name: median(values) for name, values in times.items()}


def fused_runs(params: Params, estimator: Estimator, dt: float, steps: int
               ) -> dict[str, Callable[[], object]]:
    """One fused run of ``steps`` samples per pendulum sensor."""
    runs: dict[str, Callable[[], object]] = {}
    for sensor in PENDULUM_SENSORS:
        loop = ClosedLoop(SimulatedPlant(params, rng_seed=1), ControlStep(params, estimator, dt=dt),
                          sensor_block(params, sensor))

        def once(loop: ClosedLoop = loop) -> None:
            loop.reset(theta0=THETA0)
            loop.run(steps)

        runs[sensor] = once
    return runs


def batch_runs(params: Params, estimator: Estimator, rate: float, n: int, steps: int
               ) -> dict[str, Callable[[], object]]:
    """One batch of ``n`` scenarios from tilts in ±THETA0 per pendulum sensor."""
    theta0 = np.linspace(-THETA0, THETA0, n)

    def make(sensor: str) -> Callable[[], object]:
        return lambda: run_batch(params, theta0=theta0, estimator=estimator, rate=rate,
                                 duration=steps / rate, pendulum_sensor=sensor)

    return {sensor: make(sensor) for sensor in PENDULUM_SENSORS}


def run(args: argparse.Namespace) -> int:
    """Print the figures and their ratios."""
    options.check_counts(args, "steps", "batch_size", "batch_steps")
    params = params_from_args(args)
    dt = 1.0 / args.rate
    estimator = make_estimator(args.estimator, params, dt)
    fused = _interleaved(fused_runs(params, estimator, dt, args.steps), args.repeats)
    batch = _interleaved(batch_runs(params, estimator, args.rate, args.batch_size,
                                    args.batch_steps), args.repeats)
    encoder, boards = (fused[s] / args.steps for s in PENDULUM_SENSORS)
    print(f"pendulum sensor, estimator {args.estimator}, {args.rate:g} Hz "
          f"(medians of {args.repeats} interleaved repeats)")
    print(f"  fused runner, encoder         {encoder * 1e6:9.3f} µs/step")
    print(f"  fused runner, accelerometers  {boards * 1e6:9.3f} µs/step")
    print(f"  accelerometers add            {(boards - encoder) * 1e6:9.3f} µs/step  "
          f"(ratio {boards / encoder:.2f}×; target ≤ 2×)")
    scenario_steps = args.batch_size * args.batch_steps
    rates = {s: scenario_steps / batch[s] for s in PENDULUM_SENSORS}
    print(f"batch, N = {args.batch_size}, {args.batch_steps} steps each, "
          f"{numba.get_num_threads()} thread(s)")
    print(f"  encoder                       {rates['encoder']:12.3e} scenario-steps/s")
    print(f"  accelerometers                {rates['accelerometers']:12.3e} scenario-steps/s  "
          f"(cost ratio {rates['encoder'] / rates['accelerometers']:.2f}×)")
    return 0
