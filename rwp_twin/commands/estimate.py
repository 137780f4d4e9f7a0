"""``rwp-twin estimate``: run an estimator offline over measured logs (docs/identification.md)."""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np

from rwp_twin.commands import options
from rwp_twin.commands.common import add_params_options, write_json
from rwp_twin.commands.run import _estimator_options
from rwp_twin.errors import UserError
from rwp_twin.estimators import make_estimator
from rwp_twin.identify.logs import expand_paths, parse_columns, read_logs, usable_pieces
from rwp_twin.params import resolve

DEFAULT_SETTLE = 1.0
"""Seconds left out of the RMS (rwp_twin.identify.offline.DEFAULT_SETTLE; repeated here so
that building the parser does not import scipy.signal, seconds on a loaded machine)."""


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``estimate`` sub-command."""
    parser = subparsers.add_parser(
        "estimate", help="run an estimator over measured logs against smoothed references"
    )
    parser.add_argument("logs", nargs="+", metavar="FILE|DIR", help="logs (CSV or recordings)")
    options.add_estimator(parser, required=True)
    parser.add_argument("--estimator-option", action="append", default=[], metavar="KEY=VALUE",
                        help="an estimator constructor option, e.g. gains=7,12 or bias_gain=-0.03")
    add_params_options(parser)
    parser.add_argument("--columns", metavar="MAP", help="column mapping for foreign CSV files")
    options.add_pendulum_sensor(parser)
    parser.add_argument("--settle", type=float, default=DEFAULT_SETTLE, metavar="S",
                        help=f"seconds left out of the RMS at the start ({DEFAULT_SETTLE:g})")
    options.add_json(parser, help="write estimates and references as JSON")
    parser.add_argument("--plot", metavar="PATH.png", help="estimates against the references")
    parser.set_defaults(func=run)


def _fmt(value: float | None, digits: str) -> str:
    return "n/a" if value is None else format(value, digits)


def run(args: argparse.Namespace) -> int:
    """Run the estimator over each log and report; returns the exit status."""
    from rwp_twin.identify.offline import accelerometer_angle, compare, run_estimator

    if not (args.settle >= 0):
        raise UserError(f"--settle: must be >= 0, got {args.settle!r}")
    # The model parts of the estimators need a1, b1, b2: the rig's, unless a file is given.
    params = resolve(args.preset or ("rig" if args.params is None else None), args.params)
    options = _estimator_options(args.estimator_option)
    columns = parse_columns(args.columns) if args.columns else None
    from rwp_twin.commands.identify import _warn, check_outputs

    check_outputs(args, expand_paths(args.logs))
    # Cut at gaps, too short refused: one late row asked the references' grid for terabytes.
    logs, warnings = usable_pieces(read_logs(args.logs, columns))
    _warn(warnings)
    results = []
    print(f"rwp-twin estimate: {args.estimator} on {len(logs)} log(s), RMS after "
          f"{args.settle:g} s against smoothed finite differences")
    for log in logs:
        # The nominal step only sets the estimator's checks and sub-steps; each call
        # gets the measured step.
        estimator = make_estimator(args.estimator, params, float(np.median(np.diff(log.t))),
                                   **options)
        measured = None
        if args.pendulum_sensor == "accelerometers":
            measured, observed = accelerometer_angle(log, params)
        row = compare(log, run_estimator(log, estimator, measured), args.settle)
        results.append(row)
        print(f"  {log.file} ({log.kind}): θ̇ RMS {_fmt(row['theta_dot_rms'], '.4f')} rad/s, "
              f"θ̇_r RMS {_fmt(row['wheel_speed_rms'], '.3f')} rad/s, θ RMS "
              f"{_fmt(row['theta_rms'], '.2e')} rad, final bias "
              f"{_fmt(row['bias_final'], '.2e')} rad")
        if measured is not None:
            row.update(_accelerometer_rows(log, measured, observed, args.settle))
            print(f"    accelerometers: observer θ RMS {_fmt(row['observer_theta_rms'], '.4f')}"
                  f" rad (authors' formula {_fmt(row['formula_theta_rms'], '.4f')} rad), "
                  f"offset: observer {row['observer_offset_final']:.4f} rad, encoder-derived "
                  f"{row['encoder_offset']:.4f} rad")
    if args.json:
        write_json(args.json, {"estimator": args.estimator, "options": options,
                               "settle": args.settle, "params": params.to_dict(),
                               "logs": results})
    if args.plot:
        from rwp_twin.identify.plot import plot_estimates

        plot_estimates(args.plot, results, args.estimator)
    return 0



def _accelerometer_rows(log: Any, measured: np.ndarray, observed: np.ndarray,
                        settle: float) -> dict[str, Any]:
    """The accelerometers' angles against the encoder: RMS after ``settle`` s [rad] of the
    observer's θ̂ and of the authors' formula, the observer's last δ̂ and the encoder-derived
    offset (the mean of the sensed tilt θ̂ + δ̂ less the encoder) [rad]."""
    from rwp_twin.estimators.accel_observer import authors_tilt

    after = log.t >= log.t[0] + settle

    def rms(error: np.ndarray) -> float:
        return float(np.sqrt(np.mean(np.angle(np.exp(1j * error[after])) ** 2)))

    return {
        "observer_theta": observed[:, 0],
        "observer_theta_rms": rms(observed[:, 0] - log.theta),
        "formula_theta_rms": rms(authors_tilt(log.accel) - log.theta),
        "observer_offset_final": float(observed[-1, 2]),
        "encoder_offset": float(np.mean(np.angle(np.exp(1j * (measured - log.theta))))),
    }
