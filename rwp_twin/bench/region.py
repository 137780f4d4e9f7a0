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
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the benchmark and print its figures."""
    options.check_counts(args, "baseline_repeats")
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
    return figures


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
