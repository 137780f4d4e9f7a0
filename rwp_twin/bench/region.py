"""``rwp-twin bench region``: the catching-region map against the brute-force batch.

Times, in one run and on the same grids: the 64 × 64 map and the 16 × 16 draft with the
proved early stop (median of repeats), and the same grids run by the batch over the full
horizon (the brute force a user would write), which is the baseline of the ratio. The
controller is designed once beforehand (a map is asked for a given set of gains); the
stop rule's design is inside every timed map. Figures only, never pass/fail.
"""

from __future__ import annotations

import argparse
import time
from typing import TYPE_CHECKING

import numpy as np

from rwp_twin.bench.timing import median, time_repeats
from rwp_twin.commands import options
from rwp_twin.commands.common import add_params_options, params_from_args, write_json
from rwp_twin.errors import UserError

if TYPE_CHECKING:
    from rwp_twin.params import Params
    from rwp_twin.region.map import RegionMap

GRIDS = (64, 16)
"""Cells per side of the two maps timed: the full map and the dashboard's draft."""


def register(targets: argparse._SubParsersAction) -> None:
    """Add the ``region`` bench target."""
    parser = targets.add_parser(
        "region", help="catching-region maps (64x64, 16x16) against the full-horizon batch"
    )
    add_params_options(parser, default="rig")
    add = parser.add_argument
    options.add_estimator(parser, default="homd-bias",
                          help="estimator of the loop (default homd-bias)")
    options.add_simulated_rate(parser)
    add("--horizon", type=float, default=5.0, metavar="S", help="horizon per cell (default 5)")
    options.add_repeats(parser, 5, "repeats of each early map (default 5)")
    add("--baseline-repeats", type=int, default=2,
        help="repeats of each full-horizon baseline (default 2)")
    options.add_json(parser, help="also write the figures as JSON")
    add("--uncertainty", metavar="FILE",
        help="also time region --uncertainty FILE: a 12x12 map with --plants plants drawn "
             "from FILE's [uncertainty] table (identify --out)")
    add("--plants", type=int, default=32, metavar="M",
        help="plants per cell with --uncertainty (default 32)")
    parser.set_defaults(func=run)


UNCERTAIN_GRID = 12
"""Cells per side of the probability map timed (issue 17's target: ≤ 10 s with 32 plants)."""


def run(args: argparse.Namespace) -> int:
    """Run the benchmark and print its figures."""
    options.check_counts(args, "baseline_repeats")
    if args.uncertainty is not None:
        from rwp_twin.commands.simulate import uncertainty_params

        uncertainty_params(args)  # a bad file before any work
        if not 1 <= args.plants <= 10_000:
            raise UserError(f"--plants: {args.plants} is outside 1..10000")
    if not (1.0 < args.horizon <= 60.0):
        raise UserError(f"--horizon: {args.horizon:g} s is outside (1, 60] s")
    figures = measure(args)
    report(figures)
    if args.json is not None:
        write_json(args.json, figures)
    return 0


def measure(args: argparse.Namespace) -> dict:
    """Medians [s], the ratios to the baseline, and whether the maps agree cell by cell."""
    # The batch and the controller design only when the bench runs, not at every CLI start.
    from rwp_twin.control.lqr import ControllerConfig
    from rwp_twin.region.map import catching_map

    params = params_from_args(args)
    config = ControllerConfig.from_params(params, dt=1.0 / args.rate)
    map_options = {"estimator": args.estimator, "rate": args.rate, "horizon": args.horizon,
               "controller": config}
    start = time.perf_counter()
    catching_map(params, [-0.1, 0.1], [-0.5, 0.5], **map_options)
    figures: dict = {"source": args.params or f"preset {args.preset or 'rig'}",
                     "estimator": args.estimator, "rate_hz": args.rate,
                     "horizon_s": args.horizon, "first_call_s": time.perf_counter() - start}
    for n in GRIDS:
        theta = np.linspace(-config.tilt_limit, config.tilt_limit, n)
        theta_dot = np.linspace(-2.0, 2.0, n)

        def early(theta: np.ndarray = theta, theta_dot: np.ndarray = theta_dot) -> RegionMap:
            return catching_map(params, theta, theta_dot, **map_options)

        def full(theta: np.ndarray = theta, theta_dot: np.ndarray = theta_dot) -> RegionMap:
            return catching_map(params, theta, theta_dot, early=False, **map_options)

        fast = time_repeats(early, args.repeats)
        slow = time_repeats(full, args.baseline_repeats)
        a, b = catching_map(params, theta, theta_dot, **map_options), full()
        figures[f"map_{n}x{n}"] = {
            "early_median_s": median(fast),
            "full_horizon_median_s": median(slow),
            "ratio": median(slow) / median(fast),
            "caught_cells": int(a.caught.sum()),
            "cells_agree": bool((a.caught == b.caught).all()),
            "samples_fraction": float(a.steps_run.sum() / b.steps_run.sum()),
        }
    if args.uncertainty is not None:
        figures["probability"] = measure_probability(args, params)
    return figures


def measure_probability(args: argparse.Namespace, params: Params) -> dict:
    """Wall time of the 12 × 12 probability map with ``--plants`` plants (one run after a
    warm-up of one plant: the plants' draws, the stop rules and the batches are timed)."""
    import dataclasses

    from rwp_twin.commands.simulate import uncertainty_params
    from rwp_twin.identify.uncertainty import draw_plants
    from rwp_twin.region.map import catching_probability

    drawn_from = uncertainty_params(args)
    assert drawn_from is not None
    # The bench's --preset defaults to rig, so only --params overrides the file's model.
    model = params if args.params else \
        dataclasses.replace(drawn_from, uncertainty=None)
    n = UNCERTAIN_GRID
    theta = np.linspace(-0.3, 0.3, n)
    theta_dot = np.linspace(-2.0, 2.0, n)
    catching_probability(model, draw_plants(drawn_from, 1)[0], [-0.1, 0.1], [-0.5, 0.5],
                         estimator=args.estimator, rate=args.rate, horizon=args.horizon)
    start = time.perf_counter()
    plants, _ = draw_plants(drawn_from, args.plants)
    plants = [dataclasses.replace(p, sensors=model.sensors) for p in plants]
    result = catching_probability(model, plants, theta, theta_dot, estimator=args.estimator,
                                  rate=args.rate, horizon=args.horizon)
    seconds = time.perf_counter() - start
    assert result.probability is not None
    return {"grid": f"{n}x{n}", "plants": args.plants, "seconds": seconds,
            "source": args.uncertainty, "mean_probability": float(result.probability.mean()),
}


def report(f: dict) -> None:
    """Print the figures of :func:`measure`."""
    print(f"catching region, {f['source']}, {f['estimator']} at {f['rate_hz']:g} Hz, "
          f"horizon {f['horizon_s']:g} s (first call {f['first_call_s']:.2f} s)")
    for n in GRIDS:
        m = f[f"map_{n}x{n}"]
        print(f"  {n:>2} x {n:<2} early stop {m['early_median_s'] * 1e3:8.1f} ms   "
              f"full horizon {m['full_horizon_median_s'] * 1e3:8.1f} ms   "
              f"ratio {m['ratio']:5.1f}   samples {m['samples_fraction']:.1%}   "
              f"caught {m['caught_cells']}   cells agree: {m['cells_agree']}")
    if "probability" in f:
        m = f["probability"]
        print(f"  probability map {m['grid']} x {m['plants']} plants (region --uncertainty "
              f"{m['source']}): {m['seconds']:.2f} s, mean probability "
              f"{m['mean_probability']:.3f}")
