"""The options several sub-commands share, each declared and checked here once.

A command adds a shared option with one of the ``add_*`` functions below (never
with its own ``add_argument``; ``tests/test_cli_options.py`` walks the whole
parser and fails on a second declaration). Each declaration carries its check:
after parsing, :func:`check_declared` runs the checks of the options of the
chosen sub-command, before the command does any work, and a bad value is a
one-line :class:`~rwp_twin.errors.UserError` (exit status 2 at the CLI). The
checks run after parsing rather than as argparse ``type=`` callables so that a
bad value is reported like every other user error (``main`` returns 2) instead
of argparse's own exit.

The rules (docs/architecture.md, "The options layer"):

- ``--rate``: the real-time loop's range is the scheduler's, 100–2000 Hz
  (:data:`LOOP_RATE`: below, the pendulum outruns the loop; above, Python cannot
  keep up); a simulation on simulated time accepts 10–100 000 Hz
  (:data:`SIMULATED_RATE`, :data:`rwp_twin.checks.SIMULATED_RATE`, the same
  range a study's spec has), since no wall clock has to keep up.
- ``--json PATH`` always names a file to write (its folder must exist). ``params
  --json`` alone is a format switch (the JSON goes to standard output in place
  of the table) because printing is all ``params`` does.
- ``--duration``, ``--repeats``, ``--seed`` and ``--rt-priority`` have one check
  each; the largest duration and seed are per command (a study, an experiment
  and an emulator have different limits) and given at the declaration.
"""

from __future__ import annotations

import argparse
import math
import os
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from rwp_twin import checks
from rwp_twin.errors import UserError
from rwp_twin.runtime.scheduler import MAX_RATE, MIN_RATE, validate_rate  # stdlib only

Check = Callable[[str, Any], Any]
"""A shared option's check: ``check(option, value)`` returns the value to use or raises
a UserError whose message starts with ``option``."""

_CHECK = "rwp_twin_check"
"""The attribute of an argparse action that holds its check (set only by this module)."""

SHARED: frozenset[str] = frozenset({
    "--rate", "--duration", "--rt-priority", "--cpu", "--name", "--backend", "--rig",
    "--json", "--seed", "--repeats", "--estimator",
    "--stale-limit", "--wheel-speed-limit", "--theta0", "--current-lag", "--no-status",
    "--inject",
    "--pendulum-sensor",
})  # fmt: skip
"""The option strings only this module may declare."""

LOOP_RATE = (MIN_RATE, MAX_RATE)
"""The real-time loop's rate range [Hz], the scheduler's (see :func:`check_loop_rate`)."""
SIMULATED_RATE = checks.SIMULATED_RATE
"""The rate range [Hz] of a loop on simulated time (simulate, region, bench)."""
BACKEND_NAMES = ("can", "sim")
"""The names of :data:`rwp_twin.runtime.backend.BACKENDS`, written out: importing that table
loads the control stack (numba, scipy), too slow for ``serve --help`` (a test keeps both
the same)."""
MAX_SEED = 2**32 - 1
"""Largest random seed of a simulated plant or emulator (numpy's seed range, 0..2³²−1)."""
MAX_CURRENT_LAG = 0.05
"""Slowest simulated current loop accepted [s]: a drive's current loop settles in
milliseconds (L/R); 50 ms is already slower than the pendulum's own motion allows."""
MAX_REPEATS = 1000
"""Most repeats a benchmark accepts (each repeat is a full timed run)."""


def _declare(
    container: Any, option: str, check: Check | None, **kwargs: Any
) -> argparse.Action:
    """``container.add_argument(option, **kwargs)`` with ``check`` attached to the action."""
    action: argparse.Action = container.add_argument(option, **kwargs)
    setattr(action, _CHECK, check)
    return action


def is_declared_here(action: argparse.Action) -> bool:
    """Whether ``action`` was declared by this module (the test of the parser uses it)."""
    return hasattr(action, _CHECK)


# --- checks ----------------------------------------------------------------------------


def check_loop_rate(option: str, value: float) -> float:
    """A rate of the real-time loop, within :data:`LOOP_RATE` (the scheduler's message)."""
    try:
        return validate_rate(value)
    except ValueError as exc:
        raise UserError(f"{option}: {exc}") from None


def check_simulated_rate(option: str, value: float) -> float:
    """A rate of a loop on simulated time, within :data:`SIMULATED_RATE`."""
    with checks.as_error(UserError):
        return checks.in_range(option, value, *SIMULATED_RATE, "Hz")


def _positive_seconds(high: float) -> Check:
    def check(option: str, value: float) -> float:
        with checks.as_error(UserError):
            return checks.positive(option, value, high, "s")

    return check


def check_rt_priority(option: str, value: int) -> int:
    """A SCHED_FIFO priority 1–99, or 0 for none."""
    if not 0 <= value <= 99:
        raise UserError(f"{option}: must be 0–99, got {value!r}")
    return value


def check_cpu(option: str, value: int) -> int:
    """A CPU this process may run on."""
    cpus = sorted(os.sched_getaffinity(0))
    if value not in cpus:
        raise UserError(f"{option}: CPU {value} is not available (this process may use {cpus})")
    return value


def check_loop_name(option: str, name: str) -> str:
    """A loop name that makes valid file and socket names here."""
    from rwp_twin.runtime.discovery import socket_path  # the runtime only when a loop is used

    try:
        socket_path(name)
    except ValueError as exc:
        raise UserError(f"{option}: {exc}") from None
    return name


def check_repeats(option: str, value: int) -> int:
    """A number of repeats, 1 to :data:`MAX_REPEATS`."""
    if value < 1:
        raise UserError(f"{option}: must be >= 1, got {value!r}")
    with checks.as_error(UserError):
        return checks.whole_number(option, value, 1, MAX_REPEATS)


def _supervisor_limit(name: str, unit: str) -> Check:
    def check(option: str, value: float) -> float:
        from rwp_twin.runtime import supervisor  # numpy: only once a loop command runs

        with checks.as_error(UserError):
            return checks.positive(option, value, getattr(supervisor, name), unit)

    return check


def check_theta0(option: str, value: float) -> float:
    """A simulated or emulated pendulum's initial tilt: a finite angle in [−π, π] rad."""
    with checks.as_error(UserError):
        return checks.in_range(option, value, -math.pi, math.pi, "rad")


def _current_lag(high: float, zero: bool) -> Check:
    def check(option: str, value: float) -> float:
        with checks.as_error(UserError):
            if zero:
                return checks.non_negative(option, value, high, "s")
            return checks.positive(option, value, high, "s")

    return check


def check_counts(args: argparse.Namespace, *dests: str) -> None:
    """Each of ``args``' counts named by ``dests`` (``baseline_steps``: ``--baseline-steps``)
    is at least 1, else a UserError naming the option (a benchmark's sizes and repeats)."""
    for dest in dests:
        value = getattr(args, dest)
        if value < 1:
            raise UserError(f"--{dest.replace('_', '-')}: must be >= 1, got {value!r}")


def _seed(high: int) -> Check:
    def check(option: str, value: int) -> int:
        with checks.as_error(UserError):
            return checks.whole_number(option, value, 0, high)

    return check


# --- declarations ----------------------------------------------------------------------


def add_loop_rate(container: Any, default: float = 1000.0, help: str | None = None) -> None:
    """``--rate HZ`` of the real-time loop (:data:`LOOP_RATE`)."""
    low, high = LOOP_RATE
    _declare(container, "--rate", check_loop_rate, type=float, default=default, metavar="HZ",
             help=help or f"loop rate, {low:g}–{high:g} (default {default:g})")


def add_simulated_rate(container: Any, default: float = 1000.0, help: str | None = None) -> None:
    """``--rate HZ`` of a loop on simulated time (:data:`SIMULATED_RATE`)."""
    low, high = SIMULATED_RATE
    _declare(container, "--rate", check_simulated_rate, type=float, default=default,
             metavar="HZ", help=help or f"loop rate, {low:g}–{high:g} (default {default:g})")


def add_duration(
    container: Any, *, default: float | None, help: str, high: float = math.inf
) -> None:
    """``--duration S``: a positive number of seconds, at most ``high``."""
    _declare(container, "--duration", _positive_seconds(high), type=float, default=default,
             metavar="S", help=help)


def add_rt_priority(container: Any, default: int = 50) -> None:
    """``--rt-priority N``: the SCHED_FIFO priority to ask for (0: do not ask)."""
    _declare(container, "--rt-priority", check_rt_priority, type=int, default=default,
             metavar="N",
             help=f"SCHED_FIFO priority to ask for, 1–99; 0 = do not ask (default {default})")


def add_cpu(container: Any) -> None:
    """``--cpu N``: pin the loop to one CPU."""
    _declare(container, "--cpu", check_cpu, type=int, metavar="N", help="pin the loop to CPU N")


def add_loop_name(container: Any, default: str, help: str) -> None:
    """``--name NAME``: the name clients attach to a loop by."""
    _declare(container, "--name", check_loop_name, default=default, help=help)


def add_json(container: Any, help: str) -> None:
    """``--json PATH``: write a JSON file (its folder is checked before any work)."""
    _declare(container, "--json", None, metavar="PATH", help=help)


def add_json_switch(container: Any, help: str) -> None:
    """``--json`` as a format switch (``params``: JSON on standard output)."""
    _declare(container, "--json", None, action="store_true", help=help)


def add_seed(container: Any, *, default: int | None, help: str, high: int) -> None:
    """``--seed N``: a whole number 0 to ``high`` (the generator's range)."""
    _declare(container, "--seed", _seed(high), type=int, default=default, help=help)


def add_repeats(container: Any, default: int, help: str) -> None:
    """``--repeats N`` of a benchmark."""
    _declare(container, "--repeats", check_repeats, type=int, default=default, help=help)


def add_estimator(
    container: Any, *, default: str | None = None, help: str | None = None,
    required: bool = False, checked: bool = False,
) -> None:
    """``--estimator NAME``: one of the estimators of :mod:`rwp_twin.estimators`.

    ``checked``: the name is judged after parsing (:func:`check_estimator`, one line naming
    the option) instead of by argparse's choices (its usage and error).
    """
    from rwp_twin.estimators import ESTIMATOR_NAMES

    if checked:
        _declare(container, "--estimator", check_estimator, default=default, metavar="NAME",
                 required=required, help=help)
        return
    _declare(container, "--estimator", None, choices=list(ESTIMATOR_NAMES), default=default,
             required=required, help=help)


def check_estimator(option: str, value: str) -> str:
    """An estimator name of :data:`rwp_twin.estimators.ESTIMATOR_NAMES`."""
    from rwp_twin.estimators import ESTIMATOR_NAMES

    if value not in ESTIMATOR_NAMES:
        raise UserError(f"{option}: unknown estimator {value!r} (expected one of "
                        f"{', '.join(ESTIMATOR_NAMES)})")
    return value


PENDULUM_SENSORS = ("encoder", "accelerometers")
"""What measures the pendulum angle (docs/accelerometers.md)."""


def add_pendulum_sensor(container: Any, help: str | None = None) -> None:
    """``--pendulum-sensor encoder|accelerometers``: the pendulum's angle sensor."""
    _declare(container, "--pendulum-sensor", None, choices=PENDULUM_SENSORS, default="encoder",
             help=help or "what measures the pendulum angle: the encoder, or the two "
                          "accelerometers through the model-based observer "
                          "(docs/accelerometers.md; default encoder)")


def add_backend(container: Any, default: str | None = "sim", help: str | None = None) -> None:
    """``--backend sim|can``: the plant a loop drives."""
    _declare(container, "--backend", None, choices=BACKEND_NAMES, default=default,
             help=help or f"plant to run (default {default})")


def add_rig(container: Any, help: str, required: bool = False) -> None:
    """``--rig FILE|NAME``: a rig file (hardware/*.toml) or a shipped rig's name."""
    _declare(container, "--rig", None, metavar="FILE|NAME", required=required, help=help)


def add_loop_safety(container: Any, wheel_help: str | None = None) -> None:
    """``--stale-limit S`` and ``--wheel-speed-limit RAD/S`` of a real-time loop's
    supervisor, each at most its physical bound (``runtime/supervisor.py``)."""
    _declare(container, "--stale-limit", _supervisor_limit("MAX_STALE_LIMIT", "s"),
             type=float, default=0.02, metavar="S",
             help="oldest measurement acted on (default 0.02)")
    _declare(container, "--wheel-speed-limit",
             _supervisor_limit("MAX_WHEEL_SPEED_LIMIT", "rad/s"), type=float, default=500.0,
             metavar="RAD/S",
             help=wheel_help or "wheel speed that trips the supervisor (default 500)")


def add_theta0(container: Any, *, default: float | None, help: str) -> None:
    """``--theta0 RAD``: the simulated (or emulated) pendulum's initial tilt, within ±π."""
    _declare(container, "--theta0", check_theta0, type=float, default=default, metavar="RAD",
             help=help)


def add_current_lag(
    container: Any, *, default: float | None, help: str, high: float = MAX_CURRENT_LAG
) -> None:
    """``--current-lag S``: the simulated current loop's time constant, at most ``high``;
    0 (ideal) only as a given default (a loop's plant: absent is ideal)."""
    _declare(container, "--current-lag", _current_lag(high, zero=default == 0.0), type=float,
             default=default, metavar="S", help=help)


def add_loop_process(container: Any, inject_help: str) -> None:
    """``--no-status`` and ``--inject FAULT@S`` of a loop this process runs."""
    _declare(container, "--no-status", None, action="store_true", help="no live status line")
    _declare(container, "--inject", None, action="append", default=[], metavar="FAULT@S",
             help=inject_help)


# --- after parsing ---------------------------------------------------------------------


def chosen_parsers(
    parser: argparse.ArgumentParser, args: argparse.Namespace
) -> Iterator[argparse.ArgumentParser]:
    """``parser`` and the sub-parsers ``args`` chose, outermost first."""
    yield parser
    for action in parser._actions:  # argparse has no public way to list them
        if isinstance(action, argparse._SubParsersAction):
            chosen = action.choices.get(getattr(args, action.dest, None) or "")
            if chosen is not None:
                yield from chosen_parsers(chosen, args)


def check_declared(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Run the check of every shared option of the chosen sub-command that has a value;
    the first bad one is a UserError."""
    for sub in chosen_parsers(parser, args):
        for action in sub._actions:
            check = getattr(action, _CHECK, None)
            value = getattr(args, action.dest, None)
            if check is not None and value is not None:
                setattr(args, action.dest, check(_shown_option(action.option_strings), value))


def _shown_option(strings: Sequence[str]) -> str:
    return max(strings, key=len)
