"""``rwp-twin export c|gains``: the controller as C for a microcontroller, or its gains alone.

``export c`` writes ``rwp_controller.h`` and ``rwp_controller.c`` (C99, no heap, no stdio)
into ``--out``; ``--verify`` then compiles them with the host's gcc and runs them in
lockstep with the twin's Python step (docs/firmware.md). Every request is checked before
anything is written: an unknown or firmware-less estimator, gains unstable at the rate,
an ``--out`` that is a file are one-line errors.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from rwp_twin import checks
from rwp_twin.commands import options
from rwp_twin.commands.common import add_params_options, params_from_args, write_json
from rwp_twin.errors import UserError
from rwp_twin.params import Params

HELP = "export the controller as C for a microcontroller (or its gains alone)"


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``export`` with its two sub-commands, ``c`` and ``gains``."""
    parser = subparsers.add_parser(
        "export", help=HELP,
        description="The twin's loop step (estimator, controller modes, supervisor limits) "
        "as C99 for a microcontroller, or the LQR gains alone (docs/firmware.md).",
    )
    kinds = parser.add_subparsers(dest="export_kind", metavar="WHAT", required=True)
    c = kinds.add_parser("c", help="write rwp_controller.h and rwp_controller.c",
                         description="Write the loop step as C99 (no heap, no stdio) into "
                         "--out; --verify compiles it and proves it against the twin.")
    _common(c)
    c.add_argument("--real", choices=("double", "float"), default="double",
                   help="the C type of every quantity but time (default double)")
    c.add_argument("--out", metavar="DIR", required=True,
                   help="folder to write the two files into (made if absent)")
    c.add_argument("--verify", action="store_true",
                   help="compile with the host's gcc and run in lockstep with the Python "
                   "step on the twin's closed loops")
    c.add_argument("--target", choices=("host", "cortex-m4", "cortex-m3"), default="host",
                   help="where --verify runs the C: the host (gcc, ctypes) or an MPS2 board "
                   "under qemu-system-arm (default host)")
    c.add_argument("--friction-compensation", action="store_true",
                   help="add the bearing's friction current at the estimated wheel speed to "
                   "the LQR's (the parameter file's law; docs/controller.md)")
    options.add_duration(c, default=10.0, help="length of each --verify loop (default 10)")
    options.add_json(c, help="write the --verify report as JSON")
    c.set_defaults(func=run_c)
    gains = kinds.add_parser("gains", help="print the LQR gains with their provenance",
                             description="The gains, clamp and tilt cut-off with the same "
                             "provenance as the C export.")
    _common(gains)
    gains.add_argument("--format", choices=("c", "json", "toml"), default="c",
                       help="output format (default c)")
    gains.add_argument("--out", metavar="FILE", help="write to FILE instead of printing")
    gains.set_defaults(func=run_gains)


def _common(parser: argparse.ArgumentParser) -> None:
    add_params_options(parser, default="rig")
    from rwp_twin.shipped import rig_names_text

    options.add_rig(parser, help="take the parameters and the stale limit from a rig file "
                    f"(or a shipped rig: {rig_names_text()})")
    options.add_simulated_rate(parser, help="the firmware's loop rate (default 1000)")
    options.add_estimator(parser, default="homd-bias", checked=True,
                          help="estimator compiled in: homd, homd-bias, constant-gain, "
                          "canonical, reduced or finite-difference (default homd-bias)")
    parser.add_argument("--mode", choices=("balance", "swing-up"), default="balance",
                        help="start mode: balance (stay after a fall) or swing-up (pump "
                        "from hanging, again after a fall); default balance")
    parser.add_argument("--after-fall", choices=("stay", "swing-up", "disarm"),
                        help="what catch/balance do after a fall (default: by --mode)")
    parser.add_argument("--gains", metavar="K1,K2,K3",
                        help="state-feedback gains instead of the LQR design (must be "
                        "stable at --rate)")
    options.add_loop_safety(parser)


def _params(args: argparse.Namespace) -> tuple[Params, str, Path | None, float]:
    """Parameters, where they came from, their file, and the stale limit [s]."""
    if args.rig is not None:
        if args.params is not None or args.preset is not None:
            raise UserError("--rig: give the rig or --preset/--params, not both")
        from rwp_twin.can.rig import load_rig

        rig = load_rig(args.rig)
        source = f"rig {rig.path}"
        return rig.params, source, rig.params_file or rig.path, rig.safety.stale_limit
    params = params_from_args(args)
    if args.params is not None:
        return params, f"file {args.params}", Path(args.params), args.stale_limit
    return params, f"preset {args.preset or 'rig'}", None, args.stale_limit


def spec_from_args(args: argparse.Namespace, real: str = "double") -> Any:
    """The :class:`~rwp_twin.export.spec.ExportSpec` the options ask for (all checked)."""
    from rwp_twin.export.spec import build_spec

    params, source, file, stale = _params(args)
    gains = None
    if args.gains is not None:
        with checks.as_error(UserError):
            values = checks.number_list("--gains", args.gains, 3)
        gains = (values[0], values[1], values[2])
    return build_spec(
        params, estimator=args.estimator, rate=args.rate, mode=args.mode, real=real,
        gains=gains, after_fall=args.after_fall, stale_limit=stale,
        wheel_speed_limit=args.wheel_speed_limit, params_source=source, params_file=file,
        friction_compensation=getattr(args, "friction_compensation", False),
    )


def run_c(args: argparse.Namespace) -> int:
    """Write the export; with --verify, prove it and print the figures."""
    from rwp_twin.export.c import check_out_dir, write_export

    check_out_dir(args.out)
    if args.json is not None and not args.verify:
        raise UserError("--json: the report is --verify's; add --verify")
    spec = spec_from_args(args, args.real)
    if args.verify and args.target == "host":
        from rwp_twin.export.build import compiler

        compiler()
    elif args.verify:
        from rwp_twin.export.target import check_toolchain

        check_toolchain()
    written = write_export(spec, args.out)
    for path in written:
        print(f"wrote {path}")
    if not args.verify:
        return 0
    if args.target == "host":
        from rwp_twin.export.verify import verify

        report = verify(spec, Path(args.out), duration=args.duration)
    else:
        from rwp_twin.export.target import verify_target

        report = verify_target(spec, Path(args.out), args.target, duration=args.duration)
    _print_report(report)
    if args.json is not None:
        write_json(args.json, report)
    return 0 if report["ok"] else 1


def _print_report(report: dict[str, Any]) -> None:
    bound = report["bound"]
    judged = (f"bound {bound:g} A" if bound is not None
              else "float: judged on the loops it drives and on one step, below")
    print(f"verify {report['estimator']} {report['mode']} {report['real']}: "
          f"max |Δ current| {report['max_abs_current_difference']:.3g} A ({judged}) → "
          f"{'ok' if report['ok'] else 'FAILED'}")
    if report.get("max_float_step_ratio") is not None:
        print(f"  one float step from the double build's state: max |Δ current| "
              f"{report['max_float_step_difference']:.3g} A, "
              f"{report['max_float_step_ratio']:.3g} of the bound "
              f"({report['float_step_bound']})")
    for run in report["runs"]:
        difference = run["max_abs_current_difference"]
        print(f"  {run['driver']:<6} {run['scenario']:<15} |Δ| {difference:.3g} A"
              f" at {run['at_time']:.3f} s, end |θ| {run['final_abs_theta']:.3g} rad, "
              f"{run['final_mode']}{', balanced' if run['balanced'] else ''}")
    for key in ("flash_bytes", "ram_bytes", "instructions_per_step"):
        if key in report:
            print(f"  {key:<22} {report[key]:.0f}")


def run_gains(args: argparse.Namespace) -> int:
    """Print or write the gains with their provenance."""
    from rwp_twin.export.c import gains_text

    if args.out is not None:
        out = Path(args.out)
        if out.is_dir():
            raise UserError(f"--out {args.out}: is a folder, not a file")
        if not out.parent.is_dir():
            raise UserError(f"--out {args.out}: its folder {out.parent} does not exist")
    text = gains_text(spec_from_args(args), args.format)
    if args.out is None:
        sys.stdout.write(text)
    else:
        Path(args.out).write_text(text, encoding="utf-8")
        print(f"wrote {args.out}")
    return 0
