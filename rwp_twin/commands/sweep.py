"""``rwp-twin sweep``: run a design or robustness study on Dask, or redraw its report.

    rwp-twin sweep SPEC.toml [--scheduler tls://HOST:PORT --tls-ca-file CA --tls-cert CERT
                   [--tls-key KEY]] [--workers N] [--out DIR] [--resume]
    rwp-twin sweep --report DIR

A bad spec prints one line per mistake and exits 2 (docs/sweeps.md).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from rwp_twin.errors import UserError


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``sweep`` sub-command."""
    parser = subparsers.add_parser(
        "sweep",
        help="run a design/robustness study (grid × Monte Carlo) on Dask",
        description="Expand a study spec into scenarios, run them in chunks of the compiled "
        "batch as Dask tasks (a local cluster by default), write Parquet rows, a summary CSV "
        "and plots.",
    )
    parser.add_argument("spec", nargs="?", metavar="SPEC.toml", help="the study spec")
    parser.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="address of a running Dask scheduler, e.g. tls://host:8786 (default: start a "
        "local cluster, TLS with credentials of its own)",
    )
    for option, what in (
        ("--tls-ca-file", "the certificate authority of the scheduler's cluster"),
        ("--tls-cert", "this client's certificate"),
        ("--tls-key", "this client's private key (if not in --tls-cert)"),
    ):
        parser.add_argument(
            option, metavar="PEM", help=f"with a tls:// --scheduler: {what} (default: the "
            "Dask configuration's distributed.comm.tls)"
        )
    parser.add_argument(
        "--insecure",
        action="store_true",
        help="accept a plain tcp:// --scheduler (no authentication: only on a network and "
        "machines that are yours alone)",
    )
    parser.add_argument(
        "--workers",
        type=int,
        metavar="N",
        help="local cluster: N worker processes (default: one per core); with --scheduler: "
        "wait until N workers have joined",
    )
    parser.add_argument("--out", metavar="DIR", help="output folder (default: sweeps/<spec name>)")
    parser.add_argument(
        "--resume", action="store_true", help="keep the chunks already written in --out"
    )
    parser.add_argument(
        "--report",
        metavar="DIR",
        help="redraw the plots and the summary of a finished study in DIR (no SPEC)",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.set_defaults(func=run)


def _fail_lines(message: str) -> int:
    for line in message.splitlines():
        print(f"rwp-twin sweep: error: {line}", file=sys.stderr)
    return 2


def run(args: argparse.Namespace) -> int:
    """Run the study (or redraw a report); exit status."""
    from rwp_twin.studies.spec import SpecError

    if args.report is not None:
        if args.spec or args.resume or args.scheduler:
            raise UserError("--report DIR redraws a finished study; give no SPEC with it")
        return _report(Path(args.report))
    if args.spec is None:
        raise UserError("give a SPEC.toml to run, or --report DIR")
    if args.workers is not None and args.workers < 1:
        raise UserError(f"--workers must be at least 1, got {args.workers}")
    if args.scheduler is None and (args.tls_ca_file or args.tls_cert or args.tls_key):
        raise UserError("--tls-ca-file/--tls-cert/--tls-key go with --scheduler tls://...")
    try:
        return _run(args)
    except SpecError as exc:
        return _fail_lines(str(exc))


def _report(out: Path) -> int:
    from rwp_twin.studies.report import draw_report

    for path in draw_report(out):
        print(f"wrote {path}")
    print(f"wrote {out / 'summary.csv'}")
    return 0


def _run(args: argparse.Namespace) -> int:
    from rwp_twin.studies.dask_run import run_study, scheduler_security
    from rwp_twin.studies.report import draw_report
    from rwp_twin.studies.spec import load_spec

    security = None
    if args.scheduler is not None:
        security = scheduler_security(
            args.scheduler, args.tls_ca_file, args.tls_cert, args.tls_key, args.insecure
        )
    spec = load_spec(args.spec)
    out = Path(args.out) if args.out else Path("sweeps") / spec.name
    text = Path(args.spec).read_text(encoding="utf-8")
    result = run_study(
        spec,
        text,
        out,
        scheduler=args.scheduler,
        workers=args.workers,
        security=security,
        resume=args.resume,
        progress=not args.quiet,
    )
    rate = result.scenario_steps / result.seconds if result.seconds > 0 else float("nan")
    skipped = result.chunks - result.chunks_run
    print(
        f"{spec.name}: {result.scenarios} scenarios in {result.chunks} chunks"
        + (f" ({skipped} already written)" if skipped else "")
    )
    if result.chunks_run:
        print(
            f"ran {result.chunks_run} chunks in {result.seconds:.1f} s: {rate:.3g} scenario-steps/s"
        )
    paths = draw_report(out)
    print(f"wrote {out / 'results.parquet'}, {out / 'summary.csv'}")
    for path in paths:
        print(f"wrote {path}")
    return 0
