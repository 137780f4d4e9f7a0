"""``rwp-twin size``: largest recoverable tilt versus flywheel diameter (seed §2).

Prints a table and the optimum of each method; optionally writes the whole
curve as JSON and CSV and draws it as a PNG like the note's figure 1.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import math
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from rwp_twin.commands import options
from rwp_twin.commands.common import add_params_options, params_from_args, write_json
from rwp_twin.errors import UserError
from rwp_twin.params import MAX_LENGTH, Params
from rwp_twin.sizing import METHODS, SizingStudy, size_flywheel

DEFAULT_DIAMETERS = "0:0.4:201"
"""The note's sweep: 0 to 40 cm in 2 mm steps."""
_TABLE_ROWS = 20
"""At most about this many rows go to stdout; the files hold every row."""


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``size`` sub-command."""
    parser = subparsers.add_parser(
        "size",
        help="largest recoverable tilt versus flywheel diameter",
        description="Largest initial tilt from which full motor voltage brings the pendulum "
        "upright, for each flywheel diameter (seed §2).",
    )
    add_params_options(parser)
    parser.add_argument(
        "--diameters",
        metavar="START:STOP:COUNT",
        default=DEFAULT_DIAMETERS,
        help=f"COUNT evenly spaced diameters [m], ends included (default {DEFAULT_DIAMETERS})",
    )
    parser.add_argument(
        "--method",
        choices=(*METHODS, "both"),
        default="both",
        help="linear (semi-analytic), nonlinear (simulation) or both (default)",
    )
    options.add_json(parser, help="write rows and optimum as JSON")
    parser.add_argument("--csv", metavar="PATH", help="write the rows as CSV with a header")
    parser.add_argument("--plot", metavar="PATH.png", help="draw the curves as a PNG")
    parser.set_defaults(func=run)


MAX_COUNT = 10_000
"""Most diameters one study takes (each costs a bisection of nonlinear simulations)."""


def parse_diameters(spec: str) -> np.ndarray:
    """``START:STOP:COUNT`` → COUNT evenly spaced diameters [m] from START to STOP inclusive."""
    parts = spec.split(":")
    where = f"--diameters {spec!r}"
    if len(parts) != 3:
        raise UserError(f"{where}: expected START:STOP:COUNT, e.g. {DEFAULT_DIAMETERS}")
    try:
        start, stop = float(parts[0]), float(parts[1])
    except ValueError:
        raise UserError(f"{where}: START and STOP must be numbers in metres") from None
    try:
        count = int(parts[2])
    except ValueError:
        raise UserError(f"{where}: COUNT must be a whole number") from None
    if not (math.isfinite(start) and math.isfinite(stop)):
        raise UserError(f"{where}: START and STOP must be finite")
    if start < 0:
        raise UserError(f"{where}: START must not be negative")
    if stop < start:
        raise UserError(f"{where}: STOP must not be less than START")
    if stop > MAX_LENGTH:
        raise UserError(f"{where}: STOP {stop:g} m is beyond the largest diameter, "
                        f"{MAX_LENGTH:g} m")
    if count < 1:
        raise UserError(f"{where}: COUNT must be at least 1")
    if count > MAX_COUNT:
        raise UserError(f"{where}: COUNT {count} is more than the {MAX_COUNT} one study takes")
    if count == 1 and stop != start:
        raise UserError(f"{where}: one diameter needs START = STOP")
    return np.linspace(start, stop, count)


def run(args: argparse.Namespace) -> int:
    """Run the study of ``args`` and write what it asks for."""
    params = params_from_args(args)
    source = args.params if args.params is not None else f"preset {args.preset or 'design-study'}"
    diameters = parse_diameters(args.diameters)
    methods = METHODS if args.method == "both" else (args.method,)
    if args.plot is not None and Path(args.plot).suffix.lower() != ".png":
        raise UserError(f"--plot {args.plot}: the plot is a PNG; name the file *.png")
    study = _run_with_progress(params, diameters, methods, source)
    print_summary(study, source, params.motor.max_voltage)
    if args.json is not None:
        write_json(args.json, study_json(study, params.to_dict()))
    if args.csv is not None:
        write_csv(args.csv, study)
    if args.plot is not None:
        write_plot(args.plot, study)
    return 0


def _run_with_progress(
    params: Params, diameters: np.ndarray, methods: Sequence[str], source: str
) -> SizingStudy:
    # Only the nonlinear method can take long (a cold numba cache, a huge sweep);
    # tqdm's delay keeps the bar off the terminal for runs under a second. Imported
    # here, like matplotlib below, to keep the other sub-commands' start-up short.
    from tqdm import tqdm

    with tqdm(
        total=len(diameters),
        desc="nonlinear sizing",
        unit="diameter",
        file=sys.stderr,
        delay=1.0,
        disable=not sys.stderr.isatty() or "nonlinear" not in methods,
    ) as bar:
        return size_flywheel(
            params, diameters, methods, source, on_progress=lambda done: bar.update(done - bar.n)
        )


def study_json(study: SizingStudy, params: dict) -> dict:
    """The JSON document: rows, the optimum (nonlinear when both ran) and the parameters."""
    data: dict = {"rows": study.rows(), "optimum": dataclasses.asdict(study.optimum())}
    if len(study.curves()) == 2:
        data["optimum_linear"] = dataclasses.asdict(study.optimum("linear"))
    if study.nonlinear is not None:
        data["nonlinear_tolerance"] = study.nonlinear.tolerance
    data["params"] = params
    return data


def print_summary(study: SizingStudy, source: str, max_voltage: float) -> None:
    """A short table (every row for small sweeps, evenly thinned otherwise) and the optima."""
    d = study.diameters
    curves = study.curves()
    print(
        f"Flywheel sizing, {source}: {len(d)} diameter(s) from {d[0]:g} to {d[-1]:g} m, "
        f"U = -{max_voltage:g} V"
    )
    print(f"{'D [m]':>10}" + "".join(f"{'θ0 ' + m + ' [rad]':>22}" for m in curves))
    stride = max(1, math.ceil((len(d) - 1) / _TABLE_ROWS))
    shown = sorted({*range(0, len(d), stride), len(d) - 1})
    for i in shown:
        print(f"{d[i]:10.4f}" + "".join(f"{c[i]:22.5f}" for c in curves.values()))
    if len(shown) < len(d):
        print(f"({len(shown)} of {len(d)} rows shown; --csv or --json writes all)")
    for method in curves:
        best = study.optimum(method)
        print(f"optimum, {method + ':':<10} D = {best.diameter:.4f} m, θ0 = {best.theta:.5f} rad")


def write_csv(path: str, study: SizingStudy) -> None:
    """The rows as CSV: header ``diameter,theta_<method>...``, SI units (m, rad)."""
    rows = study.rows()
    try:
        with open(path, "w", newline="", encoding="utf-8") as file:
            writer = csv.DictWriter(file, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows({k: repr(v) for k, v in row.items()} for row in rows)
    except OSError as exc:
        raise UserError(f"{path}: cannot write: {exc.strerror}") from None


def write_plot(path: str, study: SizingStudy) -> None:
    """θ0 versus D for each method, the optimum marked, as a PNG."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7, 4.5), dpi=120)
    ax = fig.add_subplot()
    styles = {"linear": {"ls": "--", "color": "C0"}, "nonlinear": {"ls": "-", "color": "C1"}}
    for method, theta in study.curves().items():
        ax.plot(study.diameters, theta, label=f"{method} model", **styles[method])
    best = study.optimum()
    ax.plot(best.diameter, best.theta, "ko", label=f"optimum ({best.method})")
    ax.annotate(
        f"D = {best.diameter:.3f} m, θ0 = {best.theta:.4f} rad",
        (best.diameter, best.theta),
        xytext=(10, 8),
        textcoords="offset points",
    )
    ax.set_ylim(0.0, 1.15 * best.theta)
    ax.set_xlabel("flywheel diameter D [m]")
    ax.set_ylabel("largest recoverable tilt θ0 [rad]")
    ax.set_title("Recoverable tilt under full voltage versus flywheel diameter")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="center right")
    fig.tight_layout()
    try:
        fig.savefig(path, format="png")
    except OSError as exc:
        raise UserError(f"{path}: cannot write: {exc.strerror}") from None
