"""``rwp-twin bench export``: the host cost of one step of the exported C.

The export is compiled with the host's gcc (the verify flags, -O2) together with a
timing harness (``rwp_twin/export/templates/bench.c.tmpl``) that steps it on a balancing
trajectory in native code, so the figure is the step's and not ctypes' call overhead.
Best and mean wall time of ``--repeats`` runs of ``--steps`` steps, per step, and the best
CPU time (the process's own: on a loaded machine the wall time counts the time others
ran). A figure, never a pass/fail test (issue 19's target: ≤ 1 µs for double, homd-bias).
"""

from __future__ import annotations

import argparse
import os
import string
import subprocess
import tempfile
from importlib import resources
from pathlib import Path
from typing import Any

from rwp_twin.commands import options
from rwp_twin.commands.common import add_params_options, params_from_args, write_json
from rwp_twin.errors import UserError


def register(targets: argparse._SubParsersAction) -> None:
    """Add the ``export`` bench target."""
    parser = targets.add_parser("export", help="host cost of one step of the exported C")
    add_params_options(parser, default="rig")
    options.add_estimator(parser, default="homd-bias", help="estimator (default homd-bias)")
    parser.add_argument("--real", choices=("double", "float"), default="double",
                        help="real type of the export (default double)")
    parser.add_argument("--steps", type=int, default=1_000_000,
                        help="steps per repeat (default 1000000)")
    options.add_repeats(parser, 5, "repeats (default 5)")
    options.add_json(parser, help="also write the figures as JSON")
    parser.set_defaults(func=run)


def measure(args: argparse.Namespace) -> dict[str, Any]:
    """Compile and run the harness; ns per step (best, mean)."""
    from rwp_twin.export.build import HOST_FLAGS, compiler
    from rwp_twin.export.c import SOURCE, write_export
    from rwp_twin.export.spec import build_spec

    if not 1 <= args.steps <= 100_000_000:
        raise UserError(f"--steps: expected 1 to 100000000, got {args.steps}")
    gcc = compiler()
    spec = build_spec(params_from_args(args), estimator=args.estimator, real=args.real)
    with tempfile.TemporaryDirectory(prefix="rwp-bench-export-") as scratch:
        folder = Path(scratch)
        write_export(spec, folder)
        text = resources.files("rwp_twin.export").joinpath("templates", "bench.c.tmpl")
        harness = string.Template(text.read_text()).substitute(
            steps=args.steps, repeats=args.repeats, period=repr(spec.period))
        (folder / "bench.c").write_text(harness)
        program = folder / "bench"
        flags = [f for f in HOST_FLAGS if f != "-pedantic"]
        subprocess.run([gcc, *flags, "-I", str(folder), str(folder / SOURCE),
                        str(folder / "bench.c"), "-o", str(program), "-lm"], check=True)
        best, mean, mode, cpu = subprocess.run(
            [str(program)], capture_output=True, text=True, check=True).stdout.split()
    return {"estimator": args.estimator, "real": args.real, "steps": args.steps,
            "repeats": args.repeats, "best_ns_per_step": float(best),
            "best_cpu_ns_per_step": float(cpu),
            "mean_ns_per_step": float(mean), "final_mode": int(mode), "compiler": gcc,
            "flags": " ".join(HOST_FLAGS), "load_average_1min": os.getloadavg()[0],
            "cpus": os.cpu_count()}


def run(args: argparse.Namespace) -> int:
    """Print the figures; optionally write them as JSON."""
    figures = measure(args)
    print(f"bench export: {figures['estimator']} {figures['real']}, {figures['steps']} steps "
          f"× {figures['repeats']}: best {figures['best_ns_per_step']:.1f} ns/step wall "
          f"({figures['best_cpu_ns_per_step']:.1f} ns CPU), mean "
          f"{figures['mean_ns_per_step']:.1f} ns/step ({figures['flags']}; load average "
          f"{figures['load_average_1min']:.1f} on {figures['cpus']} CPUs)")
    if args.json is not None:
        write_json(args.json, figures)
    return 0
