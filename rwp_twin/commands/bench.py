"""``rwp-twin bench TARGET``: benchmarks that print figures (never pass/fail).

Each target is a module in :mod:`rwp_twin.bench` with register(targets) that adds
its parser under the table's name and help; only the chosen target is imported
(see :mod:`rwp_twin.commands.registry`).
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

from rwp_twin.commands.registry import Command, add_commands

HELP = "run a benchmark and print its figures"

TARGETS: dict[str, Command] = {
    "size": Command(
        "rwp_twin.bench.size", "flywheel sizing: both methods and a solve_ivp baseline"
    ),
    "estimators": Command(
        "rwp_twin.bench.estimators",
        "cost of an estimator+controller tick; HOMD chatter figures",
    ),
    "sim": Command("rwp_twin.bench.sim", "closed-loop step cost and batch throughput"),
    "loop": Command(
        "rwp_twin.bench.loop", "real-time loop lateness on the simulated plant or a CAN rig"
    ),
    "dashboard": Command(
        "rwp_twin.bench.dashboard", "dashboard update rates, CPU and loop timing"
    ),
    "identify": Command(
        "rwp_twin.bench.identify",
        "identification of measured logs against a solve_ivp baseline",
    ),
    "sweep": Command(
        "rwp_twin.bench.sweep", "Dask study throughput vs the bare batch kernel"
    ),
    "region": Command(
        "rwp_twin.bench.region",
        "catching-region maps (64x64, 16x16) against the full-horizon batch",
    ),
    "export": Command("rwp_twin.bench.export", "host cost of one step of the exported C"),
    "accelerometers": Command(
        "rwp_twin.bench.accelerometers",
        "per-step cost of the accelerometer path against the encoder's",
    ),
}


def register(subparsers: argparse._SubParsersAction, argv: Sequence[str] | None = None) -> None:
    """Add ``bench`` and its targets; ``argv`` (after ``bench``) names the one to import,
    ``None`` imports them all."""
    parser = subparsers.add_parser("bench", help=HELP)
    targets = parser.add_subparsers(dest="target", metavar="TARGET", required=True)
    add_commands(targets, TARGETS, argv)
