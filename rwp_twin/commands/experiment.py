"""``rwp-twin experiment chirp|steps|free-swing``: an identification experiment through the loop.

The same real-time loop as ``rwp-twin run`` (engine, backend, supervisor,
recorder), with the open-loop current profile of :mod:`rwp_twin.experiments.profile`
in place of the controller and the experiment's envelope on the supervisor: the
current clamp, the wheel fade below the wheel-speed trip, a tilt band around
hanging, the duration. Zero current at the end and on every fault; the recording
(``--record DIR``) is what ``rwp-twin identify DIR`` reads. docs/identification.md,
"Running an experiment".
"""

from __future__ import annotations

import argparse
import math
import sys
from typing import Any

from rwp_twin import checks
from rwp_twin.commands import options
from rwp_twin.commands.backend_options import LoopPlant, add_backend_options, loop_plant
from rwp_twin.commands.common import write_json
from rwp_twin.commands.run import _EXIT_BY_SIGNAL, format_summary
from rwp_twin.errors import UserError
from rwp_twin.experiments.profile import (
    EXPERIMENT_KINDS,
    MAX_BAND_CENTRE,
    MAX_DURATION,
    MAX_SEED,
    MIN_FREQUENCY,
    SWEEPS,
    ExperimentSpec,
)
from rwp_twin.params import MAX_CURRENT, PRESETS, Params
from rwp_twin.runtime.config import LoopConfig
from rwp_twin.runtime.faults import FAULTS, parse_injection
from rwp_twin.runtime.process import LoopSpec, open_loop
from rwp_twin.runtime.supervisor import MAX_WHEEL_SPEED_LIMIT, SafetyLimits
from rwp_twin.runtime.tunables import Tunables, TunablesError

DEFAULT_PRESET = "rig"
"""The simulated plant's parameters when none are named: the authors' rig."""
START_GRACE = 10.0
"""The loop's own duration is the experiment's plus this [s]: a backstop should arming on
a rig take unexpectedly long (the experiment's clock starts at the first armed reading)."""
_DEFAULTS = ExperimentSpec()


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``experiment`` sub-command."""
    parser = subparsers.add_parser(
        "experiment",
        help="run an identification experiment (open-loop current profile) through the loop",
        description="An open-loop current profile through the real-time loop, the pendulum "
        "hanging: record it with --record DIR, then fit it with `rwp-twin identify DIR`.",
    )
    parser.add_argument("kind", choices=EXPERIMENT_KINDS, help="the current profile")
    plant = parser.add_mutually_exclusive_group()
    plant.add_argument("--preset", choices=sorted(PRESETS),
                       help=f"simulated plant's parameters (default {DEFAULT_PRESET})")
    plant.add_argument("--params", metavar="FILE", help="parameter file in TOML")
    add_backend_options(parser)
    add = parser.add_argument
    add("--amplitude", type=float, default=_DEFAULTS.amplitude, metavar="A",
        help=f"largest current [A] (default {_DEFAULTS.amplitude:g})")
    options.add_duration(
        parser, default=_DEFAULTS.duration, high=MAX_DURATION,
        help=f"length from the first armed reading [s] (default {_DEFAULTS.duration:g})",
    )
    add("--f0", type=float, default=_DEFAULTS.f0, metavar="HZ",
        help=f"chirp start frequency (default {_DEFAULTS.f0:g})")
    add("--f1", type=float, default=_DEFAULTS.f1, metavar="HZ",
        help=f"chirp end frequency (default {_DEFAULTS.f1:g})")
    add("--sweep", choices=SWEEPS, default=_DEFAULTS.sweep, help="chirp sweep (default log)")
    add("--step-time", type=float, default=_DEFAULTS.step_time, metavar="S",
        help=f"steps: time each level is held (default {_DEFAULTS.step_time:g})")
    add("--push-time", type=float, metavar="S",
        help="free-swing: each half of the doublet push (default: half the hanging "
        "pendulum's period, π/√a1)")
    options.add_seed(
        parser, default=0, high=MAX_SEED,
        help="steps: the level sequence; on the simulated plant also its noise (default 0)",
    )
    add("--record", metavar="DIR", help="record the run into DIR (must not exist)")
    options.add_json(parser, help="write the end-of-run summary as JSON")
    options.add_loop_name(parser, "experiment", "name clients attach by (default 'experiment')")
    options.add_loop_rate(parser)
    options.add_estimator(parser, default="homd",
        help="estimator run for telemetry (default homd: the bias observers are stable only "
        "near upright)")
    envelope = parser.add_argument_group("envelope (fixed for the run)")
    add = envelope.add_argument
    add("--band-centre", type=float, default=math.pi, metavar="RAD",
        help="centre of the pendulum band: π hanging (default), or where a clamp holds it")
    add("--band-half-width", type=float, default=_DEFAULTS.band_half_width, metavar="RAD",
        help=f"the pendulum may swing this far from the centre (default "
        f"{_DEFAULTS.band_half_width:g})")
    add("--clamped", action="store_true",
        help="the pendulum is clamped (a vise) at --band-centre: the recording is a clamped "
        "run for identify (a rig only: the simulated and emulated plants cannot be clamped)")
    add("--wheel-soft", type=float, metavar="RAD/S",
        help="wheel speed from which the current is faded (default ¾ of --wheel-limit)")
    add("--wheel-limit", type=float, metavar="RAD/S",
        help="wheel speed where the faded current reaches 0 (default 0.8 of the trip)")
    options.add_loop_safety(
        envelope, "wheel speed that trips the supervisor (default 500; a rig file may lower it)"
    )
    add("--arm", action="store_true",
        help="arm a rig on a physical CAN bus: hardware moves only on this explicit choice")
    sim = parser.add_argument_group("simulated plant (--backend sim only)")
    options.add_theta0(sim, default=None, help="initial tilt (default π: hanging at rest)")
    options.add_current_lag(sim, default=None, help="current-loop time constant")
    loop = parser.add_argument_group("scheduling")
    options.add_rt_priority(loop)
    options.add_cpu(loop)
    options.add_loop_process(loop, f"inject a backend fault at loop time S: {', '.join(FAULTS)}")
    parser.set_defaults(func=run)


def _check(args: argparse.Namespace) -> None:
    # Every safety quantity has the bound that is physical for it (docs/identification.md,
    # "Running an experiment"): a value of 1e300 must not quietly switch a check off.
    period, nyquist = 1.0 / args.rate, args.rate / 2.0
    positive = {
        "--amplitude": (args.amplitude, MAX_CURRENT, "A"),
        "--f0": (args.f0, math.inf, "Hz"), "--f1": (args.f1, math.inf, "Hz"),
        "--step-time": (args.step_time, MAX_DURATION, "s"),
        "--push-time": (args.push_time, MAX_DURATION, "s"),
        "--band-half-width": (args.band_half_width, math.pi, "rad"),
        "--wheel-soft": (args.wheel_soft, MAX_WHEEL_SPEED_LIMIT, "rad/s"),
        "--wheel-limit": (args.wheel_limit, MAX_WHEEL_SPEED_LIMIT, "rad/s"),
    }  # fmt: skip
    with checks.as_error(UserError):
        for option, (value, high, unit) in positive.items():
            if value is not None:
                checks.positive(option, value, high, unit)
        checks.in_range("--band-centre", args.band_centre, -MAX_BAND_CENTRE, MAX_BAND_CENTRE,
                        "rad")
    if not args.f1 >= args.f0:
        raise UserError(f"--f1: {args.f1:g} Hz is below --f0 {args.f0:g} Hz")
    if args.f1 > nyquist:
        raise UserError(
            f"--f1: {args.f1:.6g} Hz is above the loop's Nyquist frequency {nyquist:g} Hz "
            f"(--rate {args.rate:g} Hz)"
        )
    if args.f0 < MIN_FREQUENCY:
        raise UserError(f"--f0: {args.f0:.6g} Hz is below {MIN_FREQUENCY:g} Hz")
    for option, value in (("--step-time", args.step_time), ("--push-time", args.push_time)):
        if value is not None and value < period:
            raise UserError(
                f"{option}: {value:.6g} s is shorter than the loop period {period:g} s "
                f"(--rate {args.rate:g} Hz)"
            )
    if args.wheel_soft is not None and args.wheel_limit is not None and not (
        args.wheel_limit > args.wheel_soft
    ):
        raise UserError(
            f"--wheel-limit: {args.wheel_limit:g} rad/s must exceed --wheel-soft "
            f"{args.wheel_soft:g} rad/s"
        )
    if args.clamped and (args.backend == "sim" or _emulated_bus(args)):
        raise UserError(
            "--clamped: the simulated and emulated plants have no clamp; it is for a rig "
            "whose pendulum is held in a vise"
        )
    if args.backend != "sim":
        for option, value in (("--theta0", args.theta0), ("--current-lag", args.current_lag)):
            if value is not None:
                raise UserError(
                    f"{option}: acts on the simulated plant only, not on --backend {args.backend}"
                )


def _emulated_bus(args: argparse.Namespace) -> bool:
    """Whether --rig names a rig on a bus without hardware (udp_multicast, virtual)."""
    if args.rig is None:
        return False
    from rwp_twin.can.rig import load_rig
    from rwp_twin.can.transport import SIMULATED_INTERFACES

    return load_rig(args.rig).bus.interface in SIMULATED_INTERFACES


def _plant(args: argparse.Namespace) -> LoopPlant:
    if args.backend == "sim" and args.preset is None and args.params is None:
        args.preset = DEFAULT_PRESET
    return loop_plant(args)


def _arm(args: argparse.Namespace, plant: LoopPlant) -> None:
    """A rig on a physical bus moves only with --arm; the simulated plant and an emulated
    bus (udp_multicast, virtual: no hardware) arm without it."""
    if plant.rig is None:
        if args.arm:
            raise UserError("--arm: only with --backend can (the simulated plant arms anyway)")
        return
    from rwp_twin.can.transport import SIMULATED_INTERFACES

    interface = plant.rig.bus.interface
    if interface not in SIMULATED_INTERFACES and not args.arm:
        raise UserError(
            f"--backend can: {plant.rig.path} is on a physical bus ({interface}): the "
            "experiment drives the motor open loop; pass --arm to let it (the pendulum "
            "hanging, free to swing within the band)"
        )


def experiment_spec(args: argparse.Namespace, params: Params) -> ExperimentSpec:
    """The experiment the options describe (``params`` give the free swing's default push)."""
    if args.amplitude > params.motor.max_current:
        raise UserError(
            f"--amplitude: {args.amplitude:g} A is above the motor's current limit "
            f"{params.motor.max_current:g} A"
        )
    push = args.push_time if args.push_time is not None else math.pi / math.sqrt(params.a1)
    try:
        return ExperimentSpec(
            kind=args.kind, amplitude=args.amplitude, duration=args.duration, f0=args.f0,
            f1=args.f1, sweep=args.sweep, step_time=args.step_time, seed=args.seed,
            push_time=push, wheel_soft=args.wheel_soft, wheel_limit=args.wheel_limit,
            band_centre=args.band_centre, band_half_width=args.band_half_width,
            clamped=args.clamped,
        )  # fmt: skip
    except ValueError as exc:
        raise UserError(str(exc)) from None


def loop_spec(args: argparse.Namespace) -> tuple[LoopSpec, LoopPlant]:
    """The loop that runs the experiment the options describe; UserError if they cannot."""
    _check(args)
    plant = _plant(args)
    _arm(args, plant)
    params = plant.params
    experiment = experiment_spec(args, params)
    try:
        limits = SafetyLimits.for_params(
            params, stale_limit=args.stale_limit, wheel_speed_limit=args.wheel_speed_limit
        )
        config = LoopConfig(
            rate=args.rate, duration=experiment.duration + START_GRACE,
            rt_priority=args.rt_priority, cpu=args.cpu, limits=limits, arm=True,
            status_interval=0.25, experiment=experiment,
        )  # fmt: skip
        tunables = Tunables.defaults(params, estimator=args.estimator)
    except (ValueError, TunablesError) as exc:
        raise UserError(str(exc)) from None
    if args.backend == "sim":
        theta0 = math.pi if args.theta0 is None else args.theta0
        options: dict[str, Any] = {"theta0": theta0, "rng_seed": args.seed}
        if args.current_lag is not None:
            options["current_lag"] = args.current_lag
    else:
        options = {"rig": args.rig}
    spec = LoopSpec(
        params=params, tunables=tunables, config=config, name=args.name, backend=args.backend,
        backend_options=options, record=args.record,
        inject=tuple(parse_injection(text) for text in args.inject),
    )  # fmt: skip
    return spec, plant


def run(args: argparse.Namespace) -> int:
    """Run the experiment; print (and with --json write) the summary. Exit 0 only when it
    ran to its end, 1 when it was aborted, refused or faulted."""
    spec, plant = loop_spec(args)
    status = sys.stderr if sys.stderr.isatty() and not args.no_status else None
    with open_loop(spec, realtime=True, status_stream=status) as engine:
        summary = engine.run_realtime()
    if status is not None:
        status.write("\n")
    run_ = engine.experiment
    assert run_ is not None
    summary["recording"] = spec.record
    summary["parameters"] = plant.source
    summary["experiment"] = {
        **run_.spec.to_dict(),
        "fade": list(run_.spec.fade(engine.supervisor.limits.wheel_speed_limit)),
        "outcome": run_.ended or summary["stop_reason"],
        "elapsed": None if math.isnan(run_.elapsed) else run_.elapsed,
    }
    print(format_summary(summary))
    print(_experiment_line(summary["experiment"]))
    if args.json:
        write_json(args.json, summary)
    if summary["stop_reason"] in _EXIT_BY_SIGNAL:
        return _EXIT_BY_SIGNAL[summary["stop_reason"]]
    if run_.ended != "experiment complete":
        print(f"rwp-twin experiment: error: {summary['stop_reason']}", file=sys.stderr)
        return 1
    if spec.record:
        print(f"  identify it with: rwp-twin identify {spec.record}")
    return 0


def _experiment_line(experiment: dict[str, Any]) -> str:
    kind = experiment["kind"]
    what = {
        "chirp": f"{experiment['f0']:g}→{experiment['f1']:g} Hz {experiment['sweep']} sweep",
        "steps": f"levels held {experiment['step_time']:g} s, seed {experiment['seed']}",
        "free-swing": f"doublet push of 2×{experiment['push_time']:.3g} s, then 0 A",
    }[kind]
    elapsed = experiment["elapsed"]
    ran = "did not start" if elapsed is None else f"ran {elapsed:.3f} s"
    soft, limit = experiment["fade"]
    clamped = ", clamped" if experiment["clamped"] else ""
    return (
        f"  experiment: {kind}{clamped}, {experiment['amplitude']:g} A, {what}; "
        f"{experiment['duration']:g} s asked, {ran}: {experiment['outcome']}; "
        f"band {experiment['band_centre']:+.3f} ± {experiment['band_half_width']:g} rad, "
        f"wheel fade {soft:g}→{limit:g} rad/s"
    )
