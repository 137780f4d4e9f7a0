"""``--backend`` and ``--rig``, shared by ``rwp-twin run`` and ``rwp-twin bench loop``.

They choose the plant the loop drives and, with it, the parameters its LQR
and estimators are designed for. On the simulated plant those are
``--preset``/``--params`` (default preset design-study). On a CAN rig they
are the rig file's (its ``[rig] preset`` or ``params``): a controller tuned
for another plant would drive the real one, so an explicit ``--preset`` or
``--params`` that names anything else is refused, and one that names the
same parameters is accepted.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from typing import TYPE_CHECKING

from rwp_twin.commands import options
from rwp_twin.commands.common import params_from_args
from rwp_twin.errors import UserError
from rwp_twin.params import Params
from rwp_twin.shipped import rig_names_text

if TYPE_CHECKING:  # the CAN stack is imported only when a rig is used
    from rwp_twin.can.rig import Rig


def add_backend_options(parser: argparse.ArgumentParser) -> None:
    """``--backend sim|can`` (default sim) and ``--rig FILE``."""
    options.add_backend(parser)
    options.add_rig(
        parser,
        "rig file of --backend can (hardware/*.toml), or a shipped rig by name "
        f"({rig_names_text()}); the loop then runs with the "
        "rig file's preset or params, and --preset/--params may only repeat them",
    )


@dataclass(frozen=True)
class LoopPlant:
    """What ``--backend``, ``--rig``, ``--preset`` and ``--params`` resolved to."""

    params: Params
    """The loop's parameters."""
    source: str
    """Where they came from, for summaries: ``preset rig (the rig file's)``, …"""
    rig: Rig | None = None
    """The loaded rig file (``--backend can`` only)."""


def _explicit_choice(args: argparse.Namespace) -> str | None:
    if args.params is not None:
        return f"--params {args.params}"
    if args.preset is not None:
        return f"--preset {args.preset}"
    return None


def _sim_source(args: argparse.Namespace) -> str:
    if args.params is not None:
        return f"parameter file {args.params}"
    return f"preset {args.preset}" if args.preset else "preset design-study (the default)"


def loop_plant(args: argparse.Namespace) -> LoopPlant:
    """Resolve the options; a missing, misplaced or conflicting choice is a one-line UserError."""
    if args.backend != "can":
        if args.rig is not None:
            raise UserError(f"--rig: only with --backend can (the backend is {args.backend})")
        return LoopPlant(params_from_args(args), _sim_source(args))
    if args.rig is None:
        raise UserError(
            f"--backend {args.backend}: needs --rig FILE or a shipped rig name "
            "(e.g. emulated-odrive)"
        )
    from rwp_twin.can.rig import load_rig

    rig = load_rig(args.rig)
    own = f"preset {rig.preset}" if rig.preset else f"parameter file {rig.params_file}"
    explicit = _explicit_choice(args)
    if explicit is not None and params_from_args(args) != rig.params:
        raise UserError(
            f"{explicit}: the rig file {rig.path} runs with {own}; leave out --preset and "
            "--params to use it, or name the parameters you want in the rig file's [rig] table"
        )
    _warn_unwatched(rig, armed=bool(getattr(args, "arm", False)))
    return LoopPlant(rig.params, f"{own} (the rig file's)", rig)


def _warn_unwatched(rig: Rig, *, armed: bool) -> None:
    """Say on stderr, before the loop starts, that nothing on the drive stops the motor.

    Printed for every loop on such a rig, not only with ``--arm``: an experiment arms
    on an emulated bus without it, and a client may arm a ``run`` later.
    """
    warning = rig.drive_watchdog_warning
    if warning is None:
        return
    when = "arming now" if armed else "the loop may be armed"
    print(f"rwp-twin: {warning} ({when})", file=sys.stderr, flush=True)
