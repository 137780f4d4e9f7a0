"""``rwp-twin bench size``: the sizing sweep by both methods against a solve_ivp baseline.

Times, in one run: the linear sweep and the compiled nonlinear sweep over all
diameters (median of repeats), and the baseline a user would write (scipy
``solve_ivp`` + bisection, one diameter at a time, see
:mod:`rwp_twin.sizing.reference`) on an evenly spaced subset of the same
diameters, against the compiled method on that same subset. Figures only.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from rwp_twin.bench.timing import median, time_repeats
from rwp_twin.commands import options
from rwp_twin.commands.common import add_params_options, params_from_args, write_json
from rwp_twin.commands.size import DEFAULT_DIAMETERS, parse_diameters
from rwp_twin.params import Params
from rwp_twin.sizing import flywheel_sweep, linear_max_tilt, nonlinear_max_tilt
from rwp_twin.sizing.reference import reference_max_tilt


def register(targets: argparse._SubParsersAction) -> None:
    """Add the ``size`` bench target."""
    parser = targets.add_parser(
        "size", help="flywheel sizing: both methods and a solve_ivp baseline"
    )
    add_params_options(parser)
    parser.add_argument(
        "--diameters",
        metavar="START:STOP:COUNT",
        default=DEFAULT_DIAMETERS,
        help=f"the sweep to time (default {DEFAULT_DIAMETERS})",
    )
    options.add_repeats(parser, 7, "repeats of each sweep (default 7)")
    parser.add_argument(
        "--baseline-points",
        type=int,
        default=11,
        help="diameters of the sweep the baseline runs on, evenly spaced (default 11)",
    )
    parser.add_argument(
        "--baseline-repeats", type=int, default=3, help="repeats of the baseline (default 3)"
    )
    options.add_json(parser, help="also write the figures as JSON")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the benchmark and print its figures."""
    options.check_counts(args, "baseline_points", "baseline_repeats")
    params = params_from_args(args)
    source = args.params if args.params is not None else f"preset {args.preset or 'design-study'}"
    diameters = parse_diameters(args.diameters)
    figures = measure(params, diameters, source, args)
    report(figures)
    if args.json is not None:
        write_json(args.json, figures)
    return 0


def measure(params: Params, diameters: np.ndarray, source: str, args: argparse.Namespace) -> dict:
    """Every timing and the baseline's agreement, as a flat dict (seconds, radians)."""
    n = len(diameters)
    start = time.perf_counter()
    nonlinear_max_tilt(flywheel_sweep(params, diameters[:1], source))
    warm_up = time.perf_counter() - start
    linear = time_repeats(lambda: linear_max_tilt(flywheel_sweep(params, diameters)), args.repeats)
    nonlinear = time_repeats(
        lambda: nonlinear_max_tilt(flywheel_sweep(params, diameters)), args.repeats
    )
    subset = np.unique(np.linspace(0, n - 1, min(args.baseline_points, n)).round().astype(int))
    sub_d = diameters[subset]
    fast_subset = time_repeats(
        lambda: nonlinear_max_tilt(flywheel_sweep(params, sub_d)), args.repeats
    )
    fast_theta = nonlinear_max_tilt(flywheel_sweep(params, sub_d)).theta
    baseline_theta, per_diameter = time_baseline(params, sub_d, args.baseline_repeats)
    fast_per_diameter = median(fast_subset) / len(sub_d)
    return {
        "source": source,
        "diameters": n,
        "repeats": args.repeats,
        "first_nonlinear_call_s": warm_up,
        "linear_sweep_median_s": median(linear),
        "nonlinear_sweep_median_s": median(nonlinear),
        "baseline_diameters": sub_d.tolist(),
        "baseline_repeats": args.baseline_repeats,
        "baseline_per_diameter_s": per_diameter.tolist(),
        "baseline_per_diameter_mean_s": float(per_diameter.mean()),
        "nonlinear_subset_median_s": median(fast_subset),
        "ratio_per_diameter": float(per_diameter.mean()) / fast_per_diameter,
        "baseline_sweep_estimate_s": float(per_diameter.mean()) * n,
        "ratio_sweep_estimate": float(per_diameter.mean()) * n / median(nonlinear),
        "max_abs_difference_rad": float(np.max(np.abs(fast_theta - baseline_theta))),
    }


def time_baseline(
    params: Params, diameters: np.ndarray, repeats: int
) -> tuple[np.ndarray, np.ndarray]:
    """(θ0 [rad], median seconds) of the solve_ivp baseline at each of ``diameters`` [m]."""
    theta = np.empty(len(diameters))
    seconds = np.empty((repeats, len(diameters)))
    for r in range(repeats):
        for j, d in enumerate(diameters):
            start = time.perf_counter()
            theta[j] = reference_max_tilt(params, float(d))
            seconds[r, j] = time.perf_counter() - start
    return theta, np.median(seconds, axis=0)


def report(f: dict) -> None:
    """Print the figures of :func:`measure`."""
    n, k = f["diameters"], len(f["baseline_diameters"])
    print(
        f"bench size: {f['source']}, {n} diameters, medians of {f['repeats']} repeats "
        "(wall clock, one core; provisional on a shared machine)"
    )
    warm_up = _ms(f["first_nonlinear_call_s"])
    print(f"  first nonlinear call (numba compile or cache load)  {warm_up}")
    for name in ("linear", "nonlinear"):
        total = f[f"{name}_sweep_median_s"]
        print(f"  {name + ' sweep':<17} {_ms(total):>12}   {_us(total / n):>10} per diameter")
    print(
        f"  baseline (solve_ivp RK45 rtol 1e-8 + bisection) on {k} of the diameters, "
        f"median of {f['baseline_repeats']}:"
    )
    for d, t in zip(f["baseline_diameters"], f["baseline_per_diameter_s"], strict=True):
        print(f"    D = {d:.3f} m   {_ms(t):>12}")
    fast = f["nonlinear_subset_median_s"] / k
    print(f"  baseline mean per diameter  {_ms(f['baseline_per_diameter_mean_s']):>12}")
    print(f"  nonlinear on the same {k}    {_us(fast):>12} per diameter")
    print(f"  ratio baseline / nonlinear per diameter      {f['ratio_per_diameter']:10.0f}x")
    print(
        f"  baseline for all {n} (estimate) {f['baseline_sweep_estimate_s']:8.2f} s, "
        f"ratio to the nonlinear sweep {f['ratio_sweep_estimate']:.0f}x"
    )
    difference = f["max_abs_difference_rad"]
    print(f"  max |θ0 nonlinear − θ0 baseline| on those diameters  {difference:.2e} rad")


def _ms(seconds: float) -> str:
    return f"{seconds * 1e3:.3f} ms"


def _us(seconds: float) -> str:
    return f"{seconds * 1e6:.1f} µs"
