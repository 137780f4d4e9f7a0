"""``rwp-twin region``: the catching region of the running balance loop over a (θ0, θ̇0) grid."""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time

import numpy as np

from rwp_twin import checks
from rwp_twin.commands import options
from rwp_twin.commands.common import MAX_SPEED, add_params_options, params_from_args, write_json
from rwp_twin.errors import UserError
from rwp_twin.sim.metrics import Tolerances

MAX_HORIZON = 60.0
"""Longest horizon accepted [s]."""
MAX_CELLS = 1_000_000
"""Most grid cells one map may ask for."""
MAX_WORK = 1e9
"""Most closed-loop samples (cells × horizon × rate, or draws × (within + hold) × rate) a
command runs without ``--allow-long``: a few minutes on two cores (≈ 4·10⁶ samples/s on this
project's 2-core machine under load). Counted before any cell is decided early."""


def check_work(samples: float, what: str, allow_long: bool) -> None:
    """UserError naming ``what`` when ``samples`` exceed MAX_WORK and the user did not pass
    --allow-long."""
    if samples > MAX_WORK and not allow_long:
        raise UserError(
            f"{what} is {samples:.3g} closed-loop samples, more than the {MAX_WORK:.0e} "
            "(a few minutes) run without --allow-long; pass it to run this anyway (with "
            "progress on stderr; Ctrl-C stops it)"
        )


def add_long_work_options(parser: argparse.ArgumentParser) -> None:
    """``--allow-long`` and ``--progress``."""
    parser.add_argument(
        "--allow-long", action="store_true",
        help=f"run work beyond {MAX_WORK:.0e} closed-loop samples (cells × horizon × rate)",
    )
    parser.add_argument(
        "--progress", action="store_true",
        help="report progress on stderr even when it is not a terminal (it is on a terminal)",
    )


class ProgressLine:
    """A carriage-return progress line on stderr (only on a terminal or when asked): what
    runs, the percentage done, the time so far and the time left at this pace."""

    def __init__(self, what: str, enabled: bool) -> None:
        self.what = what
        self.enabled = enabled
        self.start = time.perf_counter()
        self._shown = -1.0
        self._first: tuple[float, float] | None = None

    @classmethod
    def for_args(cls, what: str, args: argparse.Namespace) -> ProgressLine:
        """On when stderr is a terminal or ``--progress`` was given."""
        return cls(what, bool(args.progress) or sys.stderr.isatty())

    def __call__(self, fraction: float) -> None:
        """Show ``fraction`` done (0…1), at most every 0.5 s."""
        now = time.perf_counter() - self.start
        if self._first is None:
            self._first = (now, fraction)  # the pace is judged from here (after set-up)
        if not self.enabled or (now - self._shown < 0.5 and fraction < 1.0):
            return
        self._shown = now
        since, then = now - self._first[0], fraction - self._first[1]
        left = f"~{since * (1.0 - fraction) / then:.0f} s left" if then > 0 else "timing"
        sys.stderr.write(
            f"\r{self.what}: {100 * fraction:5.1f} % in {now:.0f} s, {left} "
            "(Ctrl-C stops it)   "
        )
        sys.stderr.flush()

    def close(self) -> None:
        """End the line (when one was shown)."""
        if self.enabled and self._shown >= 0:
            sys.stderr.write("\n")
            sys.stderr.flush()


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``region`` sub-command."""
    parser = subparsers.add_parser(
        "region",
        help="map the initial states the balance loop catches",
        description=(
            "For each initial (theta, theta_dot), wheel at --wheel-speed, whether the LQR loop "
            "(clamp, rate, encoder quantisation, estimator) brings the pendulum to balance "
            "without passing the tilt cut-off; the semi-analytic catching slab is drawn over it. "
            "JSON: caught[i][j] is theta_dot[i], theta[j]."
        ),
    )
    add_params_options(parser)
    add = parser.add_argument
    options.add_estimator(
        parser, default="homd-bias", help="velocity/bias estimator (default: homd-bias)"
    )
    options.add_simulated_rate(parser)
    add("--theta", default="-0.3:0.3:64", metavar="A:B:N",
        help="initial tilts: N values from A to B [rad] (default -0.3:0.3:64)")
    add("--theta-dot", default="-2:2:64", metavar="A:B:N",
        help="initial tilt rates: N values from A to B [rad/s] (default -2:2:64)")
    add("--wheel-speed", type=float, default=0.0, metavar="RAD/S",
        help="initial wheel speed of every cell (default 0)")
    add("--horizon", type=float, default=5.0, metavar="S",
        help="simulated time per cell (default 5; over the 1 s settling window)")
    options.add_json(parser, help="write the map as JSON")
    add("--plot", metavar="PATH.png", help="draw the map and the catching slab as a PNG")
    add("--uncertainty", metavar="FILE",
        help="also draw --plants rigs from the [uncertainty] table of FILE (identify --out) "
             "and write per cell the probability that the loop catches it; the model is "
             "FILE's parameters unless --params or --preset is given")
    add("--plants", type=int, default=DEFAULT_PLANTS, metavar="M",
        help=f"plants drawn per cell with --uncertainty (default {DEFAULT_PLANTS})")
    options.add_seed(parser, default=0, high=options.MAX_SEED,
                     help="seed of the plants drawn with --uncertainty (default 0)")
    options.add_pendulum_sensor(parser)
    add_long_work_options(parser)
    parser.set_defaults(func=run)


DEFAULT_PLANTS = 32
"""Plants ``--uncertainty`` draws per cell: a probability to ±0.09 (one standard error at
p = 0.5) in about the time of 33 maps."""
MAX_PLANTS = 10_000
"""Most plants ``--plants`` takes."""


def grid(option: str, text: str) -> np.ndarray:
    """``A:B:N`` → N evenly spaced values from A to B; a UserError naming ``option`` if bad."""
    parts = text.split(":")
    if len(parts) != 3:
        raise UserError(f"{option}: expected A:B:N such as -0.3:0.3:64, got {text!r}")
    try:
        low, high = float(parts[0]), float(parts[1])
    except ValueError:
        raise UserError(f"{option}: A and B must be numbers, got {text!r}") from None
    if not (math.isfinite(low) and math.isfinite(high)):
        raise UserError(f"{option}: A and B must be finite, got {text!r}")
    if not low < high:
        raise UserError(f"{option}: A must be below B, got {text!r}")
    try:
        count = int(parts[2])
    except ValueError:
        raise UserError(f"{option}: N must be a whole number >= 2, got {parts[2]!r}") from None
    if count < 2:
        raise UserError(f"{option}: N must be a whole number >= 2, got {count}")
    return np.linspace(low, high, count)


def run(args: argparse.Namespace) -> int:
    """Compute, print a summary, write the JSON and the plot."""
    from rwp_twin.commands.simulate import uncertainty_params
    from rwp_twin.region.map import catching_map  # numba kernels only when the command runs

    drawn_from = uncertainty_params(args)
    params = params_from_args(args) if drawn_from is None or args.params or args.preset \
        else dataclasses.replace(drawn_from, uncertainty=None)
    window = Tolerances().steady_window
    with checks.as_error(UserError):
        checks.in_range("--wheel-speed", args.wheel_speed, -MAX_SPEED, MAX_SPEED, "rad/s")
        checks.in_range("--horizon", args.horizon, window, MAX_HORIZON, "s", low_open=True)
    theta = grid("--theta", args.theta)
    theta_dot = grid("--theta-dot", args.theta_dot)
    if theta.size * theta_dot.size > MAX_CELLS:
        raise UserError(f"--theta × --theta-dot: {theta.size * theta_dot.size} cells, "
                        f"more than {MAX_CELLS}")
    if args.horizon * args.rate < 2:
        raise UserError(f"--horizon: {args.horizon:g} s at {args.rate:g} Hz is under 2 samples")
    cells = theta.size * theta_dot.size
    maps = 1
    with checks.as_error(UserError):
        checks.whole_number("--plants", args.plants, 1, MAX_PLANTS)
    if drawn_from is None and args.plants != DEFAULT_PLANTS:
        raise UserError("--plants: only with --uncertainty FILE")
    if drawn_from is not None:
        maps = args.plants + 1
    check_work(maps * cells * args.horizon * args.rate,
               f"--theta × --theta-dot × --horizon × --rate"
               f"{' × (--plants + 1)' if maps > 1 else ''}: {cells} cells × {args.horizon:g} s "
               f"× {args.rate:g} Hz{f' × {maps} maps' if maps > 1 else ''}", args.allow_long)
    plants = None
    if drawn_from is not None:
        from rwp_twin.identify.uncertainty import draw_plants

        plants, _ = draw_plants(drawn_from, args.plants, args.seed)
        plants = [dataclasses.replace(plant, sensors=params.sensors) for plant in plants]
    start = time.perf_counter()
    progress = ProgressLine.for_args("region", args)
    try:
        if plants is None:
            result = catching_map(
                params, theta, theta_dot, wheel_speed=args.wheel_speed,
                estimator=args.estimator, rate=args.rate, horizon=args.horizon,
                progress=progress, pendulum_sensor=args.pendulum_sensor,
            )
        else:
            from rwp_twin.region.map import catching_probability

            result = catching_probability(
                params, plants, theta, theta_dot, wheel_speed=args.wheel_speed,
                estimator=args.estimator, rate=args.rate, horizon=args.horizon,
                progress=progress, pendulum_sensor=args.pendulum_sensor,
            )
    finally:
        progress.close()
    elapsed = time.perf_counter() - start
    print(f"catching region: {theta.size} x {theta_dot.size} cells (theta x theta_dot), "
          f"wheel at {args.wheel_speed:g} rad/s, {args.estimator} at {args.rate:g} Hz, "
          f"horizon {args.horizon:g} s, pendulum on the {args.pendulum_sensor}")
    print(f"caught: {int(result.caught.sum())} of {cells} cells; decided early: "
          f"{int(result.decided_early.sum())}; {elapsed:.2f} s")
    print(f"catching slab (current input): |theta + {result.bound.row[1]:.4g}*theta_dot"
          f" + {result.bound.row[2]:.3g}*wheel_speed| < {result.bound.reach:.4g} rad")
    if result.probability is not None:
        p = result.probability
        print(f"probability over {result.plants} plants drawn from {args.uncertainty}: "
              f"certain (1) in {int((p == 1).sum())} cells, never (0) in {int((p == 0).sum())}, "
              f"between in {int(((p > 0) & (p < 1)).sum())}; mean {float(p.mean()):.3f}")
    if not result.rule.caught_on:
        print(f"no caught certificate: {result.rule.why_no_certificate}; caught cells ran the "
              "full horizon")
    if args.json:
        write_json(args.json, result.to_json())
    if args.plot:
        from rwp_twin.region.plot import save_region_plot

        save_region_plot(result, args.plot)
    return 0
