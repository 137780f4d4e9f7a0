"""``rwp-twin params``: print the resolved and derived parameters."""

from __future__ import annotations

import argparse

from rwp_twin.commands import options
from rwp_twin.commands.common import add_params_options, dumps_json, params_from_args

_UNITS = {
    "rotor_mass": "kg",
    "rotor_inertia": "kg·m²",
    "ml": "kg·m",
    "J": "kg·m²",
    "a1": "1/s²",
    "b1": "rad/(s²·A)",
    "b2": "rad/(s²·A)",
}


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``params`` sub-command."""
    parser = subparsers.add_parser("params", help="print resolved and derived parameters")
    add_params_options(parser)
    options.add_json_switch(parser, help="print JSON instead of a table")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Print the parameters of ``--preset``/``--params``."""
    params = params_from_args(args)
    resolved = params.to_dict()
    derived = params.derived()
    if args.json:
        print(dumps_json({"params": resolved, "derived": derived}))
        return 0
    for section, values in resolved.items():
        if isinstance(values, dict):
            print(f"[{section}]")
            for key, value in values.items():
                if value is not None:
                    print(f"  {key:<16} {value!r}")
        else:
            print(f"{section} = {values!r}")
    print("[derived]")
    for key, value in derived.items():
        print(f"  {key:<16} {value:.6g} {_UNITS[key]}")
    return 0
