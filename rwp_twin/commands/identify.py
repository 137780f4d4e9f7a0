"""``rwp-twin identify``: fit the lumped current-input model to logs (docs/identification.md)."""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from rwp_twin import checks
from rwp_twin.commands import options
from rwp_twin.commands.common import add_params_options, write_json
from rwp_twin.errors import UserError
from rwp_twin.identify.crossval import GROUPS
from rwp_twin.identify.logs import expand_paths, parse_columns, read_logs, time_unit_hint
from rwp_twin.identify.model import LUMPED_NAMES, LUMPED_UNITS, check_fixed
from rwp_twin.identify.structure import AUTO, CANDIDATES, DEFAULT_STRUCTURE, by_name
from rwp_twin.params import Params, params_to_toml, resolve

TORQUE_CONSTANT_NAMES = ("k", "torque_constant")
"""``--fix`` names of the motor's torque constant [N·m/A]."""


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``identify`` sub-command."""
    parser = subparsers.add_parser(
        "identify", help="fit the model to measured logs and write a parameter file"
    )
    parser.add_argument("logs", nargs="+", metavar="FILE|DIR",
                        help="logs to fit jointly: CSV files, recordings, directories of them")
    add_params_options(parser)
    parser.add_argument("--fix", action="append", default=[], metavar="NAME=VALUE",
                        help="hold a constant (a1, b1, b2, pendulum_viscous, pendulum_coulomb, "
                             "wheel_viscous, wheel_coulomb, pendulum_drag, wheel_drag; k = the "
                             "torque constant, N·m/A)")
    parser.add_argument("--columns", metavar="MAP",
                        help="column mapping for foreign CSV files: time=NAME[:UNIT],"
                             "current=...,wheel=...,pendulum=...[,reference=...]")
    parser.add_argument("--out", metavar="PARAMS.toml", help="write the identified parameter file")
    options.add_json(parser, help="write the results as JSON")
    parser.add_argument("--plot", metavar="PATH.png", help="measured against predicted traces")
    parser.add_argument("--validate", nargs="+", default=[], metavar="FILE|DIR",
                        help="held-out logs to predict open loop with the fitted model")
    parser.add_argument("--cross-validate", action="store_true",
                        help="also refit without each log (or kind, --group) and predict it "
                             "open loop: a table per held-out log")
    parser.add_argument("--sensors", action="store_true",
                        help="fit the accelerometers instead (distances, mounting angles, "
                             "offsets, noise and vibration) from logs with the encoder beside "
                             "them; --out writes the [accelerometers] section, "
                             "--cross-validate leaves each log out (docs/accelerometers.md)")
    parser.add_argument("--group", choices=GROUPS, default="log",
                        help="what --cross-validate holds out at once: one log (default) or "
                             "every log of one kind (free-swing, clamped)")
    parser.add_argument("--bootstrap", type=int, metavar="N",
                        help="also refit on N resamples of the logs (drawn with replacement) "
                             "and compare their spread with the Jacobian covariance")
    parser.add_argument("--model", default=AUTO, metavar="NAME",
                        help="the model structure: auto (default: fit every candidate, choose "
                             "by cross-validation with the one-standard-error rule) or one of "
                             + ", ".join(s.name for s in CANDIDATES))
    parser.set_defaults(func=run)


MAX_BOOTSTRAP = 1000
"""Most bootstrap refits ``--bootstrap`` takes (each costs a fit: seconds)."""


def parse_fix(items: list[str]) -> tuple[dict[str, float], float | None]:
    """``--fix`` items → (lumped constants, torque constant or None); UserError if bad."""
    fixed: dict[str, float] = {}
    torque_constant = None
    for item in items:
        name, sep, text = item.partition("=")
        name = name.strip()
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not sep or not math.isfinite(value):
            raise UserError(f"--fix {item!r}: expected NAME=NUMBER")
        if name in TORQUE_CONSTANT_NAMES:
            if value <= 0:
                raise UserError(f"--fix {item!r}: the torque constant must be positive")
            torque_constant = checks.positive(f"--fix {name}", value, MAX_TORQUE_CONSTANT,
                                              "N·m/A")
        elif name in LUMPED_NAMES:
            fixed[name] = value
        else:
            raise UserError(f"--fix {name!r}: unknown constant (expected k or one of "
                            f"{', '.join(LUMPED_NAMES)})")
    return check_fixed(fixed), torque_constant


MAX_TORQUE_CONSTANT = 10.0
"""Largest torque constant ``--fix k`` accepts [N·m/A]: the rig's motor has 0.037, large
servo motors about 1."""


def check_outputs(args: argparse.Namespace, inputs: list[str]) -> None:
    """``--out``, ``--json`` and ``--plot`` writable, none of them an input (a log, a file in
    a recording, the ``--params`` file) nor each other, the figure's suffix one matplotlib
    writes: UserError before any work (the old order fitted first and then overwrote the
    measured log, or failed on a directory or a '.csv' figure after the fit)."""
    sources = [*inputs, *([args.params] if getattr(args, "params", None) else [])]
    outputs = {"--out": getattr(args, "out", None), "--json": args.json, "--plot": args.plot}
    checks.outputs_apart(outputs, sources)
    if args.plot:
        checks.image_file("--plot", args.plot)


def _warn(lines: list[str]) -> None:
    for line in lines:
        print(f"warning: {line}", file=sys.stderr)


def _base_params(args: argparse.Namespace, torque_constant: float | None) -> Params:
    # The authors' rig is the natural base for measured logs: its weighed masses are kept.
    base = resolve(args.preset or ("rig" if args.params is None else None), args.params)
    if torque_constant is not None:
        from dataclasses import replace

        base = replace(base, motor=replace(base.motor, torque_constant=torque_constant))
    return base


def _format_value(value: float | None, error: float | None) -> str:
    if value is None:
        return f"{'—':>12}"
    return f"{value:12.6g}" + (f" ± {error:.2g}" if error is not None else "")


def parameter_file_text(params: Params, result: Any, coulomb: tuple[float, float],
                        sources: list[str]) -> str:
    """The ``--out`` file: §6 sections (the friction laws in ``[friction.*]``) plus comments
    with what the format cannot hold."""
    lines = [
        "# Identified by rwp-twin identify from: " + ", ".join(sources),
        f"# Model structure: {result.structure}",
        "# Lumped constants: " + ", ".join(f"{n} = {v:.6g}"
                                           for n, v in result.lumped.as_dict().items()),
        f"# Coulomb friction torques: pivot {coulomb[0]:.6g} N·m, bearing {coulomb[1]:.6g} N·m "
        "(in the [friction.*] laws below)",
    ]
    if result.model_lag is not None:
        lines.append(f"# Torque lag behind the measured current (fitted): {result.model_lag:.6g} s")
    if result.current_lag:
        lines.append(f"#   simulate with: --current-lag {result.current_lag:.6g}")
    return "\n".join([*lines, ""]) + params_to_toml(params)


CONSTANT_LABELS = {"a1": "a1", "b1": "b1", "b2": "b2", "pendulum_viscous": "c_p",
                   "pendulum_coulomb": "F_p", "wheel_viscous": "c_w", "wheel_coulomb": "F_w",
                   "pendulum_drag": "d_p", "wheel_drag": "d_w"}
"""Short column headers of the cross-validation table (the model's symbols)."""


def _rms_text(value: float | None, digits: int) -> str:
    return f"{value:.{digits}f}" if value is not None else "—"


class CrossValidationTable:
    """Prints the cross-validation table a row at a time (the refits take seconds each)."""

    def __init__(self, logs: list[Any], group: str) -> None:
        self.width = max(len("held_out"), *(len(Path(log.file).name) for log in logs))
        self.notes: list[str] = []
        how = "one log" if group == "log" else "one kind of log"
        print(f"  cross-validation (leave {how} out, refit on the rest with the same options, "
              "predict it open loop with its measured current):")
        print(f"    {'held_out':<{self.width}} {'kind':<10} {'status':<12} "
              f"{'θ RMS [rad]':>11} {'wheel RMS [rad]':>15} "
              + " ".join(f"{CONSTANT_LABELS[n]:>9}" for n in LUMPED_NAMES), flush=True)

    def row(self, row: dict[str, Any]) -> None:
        """Print one row of :func:`rwp_twin.identify.crossval.cross_validate`."""
        lumped = row["lumped"] or {}
        values = " ".join(f"{lumped[n]:9.4g}" if n in lumped else f"{'—':>9}"
                          for n in LUMPED_NAMES)
        print(f"    {Path(row['held_out']).name:<{self.width}} {row['kind']:<10} "
              f"{row['status']:<12} {_rms_text(row['theta_rms'], 4):>11} "
              f"{_rms_text(row['wheel_rms'], 3):>15} {values}", flush=True)
        if row["reason"]:
            self.notes.append(f"    {Path(row['held_out']).name}: {row['status']}: "
                              f"{row['reason']}")

    def end(self, seconds: float, refits: int) -> None:
        """The notes of rows not predicted, the legend and the time taken."""
        for note in self.notes:
            print(note)
        print("    (constants of each refit; c_p, F_p, d_p: pendulum_viscous, pendulum_coulomb, "
              "pendulum_drag; c_w, F_w, d_w: the wheel's; units as above)")
        print(f"    {refits} refit(s) in {seconds:.1f} s")


def _cv_text(value: float | None) -> str:
    return f"{value:.3f}" if value is not None else "—"


def print_candidates(candidates: list[Any], seconds: float) -> None:
    """The ``--model auto`` table: each structure's fit and cross-validated error."""
    width = max(len("structure"), *(len(c.structure.name) for c in candidates))
    print("  model structures (leave one log out; error e = √((θ RMS/0.01 rad)² + (wheel "
          "RMS/1 rad)²), clamped logs wheel only):")
    print(f"    {'structure':<{width}} {'free':>4} {'fit e':>8} {'cv e':>8} {'± s.e.':>7} "
          f"{'status':<12} chosen")
    for c in candidates:
        se = f"{c.cv_se:.3f}" if c.cv_se is not None else "—"
        print(f"    {c.structure.name:<{width}} {len(c.parameters):>4} {c.fit_rms:8.3f} "
              f"{_cv_text(c.cv_rms):>8} {se:>7} {c.status:<12} {'*' if c.chosen else ''}")
    for c in candidates:
        if c.reason:
            print(f"    {c.structure.name}: {c.status}: {c.reason}")
    print("    (chosen: the fewest free constants within one standard error of the lowest "
          f"cv e; {len(candidates)} structures in {seconds:.1f} s)")


def run(args: argparse.Namespace) -> int:
    """Read, fit, report; returns the exit status."""
    from rwp_twin.identify.fit import fit
    from rwp_twin.identify.physical import coulomb_torques, lumped_of, params_of
    from rwp_twin.identify.validate import predict

    if args.group != "log" and not args.cross_validate:
        raise UserError(f"--group {args.group}: only with --cross-validate")
    if args.bootstrap is not None:
        with checks.as_error(UserError):
            checks.whole_number("--bootstrap", args.bootstrap, 2, MAX_BOOTSTRAP)
    if args.sensors:
        return run_sensors(args)
    structure = None if args.model == AUTO else by_name(args.model)
    fixed, torque_constant = parse_fix(args.fix)
    base = _base_params(args, torque_constant)
    columns = parse_columns(args.columns) if args.columns else None
    check_outputs(args, expand_paths([*args.logs, *args.validate]))
    logs = read_logs(args.logs, columns)
    held_out = read_logs(args.validate, columns) if args.validate else []
    if args.bootstrap is not None and len(logs) < 2:
        raise UserError("--bootstrap: needs two logs or more (it refits on logs drawn from "
                        "them)")
    candidates: list[Any] = []
    chosen = None
    choose_seconds = 0.0
    auto_note = None
    if structure is None and len(logs) < 2:
        structure = DEFAULT_STRUCTURE
        auto_note = (f"--model auto: one log leaves nothing to cross-validate; fitted "
                     f"{structure.name} (the default structure)")
    if structure is None:
        from rwp_twin.identify.choose import choose

        start = time.perf_counter()
        # Always by leaving one log out: with --group kind a chirp held out of the clamped
        # runs is undetermined for every structure, which would leave nothing to choose by.
        chosen, candidates = choose(logs, lumped_of(base), fixed, "log")
        choose_seconds = time.perf_counter() - start
        result = chosen.result
        structure = chosen.structure
    else:
        result = fit(logs, lumped_of(base), fixed, structure=structure)
    _warn(result.warnings)
    try:
        params = params_of(result.lumped, base)
    except UserError as exc:
        hints = [h for h in (time_unit_hint(log) for log in logs) if h]
        if not hints:
            raise
        raise UserError(f"{exc} (the time unit? {hints[0]})") from None
    coulomb = coulomb_torques(result.lumped, params.motor.torque_constant)
    fit_rows = result.rms()
    validation = [predict(log, result.lumped, result.model_lag) for log in held_out]

    lumped: dict[str, float | None] = dict(result.lumped.as_dict())
    lumped["current_lag"] = result.current_lag
    stderr: dict[str, float | None] = dict(result.stderr)
    stderr["current_lag"] = result.current_lag_stderr
    print(f"rwp-twin identify: {len(logs)} log(s), "
          + ", ".join(f"{Path(log.file).name} ({log.kind})" for log in logs))
    for log in logs:
        print(f"  {Path(log.file).name}: {log.kind} ({log.kind_reason()})")
    if len(result.logs) != len(logs):
        print(f"  fitted as {len(result.logs)} pieces (cut at gaps, see the warnings)")
    if candidates:
        print_candidates(candidates, choose_seconds)
    how = " (chosen by cross-validation)" if candidates else " (--model)"
    print(f"  model structure: {result.structure}" + (f" ({auto_note})" if auto_note else how))
    for name in LUMPED_NAMES:
        if name in result.absent:
            print(f"  {name:<17} {'0':>12} {LUMPED_UNITS[name]:<12} not in the structure")
            continue
        if name in result.not_identifiable:
            note = "not identifiable from these logs" + (
                " (kept from the parameters)" if name in result.fixed else "")
        elif name in result.fixed:
            note = "fixed"
        else:
            note = "at its bound" if name in result.at_bound else ""
        print(f"  {name:<17} {_format_value(lumped[name], stderr[name])} "
              f"{LUMPED_UNITS[name]:<12} {note}")
    if result.model_lag is not None:
        print(f"  {'model_lag':<17} {_format_value(result.model_lag, result.model_lag_stderr)}"
              " s            (torque behind the measured current, fitted)")
    if result.current_lag is not None:
        print(f"  {'current_lag':<17} {_format_value(result.current_lag, stderr['current_lag'])}"
              " s            (reference → measured current)")
    print(f"  torque constant k = {params.motor.torque_constant:.6g} N·m/A (from the parameters"
          f"{', fixed' if torque_constant is not None else ''}); J = {params.J:.6g} kg·m², "
          f"J_r = {params.rotor_inertia:.6g} kg·m², ml = {params.ml:.6g} kg·m")
    for row in fit_rows:
        print(f"  fit        {row['file']}: θ RMS {row['theta_rms']:.4f} rad, "
              f"wheel RMS {row['wheel_rms']:.3f} rad")
    for row in validation:
        print(f"  validation {row['file']}: θ RMS {row['theta_rms']:.4f} rad, "
              f"wheel RMS {row['wheel_rms']:.3f} rad")
    cross_validation = None
    if args.cross_validate:
        from rwp_twin.identify.crossval import cross_validate, folds

        table = CrossValidationTable(logs, args.group)
        start = time.perf_counter()
        if chosen is not None and args.group == "log":
            # The chosen structure was cross-validated to be chosen: its rows are the table.
            cross_validation = chosen.rows
            for row in cross_validation:
                table.row(row)
        else:
            cross_validation = cross_validate(logs, lumped_of(base), fixed, args.group,
                                              full=result.lumped, on_row=table.row,
                                              structure=structure,
                                              warm=result if chosen is not None else None)
        table.end(time.perf_counter() - start,
                  sum(1 for fold in folds(logs, args.group) if len(fold) < len(logs)))
    from rwp_twin.identify.uncertainty import uncertainty_of

    uncertainty = uncertainty_of(result)
    _print_covariance(result)
    bootstrap = _bootstrap(args, logs, base, fixed, result) if args.bootstrap else None
    if args.out:
        text = parameter_file_text(dataclasses.replace(params, uncertainty=uncertainty),
                                   result, coulomb, [log.file for log in logs])
        try:
            Path(args.out).write_text(text, encoding="utf-8")
        except OSError as exc:
            raise UserError(f"{args.out}: cannot write: {exc.strerror}") from None
        print(f"  parameters written to {args.out}")
    diagnosed = None
    if args.json or args.plot:
        from rwp_twin.identify.diagnostics import diagnostics

        # What was fitted (the logs cut at gaps): whiteness and friction of the fit itself.
        diagnosed = diagnostics(result.logs, result.lumped.vector(),
                                params.motor.torque_constant)
    if args.json:
        write_json(args.json, {
            "lumped": lumped,
            "units": {**LUMPED_UNITS, "current_lag": "s"},
            "stderr": stderr,
            "fixed": result.fixed,
            "not_identifiable": result.not_identifiable,
            "at_bound": result.at_bound,
            "coulomb_torques": {"pendulum": coulomb[0], "wheel": coulomb[1]},
            "params": params.to_dict(),
            "fit": fit_rows,
            "validation": validation,
            **({"cross_validation": cross_validation} if cross_validation is not None else {}),
            "names": list(result.covariance_names),
            "covariance": result.covariance if result.covariance is not None else [],
            **({"bootstrap": bootstrap} if bootstrap is not None else {}),
            "diagnostics": diagnosed,
            "structure": result.structure,
            "absent": result.absent,
            "model_lag": result.model_lag,
            "model_lag_stderr": result.model_lag_stderr,
            **({"candidates": [c.as_dict() for c in candidates]} if candidates else {}),
        })
    if args.plot:
        from rwp_twin.identify.plot import plot_fit

        plot_fit(args.plot, [(log, "fit") for log in logs]
                 + [(log, "validation") for log in held_out], result.lumped, diagnosed)
    return 0


def _print_covariance(result: Any) -> None:
    """The correlation matrix of the fitted constants (the covariance's shape; the standard
    errors are in the table above)."""
    names, cov = result.covariance_names, result.covariance
    if cov is None or len(names) < 2:
        return
    scale = np.sqrt(np.maximum(np.diag(cov), 1e-300))
    corr = cov / np.outer(scale, scale)
    labels = [CONSTANT_LABELS.get(n, n) for n in names]
    print("  correlation of the fitted constants (covariance from the Jacobian, in --json and "
          "--out):")
    print("    " + " " * 5 + " ".join(f"{label:>6}" for label in labels))
    for label, row in zip(labels, corr, strict=True):
        print(f"    {label:<5}" + " ".join(f"{v:6.2f}" for v in row))


def _bootstrap(args: argparse.Namespace, logs: list[Any], base: Params,
               fixed: dict[str, float], result: Any) -> dict[str, Any]:
    """``--bootstrap N``: refits on resampled logs; prints the standard errors side by side."""
    from rwp_twin.identify.physical import lumped_of
    from rwp_twin.identify.uncertainty import bootstrap

    names = list(result.covariance_names)
    start = time.perf_counter()
    from rwp_twin.identify.fit import fit as fit_logs

    # Every refit fits the structure the fit chose (--model), so the spreads compare.
    structure = by_name(result.structure)
    found = bootstrap(logs, lumped_of(base), names, args.bootstrap, fixed=fixed,
                      fitter=lambda picked, prior, held: fit_logs(picked, prior, held,
                                                                  structure=structure))
    spread = found.stderr()
    print(f"  bootstrap over logs: {args.bootstrap} refits on {len(logs)} logs drawn with "
          f"replacement, {time.perf_counter() - start:.1f} s")
    print(f"    {'constant':<17} {'Jacobian σ':>11} {'bootstrap σ':>11} {'ratio':>7}")
    ratios: dict[str, float | None] = {}
    for name in names:
        jacobian = result.stderr.get(name)
        ratio = spread[name] / jacobian if jacobian else None
        ratios[name] = ratio
        jacobian_text = "—" if jacobian is None else f"{jacobian:.3g}"
        ratio_text = "—" if ratio is None else f"{ratio:.2f}"
        print(f"    {name:<17} {jacobian_text:>11} {spread[name]:11.3g} {ratio_text:>7}")
    return {**found.to_dict(), "ratio": ratios}


def run_sensors(args: argparse.Namespace) -> int:
    """``identify --sensors``: fit the accelerometers, report the angle errors, write them."""
    import dataclasses

    from rwp_twin.identify.logs import usable_pieces
    from rwp_twin.identify.sensors import angle_errors, cross_validate_sensors, fit_sensors

    for option, given in (("--fix", args.fix), ("--validate", args.validate),
                          ("--plot", args.plot), ("--group", args.group != "log"),
                          ("--bootstrap", args.bootstrap is not None)):
        if given:
            raise UserError(f"{option}: not with --sensors")
    base = _base_params(args, None)
    columns = parse_columns(args.columns) if args.columns else None
    check_outputs(args, expand_paths(args.logs))
    logs, warnings = usable_pieces(read_logs(args.logs, columns))
    _warn(warnings)
    sensors, report = fit_sensors(logs, base.gravity)
    params = dataclasses.replace(base, accelerometers=sensors)
    print(f"rwp-twin identify --sensors: {len(logs)} log(s); μ = r_A/r_B = {sensors.mu:.4g}")
    for key, value in dataclasses.asdict(sensors).items():
        print(f"  {key:<18} {value:.6g}")
    print("  angle RMS against the encoder after 2 s, offset included [rad] "
          "(authors' formula, two-sensor tilt, observer):")
    rows = []
    for log in logs:
        row = angle_errors(log, params)
        rows.append(row)
        print(f"  fit        {log.file}: {row['formula_rms']:.4f} {row['tilt_rms']:.4f} "
              f"{row['observer_rms']:.4f}")
    held_out: list[dict[str, Any]] = []
    if args.cross_validate:
        held_out = cross_validate_sensors(logs, base)
        for row in held_out:
            print(f"  held out   {row['file']}: {row['formula_rms']:.4f} {row['tilt_rms']:.4f} "
                  f"{row['observer_rms']:.4f} (observer/formula "
                  f"{row['observer_rms'] / row['formula_rms']:.2f})")
    if args.out:
        lines = ["# Identified by rwp-twin identify --sensors from: "
                 + ", ".join(log.file for log in logs), ""]
        try:
            Path(args.out).write_text("\n".join(lines) + params_to_toml(params),
                                      encoding="utf-8")
        except OSError as exc:
            raise UserError(f"{args.out}: cannot write: {exc.strerror}") from None
        print(f"  parameters written to {args.out}")
    if args.json:
        def plain(row: dict[str, Any]) -> dict[str, Any]:
            return {k: v for k, v in row.items()
                    if k not in ("t", "formula", "tilt", "observer", "encoder")}

        write_json(args.json, {**report, "params": params.to_dict(),
                               "fit": [plain(r) for r in rows],
                               "cross_validation": [plain(r) for r in held_out]})
    return 0
