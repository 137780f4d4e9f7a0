"""``rwp-twin simulate``: one closed-loop run on the simulated plant; summary and JSON."""

from __future__ import annotations

import argparse
import dataclasses
import math
from typing import Any

import numpy as np

from rwp_twin import checks
from rwp_twin.commands import options
from rwp_twin.commands.common import (
    MAX_SPEED,
    add_mode_options,
    add_params_options,
    check_delay,
    params_from_args,
    write_json,
)
from rwp_twin.commands.region import ProgressLine, add_long_work_options, check_work
from rwp_twin.control.lqr import ControllerConfig
from rwp_twin.control.swing_up import SwingUpLaw
from rwp_twin.errors import UserError
from rwp_twin.estimators import make_estimator
from rwp_twin.params import MAX_CPR, Params
from rwp_twin.plant.simulated import with_coulomb
from rwp_twin.runtime.command_handler import MAX_KICK
from rwp_twin.sim.metrics import LoopMetrics, Tolerances, estimation_errors, loop_metrics
from rwp_twin.sim.runner import Trajectory, simulate
from rwp_twin.sim.trials import MonteCarloResult, balanced_from, swing_up_monte_carlo

_ESTIMATE_SERIES = ("theta_hat", "theta_dot_hat", "wheel_speed_hat", "bias_hat")


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``simulate`` sub-command."""
    parser = subparsers.add_parser(
        "simulate",
        help="run the balancing loop on the simulated plant",
        description="Closed loop: simulated plant → encoders → estimator → LQR, headless.",
    )
    add_params_options(parser)
    add = parser.add_argument
    options.add_estimator(
        parser, default="homd-bias", help="velocity/bias estimator (default: homd-bias)"
    )
    add(
        "--discretization",
        choices=("implicit", "euler"),
        help="differentiator scheme of the HOMD-based estimators (default: theirs)",
    )
    options.add_theta0(parser, default=0.02, help="initial tilt (default 0.02)")
    add("--theta-dot0", type=float, default=0.0, metavar="RAD/S", help="initial tilt rate")
    add("--wheel-speed0", type=float, default=0.0, metavar="RAD/S", help="initial wheel speed")
    add("--bias", type=float, metavar="RAD", help="pendulum encoder bias δ (default: params)")
    add("--noise", type=float, metavar="STD", help="encoder noise σ [rad] (default: params)")
    add("--pendulum-cpr", type=int, metavar="N", help="pendulum encoder counts/rev (0 = ideal)")
    add("--wheel-cpr", type=int, metavar="N", help="motor encoder counts/rev (0 = ideal)")
    options.add_simulated_rate(parser)
    options.add_duration(parser, default=10.0, help="run length (default 10)")
    options.add_seed(parser, default=0, help="noise seed (default 0)", high=options.MAX_SEED)
    add(
        "--kick",
        action="append",
        default=[],
        metavar="T:IMPULSE",
        help="angular impulse [N·m·s] on the pendulum at time T [s]; repeatable",
    )
    options.add_current_lag(parser, default=0.0, high=MAX_SIMULATED_LAG,
                            help="current-loop time constant (default 0 = ideal)")
    add("--delay", type=int, metavar="SAMPLES", help="measurement delay (default 0)")
    add("--coulomb-pendulum", type=float, default=0.0, metavar="NM", help="pivot Coulomb friction")
    add("--coulomb-wheel", type=float, default=0.0, metavar="NM", help="bearing Coulomb friction")
    add("--gains", metavar="K1,K2,K3", help="state-feedback gains instead of the LQR design")
    add("--friction-compensation", action="store_true",
        help="add the bearing's friction torque at the estimated wheel speed, over k, to the "
        "LQR's current (before the clamp): the cure of a Coulomb bearing's limit cycle")
    add("--controller", metavar="c:DIR",
        help="run an exported C controller (rwp-twin export c --out DIR) in place of the "
        "Python step: its estimator, gains, modes and rate are the export's")
    options.add_json(parser, help="write gains, metrics and time series as JSON")
    options.add_pendulum_sensor(parser)
    modes = parser.add_argument_group("controller modes and swing-up (docs/swing-up.md)")
    add = modes.add_argument
    add_mode_options(add, target_default=1.0, margin_default=0.3)
    add("--monte-carlo", type=int, metavar="N",
        help="instead of one run: N swing-ups from hanging on plants off the model by "
        "±--spread (noise --noise, default 1e-4 rad; delay --delay, default 1 sample)")
    add("--spread", type=float, default=0.1, metavar="FRACTION",
        help="Monte Carlo parameter error between model and plant (default 0.1)")
    add("--uncertainty", metavar="FILE",
        help="Monte Carlo: draw the plants from the [uncertainty] table of FILE (identify "
             "--out) instead of ±--spread; the model is FILE's parameters unless --params or "
             "--preset is given")
    add("--within", type=float, default=15.0, metavar="S",
        help="Monte Carlo: balanced by this time counts (default 15)")
    add("--hold", type=float, default=5.0, metavar="S",
        help="balanced: |θ| < 0.02 rad for this long (default 5)")
    add_long_work_options(modes)
    # No --mode given: balance for one run, swing-up for --monte-carlo (_check resolves it).
    for action in parser._actions:
        if action.dest == "mode":
            action.default = None
            action.help = (f"{action.help} (default balance; swing-up with --monte-carlo, whose "
                           "runs start hanging)")
    parser.set_defaults(func=run)


MAX_SIMULATED_LAG = 1.0
"""Slowest current loop ``simulate`` takes [s]: a headless study may go past a real drive's
(the loop's limit, options.MAX_CURRENT_LAG, is 0.05 s)."""
MAX_SAMPLES = 2_000_000
"""Most samples one run may ask for: its time series then take about 0.5 GB."""


def _check(args: argparse.Namespace) -> None:
    if args.mode is None:
        args.mode = "swing-up" if args.monte_carlo is not None else "balance"
    elif args.monte_carlo is not None and args.mode != "swing-up":
        # Its runs start hanging at rest: a balance or idle controller never leaves the bottom.
        raise UserError(f"--monte-carlo: N swing-ups from hanging need --mode swing-up "
                        f"(got --mode {args.mode}, which never leaves the bottom)")
    with checks.as_error(UserError):
        samples = args.duration * args.rate
        if samples < 2:
            raise UserError(f"--duration: {args.duration} s at {args.rate} Hz is under 2 samples")
        if samples > MAX_SAMPLES:
            raise UserError(
                f"--duration: {args.duration:g} s at {args.rate:g} Hz is {samples:.3g} samples, "
                f"more than the {MAX_SAMPLES} one run may hold"
            )
        checks.in_range("--theta-dot0", args.theta_dot0, -MAX_SPEED, MAX_SPEED, "rad/s")
        checks.in_range("--wheel-speed0", args.wheel_speed0, -MAX_SPEED, MAX_SPEED, "rad/s")
        if args.bias is not None:
            checks.in_range("--bias", args.bias, -math.pi, math.pi, "rad")
        if args.noise is not None:
            checks.non_negative("--noise", args.noise, 1.0, "rad")
        for option, value in (("--pendulum-cpr", args.pendulum_cpr),
                              ("--wheel-cpr", args.wheel_cpr)):
            if value is not None:
                checks.whole_number(option, value, 0, MAX_CPR)
        check_delay("--delay", args.delay, args.rate)
        if args.swing_gain is not None:
            checks.non_negative("--swing-gain", args.swing_gain, 10.0, "A·s³/rad³")
        checks.in_range("--target-energy", args.target_energy, 0.0, 2.0)
        checks.in_range("--catch-margin", args.catch_margin, 0.0, 0.95)
        if args.monte_carlo is not None:
            checks.whole_number("--monte-carlo", args.monte_carlo, 1, 100_000)
            checks.in_range("--spread", args.spread, 0.0, 0.5, high_open=True)
            checks.positive("--within", args.within, 3600.0, "s")
        checks.positive("--hold", args.hold, 3600.0, "s")
        checks.non_negative("--coulomb-pendulum", args.coulomb_pendulum, 100.0, "N·m")
        checks.non_negative("--coulomb-wheel", args.coulomb_wheel, 100.0, "N·m")
    if args.uncertainty is not None and args.monte_carlo is None:
        raise UserError("--uncertainty: only with --monte-carlo N")
    if args.monte_carlo is not None:
        check_work(args.monte_carlo * (args.within + args.hold) * args.rate,
                   f"--monte-carlo × (--within + --hold) × --rate: {args.monte_carlo} runs × "
                   f"{args.within + args.hold:g} s × {args.rate:g} Hz", args.allow_long)


def _kicks(texts: list[str], duration: float) -> list[tuple[float, float]]:
    kicks = []
    for text in texts:
        time_text, sep, impulse_text = text.partition(":")
        try:
            if not sep:
                raise ValueError
            time, impulse = float(time_text), float(impulse_text)
        except ValueError:
            raise UserError(f"--kick: expected T:IMPULSE such as 2.0:0.01, got {text!r}") from None
        with checks.as_error(UserError):
            checks.in_range(f"--kick {text}: time", time, 0.0, duration, "s", high_open=True)
            checks.in_range(f"--kick {text}: impulse", impulse, -MAX_KICK, MAX_KICK, "N·m·s")
        kicks.append((time, impulse))
    return kicks


def _modes(args: argparse.Namespace) -> dict[str, Any]:
    """The controller's mode settings from the options."""
    after_fall = args.after_fall
    if after_fall is None:
        after_fall = "swing-up" if args.mode == "swing-up" else "stay"
    law = None
    if args.swing_gain is not None or args.target_energy != 1.0:
        gain = SwingUpLaw.gain if args.swing_gain is None else args.swing_gain
        law = SwingUpLaw(gain=gain, target_factor=args.target_energy)
    return {"start_mode": args.mode, "after_fall": after_fall, "swing_up": law,
            "catch_margin": args.catch_margin}


def _controller(args: argparse.Namespace, params: Params, dt: float) -> ControllerConfig:
    modes: dict[str, Any] = dict(_modes(args))
    if args.friction_compensation:
        modes["friction_compensation"] = True
    if args.gains is None:
        return ControllerConfig.from_params(params, dt=dt, **modes)
    with checks.as_error(UserError):
        gains = checks.number_list("--gains", args.gains, 3)
        stable = checks.stable_gains("--gains", gains, params.a1, params.b1, params.b2, 1 / dt)
    return ControllerConfig.from_params(params, K=np.array(stable), **modes)


def _with_sensors(args: argparse.Namespace, params: Params) -> Params:
    changes = {
        "pendulum_bias": args.bias,
        "noise_std": args.noise,
        "pendulum_cpr": args.pendulum_cpr,
        "wheel_cpr": args.wheel_cpr,
    }
    changes = {key: value for key, value in changes.items() if value is not None}
    return dataclasses.replace(params, sensors=dataclasses.replace(params.sensors, **changes))


def series(trajectory: Trajectory) -> dict[str, Any]:
    """Time series for JSON: truth, applied current and the estimates the estimator makes."""
    data: dict[str, Any] = {
        "t": trajectory.t,
        "theta": trajectory.theta,
        "theta_dot": trajectory.theta_dot,
        "wheel_speed": trajectory.wheel_speed,
        "current": trajectory.current,
        "command": trajectory.command,
        "y_theta": trajectory.measurement[:, 0],
        "y_wheel": trajectory.measurement[:, 1],
    }
    made = estimation_errors(trajectory)
    for column, (name, quantity) in enumerate(
        zip(_ESTIMATE_SERIES, ("theta", "theta_dot", "wheel_speed", "bias"), strict=True)
    ):
        if quantity in made:
            data[name] = trajectory.estimate[:, column]
    return data


def run(args: argparse.Namespace) -> int:
    """Simulate, print a summary, optionally write JSON."""
    _check(args)
    drawn_from = uncertainty_params(args)
    model = params_from_args(args) if drawn_from is None or args.params or args.preset \
        else dataclasses.replace(drawn_from, uncertainty=None)
    # The --coulomb-* torques are the rig's: the model the estimator and the friction
    # compensation know gets them too (one law everywhere, issue 17 item 2).
    params = with_coulomb(_with_sensors(args, model), args.coulomb_pendulum, args.coulomb_wheel)
    kicks = _kicks(args.kick, args.duration)
    dt = 1.0 / args.rate
    if args.controller is not None:
        if args.pendulum_sensor != "encoder":
            raise UserError("--pendulum-sensor accelerometers: not with --controller yet")
        trajectory, controller = _run_exported(args, params, kicks)
    else:
        controller = _controller(args, params, dt)
        if args.monte_carlo is not None:
            return _monte_carlo(args, params, controller, drawn_from)
        options = {} if args.discretization is None else {"discretization": args.discretization}
        estimator = make_estimator(args.estimator, params, dt, **options)
        trajectory = simulate(
            params,
            estimator=estimator,
            controller=controller,
            rate=args.rate,
            duration=args.duration,
            theta0=args.theta0,
            theta_dot0=args.theta_dot0,
            wheel_speed0=args.wheel_speed0,
            kicks=kicks,
            rng_seed=args.seed,
            current_lag=args.current_lag,
            delay_samples=args.delay or 0,
            coulomb_pendulum=args.coulomb_pendulum,
            coulomb_wheel=args.coulomb_wheel,
            pendulum_sensor=args.pendulum_sensor,
        )
    metrics = loop_metrics(trajectory)
    gains = np.asarray(controller.K, dtype=float)
    bias = params.sensors.pendulum_bias
    predicted = -bias * gains[0] / gains[2] + 0.0  # + 0.0: no "-0" for δ = 0
    _print_summary(args, params, gains, predicted, metrics)
    balanced = balanced_from(trajectory.t, trajectory.theta, hold=args.hold)
    _print_modes(trajectory, balanced, args.hold)
    if controller.start_mode == "balance" and metrics.max_abs_theta > controller.tilt_limit:
        print(
            f"FELL               |θ| passed the {controller.tilt_limit:g} rad tilt limit, "
            "where the controller cuts the current"
        )
    if args.json:
        write_json(
            args.json,
            {
                "estimator": args.estimator,
                "controller": args.controller or "python",
                "rate": args.rate,
                "duration": args.duration,
                "theta0": args.theta0,
                "bias": bias,
                "seed": args.seed,
                "params": params.to_dict(),
                "K": gains,
                "predicted_wheel_speed": predicted,
                "metrics": metrics.to_dict(),
                "fell": metrics.max_abs_theta > controller.tilt_limit,
                "start_mode": controller.start_mode,
                "after_fall": controller.after_fall,
                "balance_start": trajectory.balance_start,
                "balanced_from": balanced,
                **series(trajectory),
                "controller_mode": trajectory.mode_names,
            },
        )
    return 0


def _run_exported(
    args: argparse.Namespace, params: Params, kicks: list[tuple[float, float]]
) -> tuple[Trajectory, ControllerConfig]:
    """``--controller c:DIR``: the run with the exported C as the loop step, and the
    controller the export holds (for the summary)."""
    from rwp_twin.export.loop import controller_folder, simulate_c

    if args.monte_carlo is not None:
        raise UserError("--controller: runs one loop; drop --monte-carlo")
    folder = controller_folder(args.controller)
    trajectory, info = simulate_c(
        folder, params, rate=args.rate, duration=args.duration, theta0=args.theta0,
        theta_dot0=args.theta_dot0, wheel_speed0=args.wheel_speed0, kicks=kicks,
        rng_seed=args.seed, current_lag=args.current_lag, delay_samples=args.delay or 0,
        coulomb_pendulum=args.coulomb_pendulum, coulomb_wheel=args.coulomb_wheel,
    )
    args.estimator = info.estimator
    controller = ControllerConfig.from_params(
        params, K=np.array(info.K), start_mode=info.start_mode, after_fall=info.after_fall
    )
    return trajectory, controller


def _print_modes(trajectory: Trajectory, balanced: float | None, hold: float) -> None:
    """The controller's modes over the run, and when it balanced."""
    modes = trajectory.mode
    if modes is None or len(modes) == 0:
        return
    changes = np.flatnonzero(np.diff(modes) != 0) + 1
    steps = [f"{trajectory.mode_names[0]} {trajectory.t[0]:.2f} s"]
    steps += [f"{trajectory.mode_names[i]} {trajectory.t[i]:.2f} s" for i in changes[:8]]
    more = f" (+{len(changes) - 8} more)" if len(changes) > 8 else ""
    print(f"controller modes   {' → '.join(steps)}{more}")
    start = trajectory.balance_start
    print(f"balance began      {_fmt(None if math.isnan(start) else start, 's')}")
    print(f"balanced           {_fmt(balanced, 's')}  (|θ| < 0.02 rad for {hold:g} s from then)")


def uncertainty_params(args: argparse.Namespace) -> Params | None:
    """The ``--uncertainty FILE`` parameters, which must carry an [uncertainty] table (None
    without the option); a bad file is a one-line ParameterError naming it."""
    if getattr(args, "uncertainty", None) is None:
        return None
    from rwp_twin.params import load_params

    drawn_from = load_params(args.uncertainty)
    if drawn_from.uncertainty is None:
        raise UserError(f"--uncertainty {args.uncertainty}: no [uncertainty] table (write the "
                        "file with rwp-twin identify --out)")
    return drawn_from


def _monte_carlo(args: argparse.Namespace, params: Params, controller: ControllerConfig,
                 drawn_from: Params | None = None) -> int:
    """``--monte-carlo N``: swing-ups from hanging on perturbed plants; summary and JSON."""
    noise = 1e-4 if args.noise is None else args.noise
    delay = 1 if args.delay is None else args.delay
    plants, draws = None, None
    if drawn_from is not None:
        from rwp_twin.identify.uncertainty import draw_plants

        plants, draws = draw_plants(drawn_from, args.monte_carlo, args.seed)
    progress = ProgressLine.for_args("Monte Carlo", args)
    try:
        result = _monte_carlo_runs(args, params, controller, noise, delay, progress, plants)
    finally:
        progress.close()
    times = result.swing_up_times()
    spread = f"±{args.spread:g} off the model" if drawn_from is None else \
        f"drawn from the covariance of {args.uncertainty}"
    print(f"Monte Carlo        {args.monte_carlo} swing-ups from hanging, plant {spread}, "
          f"noise σ {noise:g} rad, delay {delay} sample(s), {args.estimator} at "
          f"{args.rate:g} Hz")
    print(f"balanced by {args.within:g} s  {100 * result.success_rate:.1f} %  "
          f"(|θ| < 0.02 rad from then to the end, {args.within + args.hold:g} s)")
    if times:
        print("swing-up time [s]  " + "  ".join(f"{k} {v:.2f}" for k, v in times.items()))
    print(f"max wheel speed    {np.max(result.max_wheel_speed):.1f} rad/s")
    if args.json:
        drawn = {} if drawn_from is None or drawn_from.uncertainty is None else {
            "uncertainty": {"file": args.uncertainty, "names": drawn_from.uncertainty.names,
                            "draws": draws}}
        write_json(args.json, {"params": params.to_dict(), "K": list(controller.K),
                               **drawn,
                               "spread": None if drawn else args.spread,
                               "noise": noise, "delay": delay,
                               "estimator": args.estimator, "rate": args.rate,
                               "seed": args.seed, **result.to_dict()})
    return 0


def _monte_carlo_runs(
    args: argparse.Namespace, params: Params, controller: ControllerConfig, noise: float,
    delay: int, progress: ProgressLine, plants: list[Params] | None = None,
) -> MonteCarloResult:
    """The swing-ups the options describe, reporting to ``progress``."""
    return swing_up_monte_carlo(
        params,
        controller,
        runs=args.monte_carlo,
        spread=args.spread,
        estimator=args.estimator,
        rate=args.rate,
        noise=noise,
        delay_samples=delay,
        within=args.within,
        hold=args.hold,
        seed=args.seed,
        progress=progress,
        plants=plants,
        pendulum_sensor=args.pendulum_sensor,
    )


def _fmt(value: float | None, unit: str) -> str:
    return "not reached" if value is None else f"{value:.4g} {unit}"


def _print_summary(
    args: argparse.Namespace,
    params: Params,
    gains: np.ndarray,
    predicted: float,
    metrics: LoopMetrics,
) -> None:
    print(f"estimator          {args.estimator}  at {args.rate:g} Hz for {args.duration:g} s")
    print(f"K                  {gains[0]:.6g}, {gains[1]:.6g}, {gains[2]:.6g}")
    print(f"bias δ             {params.sensors.pendulum_bias:.6g} rad")
    print(f"predicted wheel    {predicted:.6g} rad/s  (−δ·k1/k3)")
    print(f"steady wheel speed {metrics.steady_wheel_speed:.6g} rad/s  (mean over last 1 s)")
    band = Tolerances().settle_theta
    print(f"settling time      {_fmt(metrics.settling_time, 's')}  (|θ| ≤ {band:g} rad for good)")
    print(f"max |θ|            {metrics.max_abs_theta:.4g} rad")
    print(f"RMS current        {metrics.rms_current:.4g} A")
    units = {"theta": "rad", "theta_dot": "rad/s", "wheel_speed": "rad/s", "bias": "rad"}
    for name, time in metrics.convergence_time.items():
        error = metrics.final_estimate_error[name]
        print(f"converged {name:<12} {_fmt(time, 's'):<11}  final error {error:+.3g} {units[name]}")
