"""``rwp-twin run``: the real-time loop against a backend, in this process.

The loop runs at a fixed rate on the wall clock (SCHED_FIFO where the OS
grants it), shows a live one-line status on a terminal, optionally records the
run, and ends with a summary: timing, safety events, final state. While it
runs, other processes can attach by ``--name`` (dashboard, scripts). Ctrl-C or
SIGTERM stop it cleanly: zero current, recording completed.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

from rwp_twin import checks
from rwp_twin.commands import options
from rwp_twin.commands.backend_options import LoopPlant, add_backend_options, loop_plant
from rwp_twin.commands.common import (
    add_mode_options,
    add_params_options,
    check_delay,
    write_json,
)
from rwp_twin.errors import UserError
from rwp_twin.estimators import estimator_options
from rwp_twin.params import MAX_LENGTH
from rwp_twin.runtime.config import CLIENT_POLICIES, MAX_CLIENT_TIMEOUT, LoopConfig
from rwp_twin.runtime.faults import FAULTS, parse_injection
from rwp_twin.runtime.process import LoopSpec, open_loop
from rwp_twin.runtime.supervisor import SafetyLimits
from rwp_twin.runtime.tunables import Tunables, TunablesError

_EXIT_BY_SIGNAL = {"stopped by SIGINT": 130, "interrupted (SIGINT)": 130, "stopped by SIGTERM": 143}


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``run`` sub-command."""
    parser = subparsers.add_parser(
        "run",
        help="run the real-time balancing loop against a backend",
        description="The real-time loop: backend → estimator → LQR → supervisor → backend.",
    )
    add_params_options(parser)
    add_backend_options(parser)
    add = parser.add_argument
    options.add_loop_rate(parser)
    options.add_duration(parser, default=None, help="stop after S seconds (default: Ctrl-C)")
    add("--record", metavar="PATH", help="record the run into directory PATH (must not exist)")
    options.add_json(parser, help="write the end-of-run summary as JSON")
    options.add_loop_name(parser, "default", "name clients attach by (default 'default')")
    tunables = parser.add_argument_group("tunables (clients may change them while it runs)")
    add = tunables.add_argument
    options.add_estimator(tunables, default="homd-bias", help="(homd-bias)")
    add("--estimator-option", action="append", default=[], metavar="KEY=VALUE",
        help="estimator option, e.g. bias_gain=-0.033 or gains=7,12; repeatable")
    add("--gains", metavar="K1,K2,K3", help="state-feedback gains instead of the LQR design")
    add("--q", metavar="Q1,Q2,Q3", help="LQR weights on (θ, θ̇, θ̇_r) (default 0.9,0.6,0.6)")
    add("--r", type=float, metavar="R", help="LQR weight on the current (default 1)")
    add("--max-current", type=float, metavar="A", help="controller clamp (default: motor's)")
    add("--tilt-limit", type=float, default=0.3, metavar="RAD",
        help="controller cut-off and supervisor trip angle (default 0.3)")
    add("--bias", type=float, metavar="RAD", help="simulated encoder bias δ (default: params)")
    add("--noise", type=float, metavar="STD", help="simulated encoder noise σ [rad]")
    add("--diameter", type=float, metavar="M", help="flywheel disk diameter (geometry presets)")
    options.add_pendulum_sensor(tunables)
    add_mode_options(add)
    sim = parser.add_argument_group("simulated plant (--backend sim only)")
    options.add_theta0(sim, default=None, help="initial tilt (0)")
    options.add_current_lag(sim, default=None, help="current-loop time constant")
    options.add_seed(sim, default=None, help="noise seed (default: random)",
                     high=options.MAX_SEED)
    sim.add_argument("--delay", type=int, metavar="SAMPLES", help="measurement delay")
    safety = parser.add_argument_group("safety and scheduling (fixed for the run)")
    add = safety.add_argument
    options.add_loop_safety(safety)
    arming = safety.add_mutually_exclusive_group()
    arming.add_argument(
        "--arm", action="store_true",
        help="arm at start on a CAN rig: hardware moves only on this explicit choice "
        "(without it the rig stays disarmed until a client arms it)",
    )
    arming.add_argument(
        "--no-arm", action="store_true", help="start the simulated plant disarmed (a client arms)"
    )
    options.add_rt_priority(safety)
    options.add_cpu(safety)
    add("--on-clients-gone", choices=CLIENT_POLICIES, default="keep-balancing",
        help="once every client that attached has been gone for --client-timeout")
    add("--client-timeout", type=float, default=2.0, metavar="S", help="(default 2)")
    options.add_loop_process(
        safety, f"inject a backend fault at loop time S: {', '.join(FAULTS)}; repeatable"
    )
    parser.set_defaults(func=run)


def _floats(option: str, text: str | None, size: int) -> tuple[float, ...] | None:
    if text is None:
        return None
    with checks.as_error(UserError):
        return tuple(checks.number_list(option, text, size))


def _option_value(text: str) -> Any:
    """An estimator option value: JSON (number, list), else comma-separated numbers, else text."""
    try:
        return json.loads(text)
    except ValueError:
        pass
    try:
        return [float(v) for v in text.split(",")]
    except ValueError:
        return text


def _estimator_options(texts: list[str]) -> dict[str, Any]:
    options = {}
    for text in texts:
        key, sep, value = text.partition("=")
        if not sep or not key:
            raise UserError(f"--estimator-option: expected KEY=VALUE, got {text!r}")
        options[key.strip()] = _option_value(value.strip())
    return options


def _tunables(args: argparse.Namespace, params: Any) -> Tunables:
    changes: dict[str, Any] = {
        "estimator": args.estimator,
        "estimator_options": _estimator_options(args.estimator_option),
        "tilt_limit": args.tilt_limit,
        "start_mode": args.mode,
        "after_fall": args.after_fall or ("swing-up" if args.mode == "swing-up" else "stay"),
        "pendulum_sensor": args.pendulum_sensor,
    }
    optional = {
        "swing_gain": args.swing_gain,
        "swing_target": args.target_energy,
        "catch_margin": args.catch_margin,
        "K": _floats("--gains", args.gains, 3),
        "Q": _floats("--q", args.q, 3),
        "R": args.r,
        "max_current": args.max_current,
        "sensor_bias": args.bias,
        "noise_std": args.noise,
    }
    changes.update({k: v for k, v in optional.items() if v is not None})
    if args.diameter is not None:
        changes["flywheel"] = {"diameter": args.diameter, "mass": None, "inertia": None}
    elif changes.get("K") is not None:
        with checks.as_error(UserError):
            checks.stable_gains("--gains", changes["K"], params.a1, params.b1, params.b2,
                                args.rate)
    try:
        return Tunables.defaults(params, **changes)
    except TunablesError as exc:
        name = str(exc).removeprefix("tunable ").split(":")[0].split("[")[0].split(".")[0]
        option = _TUNABLE_OPTIONS.get(name)
        if option is None and name in estimator_options(args.estimator):
            option = "--estimator-option"
        raise UserError(f"{option}: {exc}" if option else str(exc)) from None


# Which option sets each tunable, to name it in a rejection.
_TUNABLE_OPTIONS = {
    "Q": "--q", "R": "--r", "K": "--gains", "max_current": "--max-current",
    "tilt_limit": "--tilt-limit", "sensor_bias": "--bias", "noise_std": "--noise",
    "flywheel": "--diameter", "estimator_options": "--estimator-option",
    "start_mode": "--mode", "after_fall": "--after-fall", "swing_gain": "--swing-gain",
    "swing_target": "--target-energy", "catch_margin": "--catch-margin",
}  # fmt: skip


# Options that act on the simulated plant only (a rig starts where it stands, and its
# encoders have the bias and noise they have).
_SIM_ONLY = {
    "--theta0": "theta0", "--seed": "seed", "--current-lag": "current_lag", "--delay": "delay",
    "--bias": "bias", "--noise": "noise",
}  # fmt: skip


def _refuse_sim_only(args: argparse.Namespace) -> None:
    for option, dest in _SIM_ONLY.items():
        if getattr(args, dest) is not None:
            raise UserError(
                f"{option}: acts on the simulated plant only, not on --backend {args.backend}"
            )


def _check(args: argparse.Namespace) -> None:
    check_delay("--delay", args.delay, args.rate)
    if args.diameter is not None:
        with checks.as_error(UserError):
            checks.non_negative("--diameter", args.diameter, MAX_LENGTH, "m")
    positive = {
        "--tilt-limit": (args.tilt_limit, math.pi, "rad"),
        "--client-timeout": (args.client_timeout, MAX_CLIENT_TIMEOUT, "s"),
    }
    with checks.as_error(UserError):
        for option, (value, high, unit) in positive.items():
            checks.positive(option, value, high, unit)
    if args.backend != "sim":
        _refuse_sim_only(args)


def _spec(args: argparse.Namespace) -> tuple[LoopSpec, LoopPlant]:
    _check(args)
    plant_choice = loop_plant(args)
    params = plant_choice.params
    rig = plant_choice.rig
    if args.pendulum_sensor == "accelerometers" and rig is not None \
            and rig.accelerometers is None:
        raise UserError(f"--pendulum-sensor accelerometers: the rig file {rig.path} has no "
                        "[accelerometers] section (the frame its pendulum's boards send; "
                        "docs/can.md)")
    try:
        limits = SafetyLimits.for_params(
            params,
            tilt_limit=args.tilt_limit,
            stale_limit=args.stale_limit,
            wheel_speed_limit=args.wheel_speed_limit,
        )
        config = LoopConfig(
            rate=args.rate,
            duration=args.duration,
            rt_priority=args.rt_priority,
            cpu=args.cpu,
            limits=limits,
            on_clients_gone=args.on_clients_gone,
            client_timeout=args.client_timeout,
            arm=_arm_at_start(args),
            status_interval=0.25,
        )
    except ValueError as exc:
        raise UserError(str(exc)) from None
    plant = {"theta0": args.theta0, "rng_seed": args.seed, "current_lag": args.current_lag,
             "delay_samples": args.delay}
    if args.backend == "sim":
        options = {k: v for k, v in plant.items() if v is not None}
        if args.pendulum_sensor == "accelerometers":
            options["accelerometers"] = True
    else:
        options = {"rig": args.rig}
    spec = LoopSpec(
        params=params,
        tunables=_tunables(args, params),
        config=config,
        name=args.name,
        backend=args.backend,
        backend_options=options,
        record=args.record,
        inject=tuple(parse_injection(text) for text in args.inject),
    )
    return spec, plant_choice


def _arm_at_start(args: argparse.Namespace) -> bool:
    """The simulated plant arms unless --no-arm; real hardware only with --arm."""
    if args.backend == "sim":
        if args.arm:
            raise UserError("--arm: only with --backend can (the simulated plant arms by default)")
        return not args.no_arm
    return args.arm


def run(args: argparse.Namespace) -> int:
    """Run the loop; print (and with --json write) the summary. Exit 1 on a fault."""
    spec, plant_choice = _spec(args)
    status = sys.stderr if sys.stderr.isatty() and not args.no_status else None
    with open_loop(spec, realtime=True, status_stream=status) as engine:
        summary = engine.run_realtime()
    if status is not None:
        status.write("\n")
    summary["recording"] = spec.record
    summary["parameters"] = plant_choice.source
    print(format_summary(summary))
    if args.json:
        write_json(args.json, summary)
    if summary["faulted"]:
        print(f"rwp-twin run: error: {summary['stop_reason']}", file=sys.stderr)
        return 1
    return _EXIT_BY_SIGNAL.get(summary["stop_reason"], 0)


def format_summary(summary: dict[str, Any]) -> str:
    """The end-of-run summary as text."""
    timing = summary["timing"]
    late, compute, period = timing["lateness_us"], timing["compute_us"], timing["period_us"]
    final = summary["final"]
    lines = [
        f"run: {summary['duration']:.2f} s at {summary['rate']:g} Hz on "
        f"{summary['backend']['backend']}; stopped: {summary['stop_reason']}",
        f"  parameters: {summary.get('parameters', 'as given')}",
        f"  scheduling: {summary['realtime']['message']}",
        f"  ticks {timing['ticks']}, overruns {timing['overruns']}, "
        f"ticks > 1 period late {timing['late_ticks']} ({100 * timing['late_fraction']:.3f} %)",
        f"  lateness [µs]: p50 {late['p50']:.1f}  p99 {late['p99']:.1f}  "
        f"p99.9 {late['p999']:.1f}  max {late['max']:.1f}",
        f"  compute  [µs]: p50 {compute['p50']:.1f}  p99 {compute['p99']:.1f}  "
        f"max {compute['max']:.1f}",
        f"  period   [µs]: mean {period['mean']:.2f}  std {period['std']:.2f}  "
        f"min {period['min']:.1f}  max {period['max']:.1f}",
    ]
    window = summary.get("timing_window")
    if window is not None:
        wl = window["lateness_us"]
        lines.append(
            f"  (the whole run; a client's timing reset began a window at t "
            f"{window['since_t']:.2f} s: {window['ticks']} ticks, overruns "
            f"{window['overruns']}, lateness p99 {wl['p99']:.1f}  max {wl['max']:.1f} µs)"
        )
    lines += _bus_lines(summary["backend"], summary["ticks"])
    dropped = summary.get("safety_events_dropped", 0)
    kept = f" ({dropped} in the middle not kept)" if dropped else ""
    total = summary.get("safety_events_total", len(summary["safety_events"]))
    lines.append(f"  safety events: {total}{kept}")
    lines += [
        f"    t {e['t']:8.3f} s  {e['what']}: {e['reason']}" for e in summary["safety_events"]
    ]
    est = final["estimate"]
    lines.append(
        f"  final: {final['mode']}, controller {final.get('controller_mode', 'balance')}"
        f"{_balance_note(final.get('balance_start'))}, current {final['current']:+.3f} A; "
        f"estimate θ "
        f"{est['theta']:+.5f} rad, θ̇ {est['theta_dot']:+.4f} rad/s, θ̇r "
        f"{est['wheel_speed']:+.3f} rad/s{_bias_note(est['bias'])}"
    )
    truth = final["true_state"]
    if truth is not None:
        # The plant's state as the last reading saw it: the zero current the loop sent on
        # its way out came after that reading, so its I is the current flowing then.
        lines.append(
            f"  true at the last reading (before the exit's zero current): θ "
            f"{truth['theta']:+.5f} rad, θ̇ {truth['theta_dot']:+.4f} rad/s, "
            f"θ̇r {truth['wheel_speed']:+.3f} rad/s, I {truth['current']:+.3f} A"
        )
    if summary.get("recording"):
        lines.append(f"  recording: {summary['recording']}")
    return "\n".join(lines)


def _balance_note(start: float | None) -> str:
    """ " (balancing since t s)" on the controller's clock, or nothing."""
    return "" if start is None else f" (balance began {start:.2f} s)"


def _bus_lines(backend: dict[str, Any], ticks: int) -> list[str]:
    """A CAN rig's feedback figures (nothing for a backend without them)."""
    if "round_trip_us" not in backend:
        return []
    rtt, age, stale = backend["round_trip_us"], backend["feedback_age_us"], backend["late_polls"]
    return [
        f"  bus: {backend['bus']}; stale ticks {stale} ({100 * stale / max(ticks, 1):.3f} %)",
        f"  round trip [µs]: p50 {rtt['p50']:.0f}  p99 {rtt['p99']:.0f}  ({rtt['samples']} "
        f"commands); feedback age [µs]: p50 {age['p50']:.0f}  p99 {age['p99']:.0f}",
    ]


def _bias_note(bias: float | None) -> str:
    """The estimate's bias for the summary; nothing for an estimator that has none (NaN, or
    None once through JSON), so no line reads "bias nan"."""
    if bias is None or math.isnan(bias):
        return " (this estimator has no bias state)"
    return f", bias {bias:+.5f} rad"
