"""Options and helpers that several sub-commands share."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from rwp_twin import checks
from rwp_twin.errors import UserError
from rwp_twin.jsonio import dumps_json as dumps_json  # the CLI's callers import it here
from rwp_twin.jsonio import json_safe
from rwp_twin.params import PRESETS, Params, resolve

MAX_DELAY = 1.0
"""Longest simulated measurement delay accepted [s] (--delay counts samples of it)."""
MAX_SPEED = 1e4
"""Largest initial angular speed accepted [rad/s] (about 95 000 rpm)."""


def check_delay(option: str, samples: int | None, rate: float) -> int:
    """A measurement delay of whole ``samples`` at ``rate`` [Hz], at most :data:`MAX_DELAY`
    (a delay line of 10⁹ samples asked for gigabytes)."""
    if samples is None:
        return 0
    most = int(MAX_DELAY * rate)
    try:
        return checks.whole_number(option, samples, 0, most)
    except checks.InvalidValue as exc:
        raise UserError(f"{exc} samples (at most {MAX_DELAY:g} s at {rate:g} Hz)") from None


def add_mode_options(
    add: Any, *, target_default: float | None = None, margin_default: float | None = None
) -> None:
    """The controller-mode and swing-up options of ``simulate`` and ``run`` (``add`` is an
    ``add_argument``); None defaults leave the value to the loop's tunables."""
    from rwp_twin.control.layout import AFTER_FALL_NAMES, MODE_NAMES

    add("--mode", choices=[m for m in MODE_NAMES if m != "catch"], default="balance",
        help="controller mode at the start: balance (the static LQR), swing-up or idle")
    add("--after-fall", choices=list(AFTER_FALL_NAMES),
        help="after a fall: stay, swing-up or disarm (default swing-up with --mode swing-up, "
        "else stay)")
    add("--swing-gain", type=float, metavar="G",
        help="swing-up energy gain [A·s³/rad³] (default: the model's deadbeat gain)")
    add("--target-energy", type=float, default=target_default, metavar="FACTOR",
        help="swing-up target energy factor η, 1 = the orbit through upright (default 1)")
    add("--catch-margin", type=float, default=margin_default, metavar="FRACTION",
        help="fraction of the catching slab kept as margin at the hand-over (default 0.3)")


def add_params_options(parser: argparse.ArgumentParser, default: str = "design-study") -> None:
    """``--preset NAME | --params FILE`` (mutually exclusive; a file wins over ``default``)."""
    group = parser.add_mutually_exclusive_group()
    group.add_argument(
        "--preset",
        choices=sorted(PRESETS),
        default=None if default == "design-study" else default,
        help=f"built-in parameter set (default: {default})",
    )
    group.add_argument(
        "--params", metavar="FILE", help="parameter file in TOML (docs/design.md §6 format)"
    )


def params_from_args(args: argparse.Namespace) -> Params:
    """The parameters selected by :func:`add_params_options`."""
    return resolve(args.preset, args.params)


def write_json(path: str | Path, data: Any) -> None:
    """Write ``data`` as JSON (NaN and infinities become null); a bad path is a UserError."""
    try:
        Path(path).write_text(json.dumps(json_safe(data), indent=2) + "\n", encoding="utf-8")
    except OSError as exc:
        raise UserError(f"{path}: cannot write: {exc.strerror}") from None
