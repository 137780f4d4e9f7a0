"""Study specs: a TOML file naming the factors of a design or robustness study.

A spec has three tables (docs/sweeps.md has the full reference):

- ``[study]``: the base parameters (``preset`` or ``params``), ``seed``,
  ``draws`` (Monte Carlo draws per grid point), ``duration`` [s] (the horizon),
  optional ``chunk_size`` (scenarios per Dask task);
- ``[success]``: the success criterion;
- ``[factors]``: every factor, either a constant (a plain value) or a sweep (a
  table with exactly one of ``grid``, ``linspace``, ``uniform``, ``normal``,
  ``loguniform``).

:func:`load_spec` checks every entry and raises one :class:`SpecError` whose
message has one line per mistake, each naming the file, the table, the key and
the reason.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import stat
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rwp_twin import checks
from rwp_twin._numba_cache import source_digest
from rwp_twin.control.pendulum_sensor import PENDULUM_SENSORS
from rwp_twin.errors import UserError
from rwp_twin.estimators import ESTIMATOR_NAMES, make_estimator
from rwp_twin.estimators.factory import estimator_options
from rwp_twin.params import (
    _LIMITS,
    ALUMINIUM_DENSITY,
    PRESETS,
    Params,
    params_from_toml,
    preset,
)

MATERIALS: dict[str, float] = {
    "aluminium": ALUMINIUM_DENSITY,
    "steel": 7850.0,
    "stainless-steel": 8000.0,
    "brass": 8500.0,
    "copper": 8960.0,
    "titanium": 4506.0,
    "pla": 1240.0,
}
"""Flywheel materials for the ``flywheel.material`` factor → density [kg/m³]."""

# Parameter-file keys a factor may set (docs/design.md §6): section → positive keys,
# non-negative keys. Errors ("error.<section>.<key>") apply to the first three.
_POSITIVE = {
    "pendulum": ("mass", "com_distance", "inertia"),
    "flywheel": ("distance", "thickness", "density", "mass", "inertia"),
    "motor": ("torque_constant", "resistance", "max_voltage", "max_current"),
    "sensors": (),
}
_NON_NEGATIVE = {
    "pendulum": ("friction",),
    "flywheel": ("diameter", "hub_inertia", "hub_mass", "friction"),
    "motor": ("inductance",),
    "sensors": ("pendulum_cpr", "wheel_cpr", "noise_std"),
}
_ANY_SIGN = {"sensors": ("pendulum_bias",)}
_WHOLE = {"sensors.pendulum_cpr", "sensors.wheel_cpr", "delay_samples"}

MAX_FILE_BYTES = 1 << 20
"""Largest spec or parameter file read [bytes] (the shipped examples are about 1 kB)."""
MAX_DURATION = 3600.0
"""Longest horizon [s]."""
MIN_RATE, MAX_RATE = checks.SIMULATED_RATE
"""Loop rates accepted [Hz]: below 10 Hz a sample period is several times the pendulum's
fall time constant (about 0.05 s for the rig); above 100 kHz is finer than any rig's loop."""
MAX_STEPS = 100_000_000
"""Most samples one scenario may simulate (duration × rate): some 40 s of one core."""
MAX_DELAY = 1.0
"""Longest sensor delay [s] (a delay line costs 24 bytes per sample per scenario)."""
MAX_SPEED = 1e4
"""Largest initial angular speed [rad/s] (about 95 000 rpm), as simulate's."""
MAX_ERROR = 10.0
"""Largest relative model error: the plant's value at most 11 times the model's."""
MAX_WEIGHT = 1e12
"""Largest LQR weight (only their ratios matter; beyond this the design is round-off)."""
MAX_GRID_POINTS = 1_000_000
"""Most points of one linspace."""
MAX_SCENARIOS = 50_000_000
"""Most scenarios of one study (grid points × draws)."""
MAX_EXPANSION_BYTES = 4 << 30
"""Client memory the expansion of the scenarios may take [bytes] (:func:`expansion_bytes`)."""
MAX_CHUNK_BYTES = 1 << 30
"""Memory of one chunk's sensor-delay lines [bytes] (chunk_size × delay samples × 24 B)."""
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")
"""A study name: one plain folder name, never a path."""

# The upper bound [unit] of the factors that are not parameter-file keys; the sign rule is
# LOOP_FACTORS' / CONTROLLER_FACTORS' ("any" = the bound either way).
_BOUNDS: dict[str, tuple[float, str]] = {
    "rate": (MAX_RATE, "Hz"),
    "delay": (MAX_DELAY, "s"),
    "delay_samples": (MAX_DELAY * MAX_RATE, ""),
    "current_lag": (1.0, "s"),
    "coulomb_pendulum": (100.0, "N·m"),
    "coulomb_wheel": (100.0, "N·m"),
    "theta0": (math.pi, "rad"),
    "theta_dot0": (MAX_SPEED, "rad/s"),
    "wheel_speed0": (MAX_SPEED, "rad/s"),
    "lqr.q_theta": (MAX_WEIGHT, ""),
    "lqr.q_theta_dot": (MAX_WEIGHT, ""),
    "lqr.q_wheel_speed": (MAX_WEIGHT, ""),
    "lqr.r": (MAX_WEIGHT, ""),
    "controller.tilt_limit": (math.pi, "rad"),
}

LOOP_FACTORS: dict[str, str] = {
    "rate": "positive",
    "delay_samples": "non-negative",
    "delay": "non-negative",
    "current_lag": "non-negative",
    "coulomb_pendulum": "non-negative",
    "coulomb_wheel": "non-negative",
}
"""Factors that are one value per compiled batch (scenarios are grouped by them) → rule."""
STATE_FACTORS = ("theta0", "theta_dot0", "wheel_speed0")
"""Initial state [rad, rad/s, rad/s]."""
CONTROLLER_FACTORS: dict[str, str] = {
    "lqr.q_theta": "non-negative",
    "lqr.q_theta_dot": "non-negative",
    "lqr.q_wheel_speed": "non-negative",
    "lqr.r": "positive",
    "controller.tilt_limit": "positive",
}
"""LQR weights (diagonal Q on (θ, θ̇, θ̇_r), R) and the tilt cut-off [rad]."""
DEFAULT_LQR = {"lqr.q_theta": 0.9, "lqr.q_theta_dot": 0.6, "lqr.q_wheel_speed": 0.6, "lqr.r": 1.0}
"""The authors' weights Q = 0.3·diag(3, 2, 2), R = 1 (docs/design.md §4)."""

SWEEP_KINDS = ("grid", "linspace", "uniform", "normal", "loguniform")
"""How a factor varies: grid points (the Cartesian product) or per-scenario draws."""
_STUDY_KEYS = ("name", "preset", "params", "seed", "draws", "duration", "chunk_size")
MAX_SEED = 2**63 - 1
_SUCCESS_KEYS = (
    "settle_band",
    "steady_window",
    "max_settling_time",
    "max_wheel_speed",
    "max_abs_theta",
)


class SpecError(UserError):
    """A study spec is invalid; the message has one line per mistake."""


@dataclass(frozen=True)
class Factor:
    """One factor of the study: a constant or a sweep."""

    name: str
    """Dotted name, e.g. ``flywheel.diameter`` or ``error.motor.torque_constant``."""
    kind: str
    """``constant`` or one of :data:`SWEEP_KINDS`."""
    values: tuple[Any, ...]
    """The constant (one value), the grid points, or the distribution's two arguments."""

    @property
    def is_grid(self) -> bool:
        """Points of the Cartesian product (constant: one point)."""
        return self.kind in ("constant", "grid", "linspace")

    @property
    def varies(self) -> bool:
        """More than one value over the study (shown in results and plots)."""
        return not self.is_grid or len(self.values) > 1


@dataclass(frozen=True)
class Success:
    """The success criterion; all of these must hold."""

    settle_band: float = 0.01
    """|θ| ≤ this [rad] over the whole final window, and the state finite."""
    steady_window: float = 1.0
    """Final window [s]; also the averaging window of the steady wheel speed."""
    max_settling_time: float | None = None
    """Settled (|θ| in the band for good) no later than this [s]."""
    max_wheel_speed: float | None = None
    """|θ̇_r| never above this [rad/s] (the motor's speed limit)."""
    max_abs_theta: float | None = None
    """|θ| never above this [rad]."""


@dataclass(frozen=True)
class StudySpec:
    """A validated study spec."""

    path: str
    """Where it came from (for messages)."""
    name: str
    base: Params
    """The parameters before any factor is applied."""
    seed: int
    draws: int
    """Monte Carlo draws per grid point."""
    duration: float
    """Horizon of every scenario [s]."""
    chunk_size: int | None
    """Scenarios per Dask task; None = about 10⁶ scenario-steps per task."""
    success: Success
    factors: tuple[Factor, ...]
    source: str = ""
    """Canonical JSON of the spec, the base parameters and the package sources' digest."""
    inputs: tuple[Path, ...] = ()
    """The files the study reads (the spec, its parameter file): never written over."""

    @property
    def digest(self) -> str:
        """Identifies the study: a different spec never resumes another's chunks."""
        return hashlib.sha256(self.source.encode()).hexdigest()[:16]

    def factor(self, name: str) -> Factor | None:
        """The factor called ``name``, or None."""
        return next((f for f in self.factors if f.name == name), None)


def known_factor(name: str) -> str | None:
    """None if ``name`` is a factor; else the reason it is not."""
    if name in LOOP_FACTORS or name in STATE_FACTORS or name in CONTROLLER_FACTORS:
        return None
    if name in ("estimator", "flywheel.material", "gravity", "pendulum_sensor"):
        return None
    parts = name.split(".")
    if parts[0] == "estimator" and len(parts) == 2:
        return None  # checked against the estimator's own options later
    if parts[0] == "error" and len(parts) == 3:
        section, key = parts[1], parts[2]
        if key in _POSITIVE.get(section, ()) or (section, key) == ("flywheel", "diameter"):
            return None
        return "model error applies to positive quantities of [pendulum], [flywheel], [motor]"
    if len(parts) == 2 and parts[0] in _POSITIVE:
        section, key = parts
        if key in (*_POSITIVE[section], *_NON_NEGATIVE[section], *_ANY_SIGN.get(section, ())):
            return None
    return "unknown factor (see docs/sweeps.md for the list)"


def _rule(name: str) -> str:
    """How a numeric value of ``name`` is checked: positive, non-negative or any."""
    parts = name.split(".")
    if name in LOOP_FACTORS:
        return LOOP_FACTORS[name]
    if name in CONTROLLER_FACTORS:
        return CONTROLLER_FACTORS[name]
    if name == "gravity":
        return "positive"
    if len(parts) == 2 and parts[0] in _POSITIVE:
        if parts[1] in _POSITIVE[parts[0]]:
            return "positive"
        if parts[1] in _NON_NEGATIVE[parts[0]]:
            return "non-negative"
    if parts[0] == "error":
        return "error"
    return "any"


def _check_value(name: str, value: Any) -> str | None:
    """None if ``value`` suits factor ``name``; else the reason."""
    if name == "estimator":
        if value not in ESTIMATOR_NAMES:
            return f"unknown estimator {value!r} (expected one of {', '.join(ESTIMATOR_NAMES)})"
        return None
    if name == "pendulum_sensor":
        if value not in PENDULUM_SENSORS:
            return (f"unknown pendulum sensor {value!r} (expected one of "
                    f"{', '.join(PENDULUM_SENSORS)})")
        return None
    if name == "flywheel.material":
        if value not in MATERIALS:
            return f"unknown material {value!r} (expected one of {', '.join(MATERIALS)})"
        return None
    if name.startswith("estimator.") and isinstance(value, str):
        return None  # e.g. discretization = "euler"; the estimator checks it
    if isinstance(value, list) and name.startswith("estimator."):
        bad = [v for v in value if isinstance(v, bool) or not isinstance(v, int | float)]
        return f"expected numbers, got {value!r}" if bad else None
    if isinstance(value, bool) or not isinstance(value, int | float):
        return f"expected a number, got {value!r}"
    if not math.isfinite(value):
        return f"must be finite, got {value!r}"
    if name in _WHOLE and not float(value).is_integer():
        return f"must be a whole number, got {value!r}"
    rule = _rule(name)
    if rule == "positive" and value <= 0:
        return f"must be positive, got {value!r}"
    if rule == "non-negative" and value < 0:
        return f"must not be negative, got {value!r}"
    if rule == "error":
        if value <= -1:
            return (
                "a relative error must be > -1 (the plant value is model·(1 + error)), "
                f"got {value!r}"
            )
        if value > MAX_ERROR:
            return f"a relative error must be at most {MAX_ERROR:g}, got {value!r}"
        return None
    high, unit = _upper_bound(name)
    if name == "rate" and value < MIN_RATE:
        return f"{checks.fmt(value)} Hz is below {MIN_RATE:g} Hz (no loop balances that slowly)"
    if abs(value) > high:
        shown = str(value) if isinstance(value, int) else checks.fmt(value)
        unit = f" {unit}" if unit else ""
        span = f"[{_bound(-high)}, {_bound(high)}]" if rule == "any" else f"at most {_bound(high)}"
        return f"{shown}{unit} is out of range ({span}{unit})"
    return None


def _bound(value: float) -> str:
    """A bound as the messages show it: whole numbers with every digit."""
    return str(int(value)) if float(value).is_integer() and abs(value) < 1e15 else f"{value:.6g}"


def _upper_bound(name: str) -> tuple[float, str]:
    """Largest magnitude of factor ``name`` and its unit: the parameter files' limit for a
    parameter key (params._LIMITS), else :data:`_BOUNDS`."""
    if name in _BOUNDS:
        return _BOUNDS[name]
    section, _, key = name.rpartition(".")
    limits = _LIMITS.get(section if section else "", {})
    if key in limits:
        _, high, unit = limits[key]
        return high, unit
    return math.inf, ""


def _parse_factor(name: str, entry: Any, errors: list[str], where: str) -> Factor | None:
    at = f'{where}: [factors] "{name}"'
    reason = known_factor(name)
    if reason:
        errors.append(f"{at}: {reason}")
        return None
    if not isinstance(entry, dict):
        problem = _check_value(name, entry)
        if problem:
            errors.append(f"{at}: {problem}")
            return None
        return Factor(name, "constant", (entry,))
    kinds = [k for k in entry if k in SWEEP_KINDS]
    unknown = [k for k in entry if k not in SWEEP_KINDS]
    if unknown:
        errors.append(
            f"{at}: unknown key {unknown[0]!r} (expected one of {', '.join(SWEEP_KINDS)})"
        )
        return None
    if len(kinds) != 1:
        errors.append(f"{at}: give exactly one of {', '.join(SWEEP_KINDS)}")
        return None
    kind, raw = kinds[0], entry[kinds[0]]
    if kind == "grid":
        if not isinstance(raw, list) or not raw:
            errors.append(f"{at}: grid must be a non-empty list of values")
            return None
        problems = [p for p in (_check_value(name, v) for v in raw) if p]
        if problems:
            errors.append(f"{at}: grid value {problems[0]}")
            return None
        if len(set(map(repr, raw))) != len(raw):
            errors.append(f"{at}: grid has repeated values")
            return None
        return Factor(name, "grid", tuple(raw))
    if name in ("estimator", "flywheel.material", "pendulum_sensor"):
        errors.append(f"{at}: a named choice takes a grid, not {kind}")
        return None
    numbers = raw if isinstance(raw, list) else None
    wanted = 3 if kind == "linspace" else 2
    if (
        numbers is None
        or len(numbers) != wanted
        or any(isinstance(v, bool) or not isinstance(v, int | float) for v in numbers)
        or not all(math.isfinite(v) for v in numbers)
    ):
        shape = {"linspace": "[start, stop, count]", "normal": "[mean, std]"}.get(
            kind, "[low, high]"
        )
        errors.append(f"{at}: {kind} must be {shape} (finite numbers), got {raw!r}")
        return None
    return _parse_numeric_sweep(name, kind, numbers, at, errors)


def _parse_numeric_sweep(
    name: str, kind: str, numbers: list[float], at: str, errors: list[str]
) -> Factor | None:
    if kind == "linspace":
        start, stop, count = numbers
        if not float(count).is_integer() or count < 2:
            errors.append(f"{at}: linspace count must be a whole number >= 2, got {count!r}")
            return None
        if count > MAX_GRID_POINTS:
            errors.append(
                f"{at}: linspace count {count:g} is more than the {MAX_GRID_POINTS} points one "
                "factor may have"
            )
            return None
        count = int(count)
        values = [start + (stop - start) * i / (count - 1) for i in range(count)]
        if name in _WHOLE:
            values = [round(v) for v in values]
            if len(set(values)) != count:
                errors.append(f"{at}: linspace gives repeated whole numbers; use a grid")
                return None
        problems = [p for p in (_check_value(name, v) for v in values) if p]
        if problems:
            errors.append(f"{at}: linspace value {problems[0]}")
            return None
        return Factor(name, "grid", tuple(values))
    if name in _WHOLE or name in LOOP_FACTORS:
        errors.append(
            f"{at}: a whole-number factor or one that is one value per compiled batch takes a "
            f"grid or linspace, not {kind}"
        )
        return None
    a, b = numbers
    if kind == "normal":
        if b < 0:
            errors.append(f"{at}: normal std must not be negative, got {b!r}")
            return None
        problem = _check_value(name, a)
    else:
        if not a < b:
            errors.append(f"{at}: {kind} needs low < high, got {numbers!r}")
            return None
        if kind == "loguniform" and a <= 0:
            errors.append(f"{at}: loguniform needs low > 0, got {a!r}")
            return None
        problem = _check_value(name, a) or _check_value(name, b)
    if problem:
        errors.append(f"{at}: {kind} bound {problem}")
        return None
    return Factor(name, kind, (float(a), float(b)))


def _number(
    table: dict[str, Any],
    key: str,
    at: str,
    errors: list[str],
    *,
    whole: bool = False,
    positive: bool = True,
    default: Any = None,
    high: float = math.inf,
    unit: str = "",
) -> Any:
    if key not in table:
        return default
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        errors.append(f"{at} {key}: expected a finite number, got {value!r}")
        return default
    if whole and not float(value).is_integer():
        errors.append(f"{at} {key}: must be a whole number, got {value!r}")
        return default
    if positive and value <= 0:
        errors.append(f"{at} {key}: must be positive, got {value!r}")
        return default
    if not positive and value < 0:
        errors.append(f"{at} {key}: must not be negative, got {value!r}")
        return default
    if value > high:
        shown = str(value) if isinstance(value, int) else checks.fmt(value)
        unit = f" {unit}" if unit else ""
        errors.append(f"{at} {key}: {shown}{unit} is more than the {_bound(high)}{unit} allowed")
        return default
    return int(value) if whole else float(value)


def read_text_file(path: Path, kind: str, error: type[UserError] = UserError) -> str:
    """The UTF-8 text of a small regular file, else ``error`` with one line naming it.

    Opened without blocking and checked before any read: a FIFO (whose read would wait for
    a writer for good), a device such as /dev/zero (endless) or a directory is refused, and
    so is a file larger than :data:`MAX_FILE_BYTES`.
    """
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except FileNotFoundError:
        raise error(f"{path}: no such {kind}") from None
    except OSError as exc:
        raise error(f"{path}: cannot read: {exc.strerror}") from None
    too_big = f"{path}: larger than {MAX_FILE_BYTES >> 10} kB; a {kind} is a small TOML file"
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise error(f"{path}: not a regular file (a directory, FIFO or device); a {kind} "
                        "is a TOML file")
        if info.st_size > MAX_FILE_BYTES:
            raise error(too_big)
        chunks, size = [], 0
        while size <= MAX_FILE_BYTES:  # a regular file that grows while read stops here
            part = os.read(fd, MAX_FILE_BYTES + 1 - size)
            if not part:
                break
            chunks.append(part)
            size += len(part)
        raw = b"".join(chunks)
    except OSError as exc:
        raise error(f"{path}: cannot read: {exc.strerror}") from None
    finally:
        os.close(fd)
    if len(raw) > MAX_FILE_BYTES:
        raise error(too_big)
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(
            f"{path}: not UTF-8 text (byte {exc.start} is {raw[exc.start]:#04x}); TOML files "
            "are UTF-8"
        ) from None


def _params_path(study: dict[str, Any], folder: Path) -> Path | None:
    return folder / str(study["params"]) if "params" in study else None


def _base_params(study: dict[str, Any], folder: Path, where: str, errors: list[str]) -> Params:
    if "preset" in study and "params" in study:
        errors.append(f"{where}: [study]: give preset or params, not both")
    path = _params_path(study, folder)
    if path is not None:
        try:
            return params_from_toml(read_text_file(path, "parameter file"), str(path))
        except UserError as exc:
            errors.append(f"{where}: [study] params: {exc}")
            return preset("rig")
    name = study.get("preset", "rig")
    if name not in PRESETS:
        errors.append(
            f"{where}: [study] preset: unknown preset {name!r} (expected one of "
            f"{', '.join(PRESETS)})"
        )
        return preset("rig")
    return preset(name)


def _check_estimator_options(
    factors: list[Factor], base: Params, where: str, errors: list[str]
) -> None:
    estimator = next((f for f in factors if f.name == "estimator"), None)
    names = estimator.values if estimator else ("homd-bias",)
    options = [f for f in factors if f.name.startswith("estimator.")]
    for factor in options:
        option = factor.name.split(".", 1)[1]
        for name in names:
            if option not in estimator_options(name):
                allowed = ", ".join(estimator_options(name)) or "none"
                errors.append(
                    f'{where}: [factors] "{factor.name}": estimator {name!r} has no option '
                    f"{option!r} (expected one of {allowed})"
                )
                return
    # Build each estimator once with every option's first value: a bad gain or
    # scheme shows here, not in a worker half-way through the study.
    first = {f.name.split(".", 1)[1]: f.values[0] for f in options if f.is_grid}
    for name in names:
        try:
            make_estimator(name, base, 1e-3, **first)
        except (UserError, ValueError) as exc:
            errors.append(f"{where}: [factors] estimator options: {exc}")
            return


def parse_spec(data: dict[str, Any], where: str, folder: Path) -> StudySpec:
    """Validate parsed TOML ``data``; ``folder`` resolves a relative ``params`` path."""
    errors: list[str] = []
    for table in sorted(set(data) - {"study", "success", "factors"}):
        errors.append(f"{where}: [{table}]: unknown table (expected study, success, factors)")
    tables = {}
    for table in ("study", "success", "factors"):
        value = data.get(table, {})
        if not isinstance(value, dict):
            errors.append(f"{where}: [{table}]: expected a table")
            value = {}
        tables[table] = value
    study, success_table, factor_table = tables["study"], tables["success"], tables["factors"]
    for key in study:
        if key not in _STUDY_KEYS:
            errors.append(
                f"{where}: [study] {key}: unknown key (expected one of {', '.join(_STUDY_KEYS)})"
            )
    for key in success_table:
        if key not in _SUCCESS_KEYS:
            errors.append(
                f"{where}: [success] {key}: unknown key (expected one of "
                f"{', '.join(_SUCCESS_KEYS)})"
            )
    base = _base_params(study, folder, where, errors)
    at = f"{where}: [study]"
    name = _study_name(study, where, errors)
    seed = _number(study, "seed", at, errors, whole=True, positive=False, default=0,
                   high=MAX_SEED)
    draws = _number(study, "draws", at, errors, whole=True, default=1, high=MAX_SCENARIOS)
    duration = _number(study, "duration", at, errors, default=None, high=MAX_DURATION,
                       unit="s")
    if "duration" not in study:
        errors.append(f"{at} duration: missing key (the horizon of every scenario, in s)")
    chunk_size = _number(study, "chunk_size", at, errors, whole=True, default=None,
                         high=MAX_SCENARIOS)
    at = f"{where}: [success]"
    success = Success(
        settle_band=_number(success_table, "settle_band", at, errors, default=0.01),
        steady_window=_number(success_table, "steady_window", at, errors, default=1.0),
        max_settling_time=_number(success_table, "max_settling_time", at, errors, positive=False),
        max_wheel_speed=_number(success_table, "max_wheel_speed", at, errors),
        max_abs_theta=_number(success_table, "max_abs_theta", at, errors),
    )
    if duration is not None and success.steady_window > duration:
        errors.append(
            f"{at} steady_window: {success.steady_window} s is longer than the "
            f"duration {duration} s"
        )
    factors: list[Factor] = []
    for name, entry in factor_table.items():
        factor = _parse_factor(name, entry, errors, where)
        if factor is not None:
            factors.append(factor)
    _check_cross_rules(factors, base, where, errors)
    if not errors:
        _check_size(factors, int(draws), float(duration), chunk_size, where, errors)
    if not errors:
        # A bad option can make scipy warn before the estimator refuses it: the refusal is
        # the message, the warning lines only noise in front of it.
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            _check_estimator_options(factors, base, where, errors)
    if errors:
        raise SpecError("\n".join(errors))
    # The package's sources are part of the study's identity: --resume must not
    # mix chunks computed by two versions of the kernels.
    source = json.dumps(
        {"spec": data, "base": base.to_dict(), "code": source_digest()}, sort_keys=True, default=str
    )
    params_path = _params_path(study, folder)
    return StudySpec(
        path=where,
        name=name,
        base=base,
        seed=int(seed),
        draws=int(draws),
        duration=float(duration),
        chunk_size=chunk_size,
        success=success,
        factors=tuple(factors),
        source=source,
        inputs=tuple(p for p in (Path(where), params_path) if p is not None),
    )


def _study_name(study: dict[str, Any], where: str, errors: list[str]) -> str:
    """The spec's ``name`` (checked: one plain folder name, the default output folder is
    ``sweeps/<name>``), or the file's stem made into one."""
    if "name" not in study:
        stem = re.sub(r"[^A-Za-z0-9._-]", "-", Path(where).stem)[:64]
        return stem if _NAME.fullmatch(stem) else f"study-{stem}"[:64].rstrip(".")
    value = study["name"]
    if not isinstance(value, str) or not _NAME.fullmatch(value):
        errors.append(
            f"{where}: [study] name: must be a plain name (letters, digits, '.', '_', '-', "
            f"starting with a letter or digit, at most 64), not a path; got {value!r}"
        )
        return "invalid"
    return value


def expansion_bytes(scenarios: int, varying: int) -> int:
    """Client memory of expanding ``scenarios`` with ``varying`` factor columns [bytes]: the
    four index columns, one column per factor, and the chunking's sort keys, all 8 bytes,
    about twice over for temporaries."""
    return 2 * 8 * scenarios * (4 + varying + 3)


def _size(count: float) -> str:
    for unit, scale in (("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20)):
        if count >= scale:
            return f"{count / scale:.3g} {unit}"
    return f"{count:.0f} B"


def _check_size(
    factors: list[Factor],
    draws: int,
    duration: float,
    chunk_size: int | None,
    where: str,
    errors: list[str],
) -> None:
    """Refuse a study whose expansion, scenario length or delay lines would not fit, before
    anything is allocated."""
    grid = [f for f in factors if f.is_grid and len(f.values) > 1]
    points = math.prod(len(f.values) for f in grid)
    count = points * draws
    varying = sum(1 for f in factors if f.varies)
    need = expansion_bytes(count, varying)
    keys = " × ".join([*(f'"{f.name}" ({len(f.values)})' for f in grid), f"draws ({draws})"])
    if count > MAX_SCENARIOS or need > MAX_EXPANSION_BYTES:
        errors.append(
            f"{where}: [study] draws × [factors] grid: {keys} = {count:.4g} scenarios, about "
            f"{_size(need)} to expand; at most {MAX_SCENARIOS:.3g} scenarios and "
            f"{_size(MAX_EXPANSION_BYTES)}"
        )
        return
    rates = _values(factors, "rate", 1000.0)
    steps = duration * max(rates)
    if steps > MAX_STEPS:
        errors.append(
            f"{where}: [study] duration: {duration:g} s at {max(rates):g} Hz is {steps:.3g} "
            f"samples per scenario, more than {MAX_STEPS:.3g}"
        )
    delays = [math.ceil(d * r) for d in _values(factors, "delay", 0.0) for r in rates]
    samples = _values(factors, "delay_samples", 0)
    for d in samples:
        if d > MAX_DELAY * min(rates):
            errors.append(
                f'{where}: [factors] "delay_samples": {int(d)} samples is more than '
                f"{MAX_DELAY:g} s at {min(rates):g} Hz"
            )
            return
    longest = max([*delays, *(int(d) for d in samples)])
    if chunk_size is not None and chunk_size * (longest + 1) * 24 > MAX_CHUNK_BYTES:
        errors.append(
            f"{where}: [study] chunk_size: {chunk_size} scenarios × a {longest}-sample delay line "
            f"take {_size(chunk_size * (longest + 1) * 24)}; at most {_size(MAX_CHUNK_BYTES)}"
        )


def _values(factors: list[Factor], name: str, default: float) -> list[float]:
    factor = next((f for f in factors if f.name == name), None)
    return [float(v) for v in factor.values] if factor is not None else [default]


def _check_cross_rules(factors: list[Factor], base: Params, where: str, errors: list[str]) -> None:
    names = {f.name for f in factors}
    if "delay" in names and "delay_samples" in names:
        errors.append(f"{where}: [factors]: give delay [s] or delay_samples, not both")
    if "flywheel.material" in names and "flywheel.density" in names:
        errors.append(f"{where}: [factors]: give flywheel.material or flywheel.density, not both")
    disk = {"flywheel.diameter", "flywheel.thickness", "flywheel.density", "flywheel.material"}
    explicit = {"flywheel.mass", "flywheel.inertia"}
    if names & disk and names & explicit:
        errors.append(
            f"{where}: [factors]: flywheel disk geometry and explicit mass/inertia "
            "cannot both be factors"
        )
    fly = base.flywheel
    if (
        names & disk
        and fly.mass is not None
        and (fly.diameter is None or fly.thickness is None or fly.density is None)
    ):
        missing = [
            k
            for k in ("diameter", "thickness", "density")
            if getattr(fly, k) is None and f"flywheel.{k}" not in names
        ]
        if "flywheel.material" in names and "density" in missing:
            missing.remove("density")
        if missing:
            errors.append(
                f"{where}: [factors]: the base flywheel has explicit mass and inertia; a disk "
                f"factor needs flywheel.{missing[0]} too (or use the design-study preset)"
            )
    if "error.flywheel.diameter" in names and fly.diameter is None and not names & disk:
        errors.append(
            f'{where}: [factors] "error.flywheel.diameter": the base flywheel has no disk geometry'
        )


def load_spec(path: str | Path) -> StudySpec:
    """Read and validate a study spec; a bad file raises :class:`SpecError`."""
    path = Path(path)
    text = read_text_file(path, "study spec", SpecError)
    data = checks.parse_toml(text, SpecError, str(path))
    try:
        return parse_spec(data, str(path), path.parent)
    except RecursionError:
        raise SpecError(f"{path}: values nested too deeply") from None
