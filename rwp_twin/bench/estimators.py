"""``rwp-twin bench estimators``: cost of one estimator + controller tick, and chatter figures.

Tick cost: a compiled loop calls ``estimator_step`` then ``control_current``
once per sample on recorded quantised measurements; the median over repeats
is divided by the number of ticks. Baseline, in the same run: the same tick
(two Euler HOMDs and the clamped LQR) written in plain Python. Chatter: the
velocity-error figures of :mod:`rwp_twin.bench.chatter` for both
discretisations.
"""

from __future__ import annotations

import argparse
import math

import numpy as np
from numba import njit

from rwp_twin.bench.chatter import error_figures, prescribed_motion, quantise, run_estimator
from rwp_twin.bench.timing import median, time_repeats
from rwp_twin.commands import options
from rwp_twin.commands.common import add_params_options, params_from_args
from rwp_twin.control.lqr import ControllerConfig, control_current
from rwp_twin.errors import UserError
from rwp_twin.estimators import (
    ESTIMATE_SIZE,
    ESTIMATOR_NAMES,
    STATE_SIZE,
    HomdEstimator,
    estimator_reset,
    estimator_step,
    make_estimator,
)
from rwp_twin.params import Params


@njit(cache=True)
def _ticks(
    kind: int,
    est_params: np.ndarray,
    ctrl: np.ndarray,
    y_theta: np.ndarray,
    y_wheel: np.ndarray,
    dt: float,
) -> float:
    state = np.zeros(STATE_SIZE)
    out = np.zeros(ESTIMATE_SIZE)
    estimator_reset(kind, state, est_params, y_theta[0], y_wheel[0])
    current = 0.0
    total = 0.0
    for k in range(1, y_theta.shape[0]):
        estimator_step(kind, state, est_params, y_theta[k], y_wheel[k], current, dt, out)
        current = control_current(ctrl, out[0], out[1], out[2])
        total += current
    return total


def _python_tick_loop(
    params: Params, ctrl: ControllerConfig, y_theta: np.ndarray, y_wheel: np.ndarray, dt: float
) -> float:
    """The baseline: two Euler HOMDs (α = 0.75, k = (7, 12)) and the LQR, in plain Python."""
    a1, b1, b2 = params.a1, params.b1, params.b2
    k1, k2, alpha = 7.0, 12.0, 0.75
    beta = 2 * alpha - 1
    (c1, c2, c3), limit = ctrl.K, ctrl.max_current
    p1, p2, w1, w2 = float(y_theta[0]), 0.0, float(y_wheel[0]), 0.0
    current = total = 0.0
    for y, yw in zip(y_theta[1:].tolist(), y_wheel[1:].tolist(), strict=True):
        e = p1 - y
        p1, p2 = (
            p1 + dt * (p2 - k1 * math.copysign(abs(e) ** alpha, e)),
            p2 + dt * (b1 * current + a1 * math.sin(y) - k2 * math.copysign(abs(e) ** beta, e)),
        )
        e = w1 - yw
        w1, w2 = (
            w1 + dt * (w2 - k1 * math.copysign(abs(e) ** alpha, e)),
            w2 + dt * (b2 * current - a1 * math.sin(y) - k2 * math.copysign(abs(e) ** beta, e)),
        )
        current = max(-limit, min(limit, -(c1 * p1 + c2 * p2 + c3 * w2)))
        total += current
    return total


def _measurements(params: Params, dt: float, ticks: int) -> tuple[np.ndarray, np.ndarray]:
    motion = prescribed_motion(params, dt, ticks * dt, amplitude=0.01, frequency=0.5)
    return (
        quantise(motion.theta, params.sensors.pendulum_cpr),
        quantise(motion.wheel, params.sensors.wheel_cpr),
    )


def tick_costs(params: Params, dt: float, ticks: int, repeats: int) -> dict[str, float]:
    """Median cost of one tick [s] per estimator and discretisation, and of the Python baseline."""
    y_theta, y_wheel = _measurements(params, dt, ticks)
    ctrl = ControllerConfig.from_params(params)
    ctrl_array = ctrl.as_array()
    costs: dict[str, float] = {}
    for name in ESTIMATOR_NAMES:
        schemes = ("euler", "implicit") if name not in ("true", "finite-difference") else ("",)
        for scheme in schemes:
            options = {"discretization": scheme} if scheme else {}
            est = make_estimator(name, params, dt, **options)
            p = est.params_array()
            _ticks(est.kind, p, ctrl_array, y_theta[:3], y_wheel[:3], dt)  # compile or load
            times = time_repeats(
                lambda k=est.kind, p=p: _ticks(k, p, ctrl_array, y_theta, y_wheel, dt), repeats
            )
            costs[f"{name} {scheme}".strip()] = median(times) / (ticks - 1)
    short = max(2, ticks // 20)
    times = time_repeats(
        lambda: _python_tick_loop(params, ctrl, y_theta[:short], y_wheel[:short], dt), repeats
    )
    costs["python baseline (homd euler)"] = median(times) / (short - 1)
    return costs


def chatter_table(params: Params, rates: tuple[float, ...], scales: tuple[float, ...]) -> list[str]:
    """One line per (rate, gain scale λ, k = (7λ, 12λ²)): error figures for both schemes."""
    lines = []
    for rate in rates:
        dt = 1.0 / rate
        moving = prescribed_motion(params, dt, 10.0, amplitude=0.02, frequency=0.5)
        rest = prescribed_motion(params, dt, 10.0, amplitude=0.0)
        for scale in scales:
            gains = (7.0 * scale, 12.0 * scale**2)
            cells = [f"{rate:6.0f} Hz  lambda={scale:<4g}"]
            cpr = (params.sensors.pendulum_cpr, params.sensors.wheel_cpr)
            for scheme in ("euler", "implicit"):
                est = HomdEstimator(
                    params, dt, gains=gains, wheel_gains=gains, discretization=scheme
                )
                f = error_figures(moving, run_estimator(est, moving, *cpr), settle=3.0)
                r = error_figures(rest, run_estimator(est, rest, *cpr, initial_error=0.05), 5.0)
                cells.append(
                    f"{scheme:>8}: hf {f['pendulum_hf_rms']:.2e} rms {f['pendulum_rms']:.2e} "
                    f"wheel rms {f['wheel_rms']:.2e} rest peak {r['pendulum_peak']:.1e}"
                )
            lines.append("  ".join(cells))
    return lines


def register(targets: argparse._SubParsersAction) -> None:
    """Add the ``estimators`` bench target."""
    parser = targets.add_parser(
        "estimators", help="cost of an estimator+controller tick; HOMD chatter figures"
    )
    add_params_options(parser)
    options.add_simulated_rate(parser, help="sample rate [Hz], 10–100000 (1000)")
    parser.add_argument("--ticks", type=int, default=200_000, help="ticks per timing (200000)")
    options.add_repeats(parser, 7, "timings per figure (7)")
    parser.add_argument("--no-chatter", action="store_true", help="skip the chatter table")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Print the tick costs and, unless --no-chatter, the chatter table."""
    if args.ticks < 100:
        raise UserError(f"--ticks: must be >= 100, got {args.ticks!r}")
    params = params_from_args(args)
    costs = tick_costs(params, 1.0 / args.rate, args.ticks, args.repeats)
    baseline = costs["python baseline (homd euler)"]
    print(f"estimator + controller tick, median of {args.repeats} x {args.ticks} ticks")
    for name, cost in costs.items():
        print(f"  {name:<30} {cost * 1e9:9.1f} ns   baseline/this {baseline / cost:8.1f}")
    if not args.no_chatter:
        print("HOMD velocity error, quantised encoders (rad/s); gains k = (7*lambda, 12*lambda^2)")
        for line in chatter_table(params, (args.rate, args.rate / 5.0), (1.0, 3.0, 10.0, 30.0)):
            print("  " + line)
    return 0
