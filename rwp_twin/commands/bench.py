"""``rwp-twin bench TARGET``: benchmarks that print figures (never pass/fail).

Each target is a module in :mod:`rwp_twin.bench` with register(subparsers).
"""

from __future__ import annotations

import argparse
import importlib

BENCH_MODULES: tuple[str, ...] = (
    "rwp_twin.bench.size",
    "rwp_twin.bench.estimators",
    "rwp_twin.bench.sim",
    "rwp_twin.bench.loop",
    "rwp_twin.bench.dashboard",
    "rwp_twin.bench.identify",
    "rwp_twin.bench.sweep",
    "rwp_twin.bench.region",
)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``bench`` and its targets."""
    parser = subparsers.add_parser("bench", help="run a benchmark and print its figures")
    targets = parser.add_subparsers(dest="target", metavar="TARGET", required=True)
    for name in BENCH_MODULES:
        importlib.import_module(name).register(targets)
