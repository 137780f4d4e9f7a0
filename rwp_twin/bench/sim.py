"""``rwp-twin bench sim``: cost of one closed-loop sample and batch throughput.

Measured in one run, medians over repeats:

1. the fused runner (:meth:`rwp_twin.sim.runner.ClosedLoop.run`): plant with RK4
   sub-steps, encoder model, the chosen estimator (default ``homd-bias``: two
   differentiators and the bias observer), clamped LQR — per sample;
2. the same loop through the Python-level API a real-time loop calls once per
   tick (``measure`` → ``ControlStep.tick`` → ``advance``);
3. the scipy baseline of :mod:`rwp_twin.bench.sim_baseline` (``solve_ivp``
   between samples, estimator and LQR in plain Python);
4. :func:`rwp_twin.sim.batch.run_batch` at N scenarios: scenario-steps per second,
   on all numba threads and on one.
"""

from __future__ import annotations

import argparse

import numba
import numpy as np

from rwp_twin.bench.sim_baseline import scipy_closed_loop
from rwp_twin.bench.timing import median, time_repeats
from rwp_twin.commands import options
from rwp_twin.commands.common import add_params_options, params_from_args
from rwp_twin.control.lqr import ControllerConfig
from rwp_twin.control.step import ControlStep
from rwp_twin.estimators import Estimator, make_estimator
from rwp_twin.params import Params
from rwp_twin.plant.simulated import SimulatedPlant
from rwp_twin.sim.batch import run_batch
from rwp_twin.sim.runner import ClosedLoop

THETA0 = 0.02
"""Initial tilt of every benchmark run [rad]: inside the catching region of both presets."""


def register(targets: argparse._SubParsersAction) -> None:
    """Add the ``sim`` target."""
    parser = targets.add_parser("sim", help="closed-loop step cost and batch throughput")
    add_params_options(parser)
    add = parser.add_argument
    options.add_estimator(parser, default="homd-bias")
    add("--discretization", choices=("implicit", "euler"), help="differentiator scheme")
    options.add_simulated_rate(parser)
    add("--steps", type=int, default=10_000, help="samples per fused run (default 10000)")
    add("--baseline-steps", type=int, default=1000, help="samples per scipy run (default 1000)")
    add("--batch-size", type=int, default=1000, help="scenarios per batch (default 1000)")
    add("--batch-steps", type=int, default=1000, help="samples per scenario (default 1000)")
    options.add_repeats(parser, 5, "timed repeats of each figure (default 5)")
    parser.set_defaults(func=run)


def _check(args: argparse.Namespace) -> None:
    options.check_counts(args, "steps", "baseline_steps", "batch_size", "batch_steps")


def _loop(params: Params, estimator: Estimator, dt: float) -> ClosedLoop:
    step = ControlStep(params, estimator, dt=dt)
    return ClosedLoop(SimulatedPlant(params, rng_seed=1), step)


def fused_step_seconds(params: Params, estimator: Estimator, dt: float, steps: int, repeats: int):
    """Median seconds per sample of the fused runner."""
    loop = _loop(params, estimator, dt)

    def once() -> None:
        loop.reset(theta0=THETA0)
        loop.run(steps)

    once()  # compile or load the cache outside the timing
    return median(time_repeats(once, repeats)) / steps


def python_tick_seconds(params: Params, estimator: Estimator, dt: float, steps: int, repeats: int):
    """Median seconds per sample through measure → ControlStep.tick → advance."""
    loop = _loop(params, estimator, dt)

    def once() -> None:
        loop.reset(theta0=THETA0)
        for _ in range(steps):
            loop.tick()

    once()
    return median(time_repeats(once, repeats)) / steps


def baseline_step_seconds(params: Params, dt: float, steps: int, repeats: int) -> float:
    """Median seconds per sample of the scipy baseline."""
    gains = np.asarray(ControllerConfig.from_params(params, dt=dt).K, dtype=float)
    times = time_repeats(lambda: scipy_closed_loop(params, gains, dt, steps, THETA0), repeats)
    return median(times) / steps


def batch_rate(params: Params, estimator: Estimator, rate: float, n: int, steps: int, repeats: int):
    """Median scenario-steps per second of a batch of ``n`` scenarios from tilts in ±THETA0."""
    theta0 = np.linspace(-THETA0, THETA0, n)

    def once() -> None:
        run_batch(params, theta0=theta0, estimator=estimator, rate=rate, duration=steps / rate)

    once()
    return n * steps / median(time_repeats(once, repeats))


def run(args: argparse.Namespace) -> int:
    """Print the figures and their ratios."""
    _check(args)
    params = params_from_args(args)
    dt = 1.0 / args.rate
    options = {} if args.discretization is None else {"discretization": args.discretization}
    estimator = make_estimator(args.estimator, params, dt, **options)
    fused = fused_step_seconds(params, estimator, dt, args.steps, args.repeats)
    ticked = python_tick_seconds(params, estimator, dt, args.steps, args.repeats)
    baseline = baseline_step_seconds(params, dt, args.baseline_steps, max(1, args.repeats // 2))
    threads = numba.get_num_threads()
    batch_all = batch_rate(
        params, estimator, args.rate, args.batch_size, args.batch_steps, args.repeats
    )
    numba.set_num_threads(1)
    try:
        batch_one = batch_rate(
            params, estimator, args.rate, args.batch_size, args.batch_steps, args.repeats
        )
    finally:
        numba.set_num_threads(threads)
    scheme = f" ({args.discretization})" if args.discretization else ""
    print(f"closed loop, estimator {args.estimator}{scheme}, {args.rate:g} Hz (medians of repeats)")
    print(f"  fused runner          {fused * 1e6:9.3f} µs/step   ({dt / fused:,.0f}× real time)")
    print(f"  Python tick API       {ticked * 1e6:9.3f} µs/step")
    print(f"  scipy baseline        {baseline * 1e6:9.1f} µs/step")
    print(f"  fused vs scipy        {baseline / fused:9.0f}×")
    print(f"  tick API vs scipy     {baseline / ticked:9.0f}×")
    print(f"batch, N = {args.batch_size}, {args.batch_steps} steps each")
    print(f"  {threads} thread(s)           {batch_all:12.3e} scenario-steps/s")
    print(f"  1 thread              {batch_one:12.3e} scenario-steps/s")
    return 0
