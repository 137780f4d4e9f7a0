"""Rig files: one TOML per physical (or emulated) rig on a CAN bus.

Sections (SI units; docs/can.md has the full reference)::

    [rig]       name, protocol ("odrive"), preset | params (parameter file,
                relative to the rig file)
    [bus]       interface, channel, bitrate, timestamps ("frame" | "receive"),
                [bus.options] further python-can keyword arguments
    [wheel]     node, sign, offset [rad], torque_constant [N·m/A],
                current_limit [A], speed_limit [rad/s], watchdog_timeout [s]
    [pendulum]  source ("odrive"), node, sign, offset [rad]
    [messages]  encoder_period, heartbeat_period, torques_period,
                errors_period [s] (0 = not sent)
    [safety]    startup_timeout, heartbeat_timeout, stale_limit [s],
                shutdown ("idle" | "estop")

Encoder conventions: the twin's angle is ``sign · (raw − offset)``, where raw
is the drive's reading in radians; the wheel's sign also turns the twin's
current into the drive's. Errors name the file, the section, the key and the
reason on one line.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rwp_twin.can.errors import CanConfigError
from rwp_twin.can.registry import NODE_IDS, PROTOCOL_MODULES
from rwp_twin.can.transport import TIMESTAMP_SOURCES, BusConfig
from rwp_twin.errors import UserError
from rwp_twin.params import PRESETS, Params, load_params, preset

PROTOCOLS = tuple(PROTOCOL_MODULES)
"""Motor-driver protocols a rig file may name (see :mod:`rwp_twin.can.registry`)."""
PENDULUM_SOURCES = ("odrive",)
"""Where the pendulum angle comes from: ``odrive`` = a node sending encoder estimates."""
SHUTDOWN_MODES = ("idle", "estop")
"""What the backend sends after zero torque on a fault or exit."""


@dataclass(frozen=True)
class WheelAxis:
    """The drive that spins the reaction wheel."""

    node: int
    """CAN node id of the drive (axis)."""
    sign: int = 1
    """+1 if the drive's positive direction is the twin's positive θ_r, else −1."""
    offset: float = 0.0
    """Raw drive angle [rad] at θ_r = 0 (irrelevant for balancing, kept for display)."""
    torque_constant: float = 0.0369
    """k [N·m/A] as configured in the drive: converts our current to its torque command."""
    current_limit: float = 5.0
    """Motor current limit sent to the drive [A]."""
    speed_limit: float = 300.0
    """Velocity limit sent to the drive [rad/s] (the drive limits torque above it)."""
    watchdog_timeout: float = 0.05
    """Drive watchdog [s]: with no frame for this long it disarms (the emulator serves it)."""


@dataclass(frozen=True)
class PendulumEncoder:
    """Where the pendulum angle comes from."""

    node: int
    """CAN node id that reports the pendulum encoder."""
    source: str = "odrive"
    """Kind of source, one of :data:`PENDULUM_SOURCES`."""
    sign: int = 1
    """+1 if the encoder's positive direction is the twin's positive θ, else −1."""
    offset: float = 0.0
    """Raw encoder angle [rad] when the pendulum is upright."""


@dataclass(frozen=True)
class MessagePeriods:
    """Cyclic message periods the drives are configured with [s]; 0 = not sent."""

    encoder: float = 0.001
    heartbeat: float = 0.1
    torques: float = 0.0
    errors: float = 0.0


@dataclass(frozen=True)
class SafetySettings:
    """How long the backend waits and what it sends on the way out."""

    startup_timeout: float = 1.0
    """Longest wait for the drive to report closed loop after the start-up frames [s]."""
    heartbeat_timeout: float = 0.35
    """No heartbeat from a node for this long is a fault [s]."""
    stale_limit: float = 0.02
    """A measurement older than this is stale [s] (the supervisor's cut-off)."""
    shutdown: str = "idle"
    """``idle`` (Set_Axis_State IDLE) or ``estop`` after zero torque."""


@dataclass(frozen=True)
class Rig:
    """A validated rig file."""

    path: Path
    """Where it was read from."""
    name: str
    protocol: str
    params: Params
    bus: BusConfig
    wheel: WheelAxis
    pendulum: PendulumEncoder
    messages: MessagePeriods = field(default_factory=MessagePeriods)
    safety: SafetySettings = field(default_factory=SafetySettings)
    preset: str | None = None
    """Parameter preset name, if the rig names one."""
    params_file: Path | None = None
    """Parameter file, if the rig names one (resolved against the rig's folder)."""


class _Table:
    """One TOML table being validated; unknown keys are refused before anything is read."""

    def __init__(self, where: str, section: str, data: Any, keys: tuple[str, ...]) -> None:
        if not isinstance(data, dict):
            raise CanConfigError(f"{where}: [{section}]: expected a table, got {data!r}")
        self.where, self.section, self.data = where, section, data
        unknown = sorted(set(data) - set(keys))
        if unknown:
            raise self.fail(unknown[0], f"unknown key (expected one of {', '.join(keys)})")

    def fail(self, key: str, reason: str) -> CanConfigError:
        return CanConfigError(f"{self.where}: [{self.section}] {key}: {reason}")

    def _get(self, key: str, default: Any) -> Any:
        if key not in self.data:
            if default is _REQUIRED:
                raise self.fail(key, "missing key")
            return default
        return self.data[key]

    def number(
        self, key: str, default: Any = None, *, minimum: float = 0.0, strict: bool = True
    ) -> float:
        value = self._get(key, default)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.fail(key, f"expected a number, got {value!r}")
        if not math.isfinite(value):
            raise self.fail(key, f"must be finite, got {value!r}")
        if value < minimum or (strict and value == minimum):
            relation = "greater than" if strict else "at least"
            raise self.fail(key, f"must be {relation} {minimum:g}, got {value!r}")
        return float(value)

    def integer(self, key: str, default: Any = None, *, low: int = 0, high: int = 63) -> int:
        value = self._get(key, default)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(key, f"expected a whole number, got {value!r}")
        if not low <= value <= high:
            raise self.fail(key, f"must be in {low}..{high}, got {value}")
        return value

    def sign(self, key: str) -> int:
        value = self._get(key, 1)
        if isinstance(value, bool) or value not in (1, -1):
            raise self.fail(key, f"must be 1 or -1, got {value!r}")
        return int(value)

    def angle(self, key: str) -> float:
        return self.number(key, 0.0, minimum=-math.inf, strict=False)

    def choice(self, key: str, default: Any, choices: tuple[str, ...]) -> str:
        value = self._get(key, default)
        if value not in choices:
            raise self.fail(key, f"expected one of {', '.join(choices)}, got {value!r}")
        return value

    def string(self, key: str, default: Any = None) -> str | None:
        value = self._get(key, default)
        if value is not None and not isinstance(value, str):
            raise self.fail(key, f"expected a string, got {value!r}")
        return value


_REQUIRED = object()
_KEYS = {
    "rig": ("name", "protocol", "preset", "params"),
    "bus": ("interface", "channel", "bitrate", "timestamps", "options"),
    "wheel": (
        "node", "sign", "offset", "torque_constant", "current_limit", "speed_limit",
        "watchdog_timeout",
    ),
    "pendulum": ("node", "source", "sign", "offset"),
    "messages": ("encoder_period", "heartbeat_period", "torques_period", "errors_period"),
    "safety": ("startup_timeout", "heartbeat_timeout", "stale_limit", "shutdown"),
}  # fmt: skip
_SECTIONS = tuple(_KEYS)


def _section(where: str, data: dict[str, Any], name: str, required: bool) -> _Table:
    if name not in data and required:
        raise CanConfigError(f"{where}: [{name}]: missing section")
    return _Table(where, name, data.get(name, {}), _KEYS[name])


def _params(table: _Table, folder: Path) -> tuple[Params, str | None, Path | None]:
    preset_name = table.string("preset")
    params_name = table.string("params")
    if preset_name is not None and params_name is not None:
        raise table.fail("params", "give preset or params, not both")
    if params_name is not None:
        params_file = (folder / params_name).resolve()
        return load_params(params_file), None, params_file
    name = preset_name or "rig"
    if name not in PRESETS:
        raise table.fail("preset", f"expected one of {', '.join(PRESETS)}, got {name!r}")
    return preset(name), name, None


def _bus(table: _Table) -> BusConfig:
    interface = table.string("interface", _REQUIRED)
    assert interface is not None
    channel = table.string("channel")
    bitrate = None
    if "bitrate" in table.data:
        bitrate = table.integer("bitrate", low=10_000, high=1_000_000)
    timestamps = table.choice("timestamps", "frame", TIMESTAMP_SOURCES)
    options = table.data.get("options", {})
    if not isinstance(options, dict):
        raise table.fail("options", f"expected a table, got {options!r}")
    return BusConfig(interface, channel, bitrate, timestamps, dict(options))


def _node(table: _Table, protocol: str) -> int:
    ids = NODE_IDS[protocol]
    return table.integer("node", _REQUIRED, low=ids.start, high=ids.stop - 1)


def _wheel(table: _Table, params: Params, protocol: str) -> WheelAxis:
    motor = params.motor
    wheel = WheelAxis(
        node=_node(table, protocol),
        sign=table.sign("sign"),
        offset=table.angle("offset"),
        torque_constant=table.number("torque_constant", motor.torque_constant),
        current_limit=table.number("current_limit", motor.max_current),
        speed_limit=table.number("speed_limit", WheelAxis.speed_limit),
        watchdog_timeout=table.number("watchdog_timeout", WheelAxis.watchdog_timeout),
    )
    return wheel


def _pendulum(table: _Table, protocol: str) -> PendulumEncoder:
    pendulum = PendulumEncoder(
        node=_node(table, protocol),
        source=table.choice("source", "odrive", PENDULUM_SOURCES),
        sign=table.sign("sign"),
        offset=table.angle("offset"),
    )
    return pendulum


def _messages(table: _Table) -> MessagePeriods:
    periods = MessagePeriods(
        encoder=table.number("encoder_period", MessagePeriods.encoder),
        heartbeat=table.number("heartbeat_period", MessagePeriods.heartbeat),
        torques=table.number("torques_period", MessagePeriods.torques, strict=False),
        errors=table.number("errors_period", MessagePeriods.errors, strict=False),
    )
    return periods


def _safety(table: _Table) -> SafetySettings:
    safety = SafetySettings(
        startup_timeout=table.number("startup_timeout", SafetySettings.startup_timeout),
        heartbeat_timeout=table.number("heartbeat_timeout", SafetySettings.heartbeat_timeout),
        stale_limit=table.number("stale_limit", SafetySettings.stale_limit),
        shutdown=table.choice("shutdown", SafetySettings.shutdown, SHUTDOWN_MODES),
    )
    return safety


def rig_from_dict(data: dict[str, Any], path: Path) -> Rig:
    """Validate the parsed TOML of a rig file read from ``path``."""
    where = str(path)
    unknown = sorted(set(data) - set(_SECTIONS))
    if unknown:
        raise CanConfigError(
            f"{where}: [{unknown[0]}]: unknown section (expected one of {', '.join(_SECTIONS)})"
        )
    head = _section(where, data, "rig", True)
    name = head.string("name") or path.stem
    protocol = head.choice("protocol", "odrive", PROTOCOLS)
    params, preset_name, params_file = _params(head, path.parent)
    bus = _bus(_section(where, data, "bus", True))
    wheel = _wheel(_section(where, data, "wheel", True), params, protocol)
    pendulum = _pendulum(_section(where, data, "pendulum", True), protocol)
    if pendulum.node == wheel.node:
        raise CanConfigError(
            f"{where}: [pendulum] node: {pendulum.node} is the wheel's node; "
            "the pendulum encoder reports as its own node"
        )
    messages = _messages(_section(where, data, "messages", False))
    safety = _safety(_section(where, data, "safety", False))
    return Rig(
        path,
        name,
        protocol,
        params,
        bus,
        wheel,
        pendulum,
        messages,
        safety,
        preset_name,
        params_file,
    )


def load_rig(path: str | Path) -> Rig:
    """Read and validate a rig file; every problem is a one-line :class:`CanConfigError`."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise CanConfigError(f"{path}: no such rig file") from None
    except OSError as exc:
        raise CanConfigError(f"{path}: cannot read: {exc.strerror}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise CanConfigError(f"{path}: not valid TOML: {exc}") from None
    try:
        return rig_from_dict(data, path)
    except CanConfigError:
        raise
    except UserError as exc:  # a bad parameter file named by the rig
        raise CanConfigError(f"{path}: [rig] params: {exc}") from None
