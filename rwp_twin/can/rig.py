"""Rig files: one TOML per physical (or emulated) rig on a CAN bus.

Sections (SI units; docs/can.md has the full reference)::

    [rig]       name, protocol ("odrive" | "cia402" | "epos2-current" | "moteus" |
                "mit"),
                preset | params (parameter file, relative to the rig file)
    [bus]       interface, channel, bitrate, timestamps ("frame" | "receive"),
                [bus.options] further python-can keyword arguments
    [wheel]     node, sign, offset [rad], torque_constant [N·m/A],
                current_limit [A], speed_limit [rad/s], watchdog_timeout [s],
                counts_per_rev (CANopen position unit), model (MIT mode: "AK80-9", ...)
    [pendulum]  source ("odrive" | "cia406" | "auxiliary" | "moteus" | "mit"), node,
                sign, offset [rad], counts_per_rev, object (auxiliary input's index),
                model (MIT mode)
    [messages]  encoder_period, heartbeat_period, torques_period,
                errors_period [s] (0 = not sent)
    [safety]    startup_timeout, heartbeat_timeout, stale_limit [s],
                shutdown ("idle" | "estop" for ODrive, "shutdown" | "quick_stop"
                for CANopen, "stop" | "brake" for moteus, "exit" for MIT mode)
    [canopen]   eds, encoder_eds (the drives' own EDS files, relative to the rig
                file; default the project's), host_node, host_heartbeat_period [s],
                configure_pdos (CANopen protocols only)
    [accelerometers]  frame_id, extended: the pendulum's two accelerometer boards send
                each sample on this frame (:mod:`rwp_twin.can.accelerometers`); what
                the boards are is the parameter file's [accelerometers]. Optional.

Encoder conventions: the twin's angle is ``sign · (raw − offset)``, where raw
is the drive's reading in radians; the wheel's sign also turns the twin's
current into the drive's. Errors name the file, the section, the key and the
reason on one line.
"""

from __future__ import annotations

import dataclasses
import ipaddress
import math
from dataclasses import dataclass, field
from importlib.resources import as_file
from importlib.resources.abc import Traversable
from pathlib import Path
from typing import Any

from rwp_twin import checks
from rwp_twin.can.canopen.heartbeat import HOST_NODE_IDS
from rwp_twin.can.errors import CanConfigError
from rwp_twin.can.mit.codec import MODELS as MIT_MODELS
from rwp_twin.can.registry import FD_PROTOCOLS, NODE_IDS, PROTOCOL_MODULES
from rwp_twin.can.transport import TIMESTAMP_SOURCES, BusConfig
from rwp_twin.errors import UserError
from rwp_twin.params import PRESETS, Params, load_params, preset
from rwp_twin.runtime.safety_bounds import MAX_STALE_LIMIT
from rwp_twin.shipped import rig_file, rig_names

PROTOCOLS = tuple(PROTOCOL_MODULES)
"""Motor-driver protocols a rig file may name (see :mod:`rwp_twin.can.registry`)."""
CANOPEN_PROTOCOLS = ("cia402", "epos2-current")
"""Protocols of the CANopen family (they take a ``[canopen]`` section)."""
PENDULUM_SOURCES = ("odrive", "cia406", "auxiliary", "moteus", "mit")
"""Where the pendulum angle comes from: ``odrive`` = a node sending encoder estimates;
``cia406`` = a CiA 406 encoder node; ``auxiliary`` = the wheel drive's auxiliary input;
``moteus``, ``mit`` = a second controller (actuator) of the family on the pivot."""
SHUTDOWN_MODES = ("idle", "estop", "shutdown", "quick_stop", "stop", "brake", "exit")
"""What the backend sends after zero torque on a fault or exit."""
MIN_PERIOD = 1e-3
"""Shortest period or timeout a rig file may give [s] other than 0 (off): the drives count
their message rates, ODrive's watchdog aside, and CANopen's timers in whole milliseconds."""
MAX_WATCHDOG = 1.0
"""Longest drive watchdog [s]: the time a drive goes on with the last current after the twin
died. The rig preset's pendulum falls with a time constant of 1/√a1 ≈ 0.14 s, so after 1 s
(seven of them) an unbalanced pendulum is over; a longer watchdog guards nothing, and 65.536 s
or more does not even fit CANopen's 0x1016 (it wrapped to "off")."""
MAX_HEARTBEAT_TIMEOUT = 5.0
"""Longest wait for a silent drive's heartbeat while armed [s] (loaded test machines use 2 s)."""
MAX_STARTUP_TIMEOUT = 60.0
"""Longest wait for one start-up step or the first feedback [s] (a booting drive: seconds)."""
MAX_MESSAGE_PERIOD = 10.0
"""Longest cyclic message period [s] (heartbeat, torques, errors; CANopen's 0x1017 holds
65.535 s, and a heartbeat slower than its timeout trips anyway)."""
_SOURCES_BY_FAMILY = {"odrive": ("odrive",), "canopen": ("cia406", "auxiliary"),
                      "moteus": ("moteus",), "mit": ("mit",)}  # fmt: skip
_SHUTDOWN_BY_FAMILY = {"odrive": ("idle", "estop"), "canopen": ("shutdown", "quick_stop"),
                       "moteus": ("stop", "brake"), "mit": ("exit",)}  # fmt: skip
_NO_HEARTBEAT_FAMILIES = ("canopen", "moteus", "mit")
"""Families whose rigs may have no heartbeat: a CANopen drive may send none (the authors'
EPOS2); a moteus or MIT-mode drive only answers, each answer carrying its status."""
VIRTUAL_FD_INTERFACES = frozenset({"virtual"})
"""Interfaces that carry CAN-FD frames with no ``fd`` option to ask for it."""


def family(protocol: str) -> str:
    """``canopen`` for the CANopen protocols, else the protocol's own name."""
    return "canopen" if protocol in CANOPEN_PROTOCOLS else protocol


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
    """Drive watchdog [s]: with no frame for this long it disarms (the emulator serves it).
    CANopen: the drive's consumer heartbeat time for the host's heartbeat (0x1016)."""
    counts_per_rev: int = 4096
    """CANopen: position actual value (0x6064) counts per motor revolution."""
    model: str | None = None
    """MIT mode: the actuator's model (its ranges), one of :data:`MIT_MODELS`."""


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
    counts_per_rev: int = 10000
    """CANopen: encoder counts per revolution of the pendulum."""
    object: int = 0x2500
    """``auxiliary``: the drive's object holding the auxiliary encoder position (int32)."""
    model: str | None = None
    """MIT mode: the pivot actuator's model."""


@dataclass(frozen=True)
class CanopenSettings:
    """How the twin is a CANopen master on this bus."""

    eds: Path | None = None
    """The wheel drive's EDS (None: the project's for the protocol)."""
    encoder_eds: Path | None = None
    """The CiA 406 encoder's EDS (None: the project's)."""
    host_node: int = 127
    """Node id of the twin's own heartbeat (0x700 + id), what the drive's consumer watches."""
    host_heartbeat_period: float = 0.01
    """Period of the twin's heartbeat [s]; 0 = none (the drive's consumer is then off)."""
    configure_pdos: bool = True
    """Write the PDO mapping into the drives at start-up (else they must already have it)."""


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
class AccelerometerFrame:
    """Where the pendulum's accelerometer boards send their samples on the bus."""

    frame_id: int
    """The frame's arbitration id (no drive's protocol may use it)."""
    extended: bool = False
    """A 29-bit id (else 11-bit)."""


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
    canopen: CanopenSettings = field(default_factory=CanopenSettings)
    preset: str | None = None
    """Parameter preset name, if the rig names one."""
    params_file: Path | None = None
    """Parameter file, if the rig names one (resolved against the rig's folder)."""
    accelerometers: AccelerometerFrame | None = None
    """The pendulum's accelerometer boards on the bus; None: the rig has none."""

    @property
    def drive_watchdog_off(self) -> bool:
        """True if nothing on the drive side stops the motor when the twin dies: a CANopen
        rig with no consumer heartbeat (``watchdog_timeout`` or ``host_heartbeat_period`` 0;
        the authors' EPOS2 set-up). A killed loop then leaves the last current on the drive.
        An ODrive rig always has its watchdog (the rig file refuses 0)."""
        if family(self.protocol) != "canopen":
            return self.wheel.watchdog_timeout <= 0
        return self.wheel.watchdog_timeout <= 0 or self.canopen.host_heartbeat_period <= 0

    @property
    def drive_watchdog_warning(self) -> str | None:
        """The one-line warning for arming this rig, or None if the drive has a watchdog."""
        if not self.drive_watchdog_off:
            return None
        heartbeat = (
            f", [canopen] host_heartbeat_period = {self.canopen.host_heartbeat_period:g}"
            if family(self.protocol) == "canopen"
            else ""
        )
        return (
            f"warning: {self.path} has no drive-side watchdog ([wheel] watchdog_timeout = "
            f"{self.wheel.watchdog_timeout:g}{heartbeat}): if the loop is killed, the drive "
            "keeps the last current; only the host's stale check watches this rig"
        )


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
        self,
        key: str,
        default: Any = None,
        *,
        minimum: float = 0.0,
        strict: bool = True,
        maximum: float = checks.FLOAT32_MAX,
        unit: str = "",
    ) -> float:
        """A number > ``minimum`` (≥ with ``strict=False``) and ≤ ``maximum``; every value
        of a rig file ends up in a float32 field or beside one, so it must stay finite there."""
        value = self._get(key, default)
        label = f"{self.where}: [{self.section}] {key}"
        with checks.as_error(CanConfigError):
            number = checks.number(label, value)
            if minimum == 0.0:
                number = (checks.positive if strict else checks.non_negative)(label, number)
            elif number < minimum or (strict and number == minimum):
                relation = "greater than" if strict else "at least"
                raise CanConfigError(f"{label}: must be {relation} {minimum:g}, got {value!r}")
            high = min(maximum, checks.FLOAT32_MAX)
            return checks.in_range(label, number, max(minimum, -checks.FLOAT32_MAX), high,
                                   unit, low_open=strict)

    def period(
        self, key: str, default: float, *, high: float, off: bool = False
    ) -> float:
        """A time [s] in [:data:`MIN_PERIOD`, ``high``], or 0 where ``off`` allows it."""
        given = self._get(key, default)
        with checks.as_error(CanConfigError):
            value = checks.number(f"{self.where}: [{self.section}] {key}", given)
        if value == 0.0 and off:
            return value
        if value <= 0.0 and not off:
            raise self.fail(key, f"must be positive, got {given!r}")
        if not MIN_PERIOD <= value <= high:
            zero = "; 0 = off" if off else ""
            raise self.fail(
                key, f"{value:g} s is outside [{MIN_PERIOD:g}, {high:g}] s{zero}"
            )
        return value

    def integer(self, key: str, default: Any = None, *, low: int = 0, high: int = 63) -> int:
        value = self._get(key, default)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(key, f"expected a whole number, got {value!r}")
        with checks.as_error(CanConfigError):
            return checks.whole_number(f"{self.where}: [{self.section}] {key}", value, low, high)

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
        "watchdog_timeout", "counts_per_rev", "model",
    ),
    "pendulum": ("node", "source", "sign", "offset", "counts_per_rev", "object", "model"),
    "messages": ("encoder_period", "heartbeat_period", "torques_period", "errors_period"),
    "safety": ("startup_timeout", "heartbeat_timeout", "stale_limit", "shutdown"),
    "canopen": ("eds", "encoder_eds", "host_node", "host_heartbeat_period", "configure_pdos"),
    "accelerometers": ("frame_id", "extended"),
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
    if interface == "udp_multicast" and channel is not None:
        _multicast_group(table, channel)
    bitrate = None
    if "bitrate" in table.data:
        bitrate = table.integer("bitrate", low=10_000, high=1_000_000)
    timestamps = table.choice("timestamps", "frame", TIMESTAMP_SOURCES)
    options = table.data.get("options", {})
    if not isinstance(options, dict):
        raise table.fail("options", f"expected a table, got {options!r}")
    known = _bus_keywords(interface)
    unknown = sorted(set(options) - known) if known is not None else []
    if unknown:
        raise table.fail(
            f"options.{unknown[0]}",
            f"not an option of the {interface!r} interface (expected one of "
            f"{', '.join(sorted(known or ()))})",
        )
    return BusConfig(interface, channel, bitrate, timestamps, dict(options))


def _fd_bus(table: _Table, bus: BusConfig, protocol: str) -> BusConfig:
    """A CAN-FD protocol's bus: refused on an interface that carries classic CAN only (its
    bus class has no ``fd`` option) or with ``fd = false``; else opened with ``fd = true``."""
    if protocol not in FD_PROTOCOLS:
        return bus
    fd = bus.options.get("fd")
    if fd is not None and fd is not True:
        raise table.fail("options.fd", f"{fd!r}, but protocol {protocol!r} sends CAN-FD frames")
    if bus.interface in VIRTUAL_FD_INTERFACES:
        return bus
    known = _bus_keywords(bus.interface)
    if known is None:  # an optional driver not installed: open_bus says so
        return bus
    if "fd" not in known:
        raise table.fail(
            "interface", f"{bus.interface!r} carries classic CAN only; protocol {protocol!r} "
            "needs CAN-FD (socketcan on an FD adapter such as an fdcanusb, pcan, kvaser, "
            "udp_multicast, virtual)"
        )
    return dataclasses.replace(bus, options={**bus.options, "fd": True})


def _multicast_group(table: _Table, channel: str) -> None:
    """A udp_multicast channel is the group's IP address (python-can would try to resolve
    anything else as a host name and fail deep inside the socket set-up)."""
    try:
        group = ipaddress.ip_address(channel)
    except ValueError:
        raise table.fail(
            "channel", f"{channel!r} is not an IP address (udp_multicast needs a multicast "
            "group such as 239.74.163.2)"
        ) from None
    if not group.is_multicast:
        raise table.fail("channel", f"{channel} is not a multicast address (224.0.0.0/4, ff00::/8)")


def _bus_keywords(interface: str) -> set[str] | None:
    """The keyword options python-can's ``interface`` takes, or None if it cannot tell.

    python-can hands unknown keywords to ``**kwargs`` and drops them, so a misspelt option
    would pass silently; each bus class names its own options in its signature.
    """
    import importlib
    import inspect

    from can.interfaces import BACKENDS

    if interface not in BACKENDS:
        return None
    module, name = BACKENDS[interface]
    try:
        cls = getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError):  # an optional driver not installed: open_bus says so
        return None
    # channel and bitrate have keys of their own in [bus]
    given_elsewhere = {"self", "channel", "bitrate"}
    parameters = inspect.signature(cls.__init__).parameters.values()
    named = {p.name for p in parameters if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)}
    return named - given_elsewhere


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
        # The drive must not be told more than the motor takes: its current, and its
        # no-load speed U_max/k (faster than that it cannot be driven).
        current_limit=table.number("current_limit", motor.max_current,
                                   maximum=motor.max_current, unit="A"),
        speed_limit=table.number("speed_limit", WheelAxis.speed_limit,
                                 maximum=motor.max_voltage / motor.torque_constant,
                                 unit="rad/s"),
        # 0 = no consumer heartbeat (CANopen) or CAN timeout (MIT mode); an ODrive and a
        # moteus always have their watchdog.
        watchdog_timeout=table.period(
            "watchdog_timeout", WheelAxis.watchdog_timeout, high=MAX_WATCHDOG,
            off=family(protocol) in ("canopen", "mit"),
        ),
        counts_per_rev=table.integer(
            "counts_per_rev", WheelAxis.counts_per_rev, low=1, high=2**31 - 1
        ),
        model=_model(table, protocol),
    )
    if wheel.model is not None:
        _check_model_ranges(table, wheel)
    return wheel


def _model(table: _Table, protocol: str) -> str | None:
    """The MIT-mode model a rig names (required there, refused elsewhere)."""
    if protocol != "mit":
        if "model" in table.data:
            raise table.fail("model", "only for protocol \"mit\" (an MIT-mode actuator's model)")
        return None
    name = table.string("model", _REQUIRED)
    if name not in MIT_MODELS:
        raise table.fail(
            "model", f"unknown MIT-mode model {name!r} (known: {', '.join(MIT_MODELS)})"
        )
    return name


def _check_model_ranges(table: _Table, wheel: WheelAxis) -> None:
    """What the twin asks of the wheel must fit the model's MIT-mode ranges: the speed it
    may reach is reported in ±velocity, the torque it commands sent in ±torque."""
    model = MIT_MODELS[wheel.model or ""]
    if wheel.speed_limit > model.velocity:
        raise table.fail(
            "speed_limit", f"{wheel.speed_limit:g} rad/s is beyond the {model.name}'s "
            f"velocity range ±{model.velocity:g} rad/s"
        )
    torque = wheel.current_limit * wheel.torque_constant
    if torque > model.torque:
        raise table.fail(
            "current_limit", f"{wheel.current_limit:g} A is {torque:g} N·m, beyond the "
            f"{model.name}'s torque range ±{model.torque:g} N·m"
        )


def _pendulum(table: _Table, protocol: str) -> PendulumEncoder:
    sources = _SOURCES_BY_FAMILY[family(protocol)]
    pendulum = PendulumEncoder(
        node=_node(table, protocol),
        source=table.choice("source", sources[0], sources),
        sign=table.sign("sign"),
        offset=table.angle("offset"),
        counts_per_rev=table.integer(
            "counts_per_rev", PendulumEncoder.counts_per_rev, low=1, high=2**31 - 1
        ),
        object=table.integer("object", PendulumEncoder.object, low=0x2000, high=0x6FFF),
        model=_model(table, protocol),
    )
    return pendulum


def _canopen(table: _Table, folder: Path, nodes: tuple[int, int]) -> CanopenSettings:
    def path(key: str) -> Path | None:
        name = table.string(key)
        return None if name is None else (folder / name).resolve()

    configure = table.data.get("configure_pdos", True)
    if not isinstance(configure, bool):
        raise table.fail("configure_pdos", f"expected true or false, got {configure!r}")
    settings = CanopenSettings(
        eds=path("eds"),
        encoder_eds=path("encoder_eds"),
        host_node=table.integer(
            "host_node", CanopenSettings.host_node,
            low=HOST_NODE_IDS.start, high=HOST_NODE_IDS.stop - 1,
        ),
        host_heartbeat_period=table.period(
            "host_heartbeat_period", CanopenSettings.host_heartbeat_period,
            high=MAX_WATCHDOG, off=True,
        ),
        configure_pdos=configure,
    )
    if settings.host_node in nodes:
        raise table.fail("host_node", f"{settings.host_node} is a drive's node id")
    return settings


def _messages(table: _Table, protocol: str) -> MessagePeriods:
    canopen = family(protocol) in _NO_HEARTBEAT_FAMILIES
    periods = MessagePeriods(
        encoder=table.period("encoder_period", MessagePeriods.encoder, high=MAX_STALE_LIMIT),
        heartbeat=table.period(
            "heartbeat_period", MessagePeriods.heartbeat, high=MAX_MESSAGE_PERIOD, off=canopen
        ),
        torques=table.period(
            "torques_period", MessagePeriods.torques, high=MAX_MESSAGE_PERIOD, off=True
        ),
        errors=table.period(
            "errors_period", MessagePeriods.errors, high=MAX_MESSAGE_PERIOD, off=True
        ),
    )
    return periods


def _safety(table: _Table, protocol: str) -> SafetySettings:
    modes = _SHUTDOWN_BY_FAMILY[family(protocol)]
    safety = SafetySettings(
        startup_timeout=table.period(
            "startup_timeout", SafetySettings.startup_timeout, high=MAX_STARTUP_TIMEOUT
        ),
        heartbeat_timeout=table.period(
            "heartbeat_timeout", SafetySettings.heartbeat_timeout, high=MAX_HEARTBEAT_TIMEOUT
        ),
        stale_limit=table.period("stale_limit", SafetySettings.stale_limit, high=MAX_STALE_LIMIT),
        shutdown=table.choice("shutdown", modes[0], modes),
    )
    return safety


_CANOPEN_SHARED_IDS = (0x000, 0x080, 0x100)
"""CANopen ids of no node: NMT, SYNC, TIME."""


def _accelerometers(table: _Table, protocol: str, nodes: tuple[int, ...]) -> AccelerometerFrame:
    """The boards' frame, refused where the drives' protocol uses the id: matched first, it
    would hide a drive's frame from the backend."""
    extended = table.data.get("extended", False)
    if not isinstance(extended, bool):
        raise table.fail("extended", f"expected true or false, got {extended!r}")
    frame_id = table.integer("frame_id", _REQUIRED, low=1,
                             high=0x1FFFFFFF if extended else 0x7FF)
    kind = family(protocol)
    used: str | None = None
    if kind == "odrive" and not extended and frame_id >> 5 in nodes:
        used = f"CAN Simple frame of node {frame_id >> 5} (node << 5 | command)"
    elif kind == "canopen" and not extended and (
            frame_id in _CANOPEN_SHARED_IDS or frame_id & 0x7F in nodes):
        used = ("an NMT, SYNC or TIME frame" if frame_id in _CANOPEN_SHARED_IDS
                else f"a CANopen frame of node {frame_id & 0x7F} (function code + node)")
    elif kind == "mit" and not extended and frame_id in (0, *nodes):
        used = "an MIT-mode command or reply id"
    elif kind == "moteus" and extended and frame_id >> 16 == 0:
        used = "a moteus id (source << 8 | destination, extended)"
    if used is not None:
        raise table.fail("frame_id", f"0x{frame_id:X} is {used}; choose an id no drive uses")
    return AccelerometerFrame(frame_id, extended)


def _check_timing(
    where: str,
    protocol: str,
    wheel: WheelAxis,
    messages: MessagePeriods,
    safety: SafetySettings,
    canopen: CanopenSettings,
) -> None:
    """The times that only make sense together: each watcher waits longer than what it
    watches comes, or it trips on a healthy rig (and a watchdog that cannot be fed is off)."""
    if messages.encoder >= safety.stale_limit:
        raise CanConfigError(
            f"{where}: [messages] encoder_period: {messages.encoder:g} s is not shorter than "
            f"[safety] stale_limit {safety.stale_limit:g} s: every reading would be stale"
        )
    if messages.heartbeat > 0 and messages.heartbeat >= safety.heartbeat_timeout:
        raise CanConfigError(
            f"{where}: [messages] heartbeat_period: {messages.heartbeat:g} s is not shorter "
            f"than [safety] heartbeat_timeout {safety.heartbeat_timeout:g} s"
        )
    if family(protocol) != "canopen":
        return
    host, watchdog = canopen.host_heartbeat_period, wheel.watchdog_timeout
    if watchdog > 0 and host == 0:
        raise CanConfigError(
            f"{where}: [wheel] watchdog_timeout: {watchdog:g} s needs the twin's heartbeat "
            "([canopen] host_heartbeat_period > 0), which the drive's consumer watches; "
            "set both, or both to 0 for no drive-side watchdog"
        )
    if watchdog > 0 and host >= watchdog:
        raise CanConfigError(
            f"{where}: [canopen] host_heartbeat_period: {host:g} s is not shorter than "
            f"[wheel] watchdog_timeout {watchdog:g} s: the drive would trip between heartbeats"
        )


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
    bus_table = _section(where, data, "bus", True)
    bus = _fd_bus(bus_table, _bus(bus_table), protocol)
    wheel = _wheel(_section(where, data, "wheel", True), params, protocol)
    pendulum = _pendulum(_section(where, data, "pendulum", True), protocol)
    auxiliary = pendulum.source == "auxiliary"
    if auxiliary and pendulum.node != wheel.node:
        raise CanConfigError(
            f"{where}: [pendulum] node: {pendulum.node} is not the wheel's node "
            f"{wheel.node}; an auxiliary input is the wheel drive's own"
        )
    if not auxiliary and pendulum.node == wheel.node:
        raise CanConfigError(
            f"{where}: [pendulum] node: {pendulum.node} is the wheel's node; "
            "the pendulum encoder reports as its own node"
        )
    messages = _messages(_section(where, data, "messages", False), protocol)
    safety = _safety(_section(where, data, "safety", False), protocol)
    if "canopen" in data and family(protocol) != "canopen":
        raise CanConfigError(
            f"{where}: [canopen]: only for the CANopen protocols ({', '.join(CANOPEN_PROTOCOLS)})"
        )
    canopen = _canopen(
        _section(where, data, "canopen", False), path.parent, (wheel.node, pendulum.node)
    )
    _check_timing(where, protocol, wheel, messages, safety, canopen)
    nodes = (wheel.node, pendulum.node)
    if family(protocol) == "canopen":
        nodes = (*nodes, canopen.host_node)
    accelerometers = None
    if "accelerometers" in data:
        accelerometers = _accelerometers(
            _section(where, data, "accelerometers", True), protocol, nodes
        )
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
        canopen,
        preset_name,
        params_file,
        accelerometers,
    )


def load_rig(path: str | Path) -> Rig:
    """Read and validate a rig file, or a shipped rig given by its bare name
    (``emulated-odrive``; a file of that name in the working directory wins); every
    problem is a one-line :class:`CanConfigError`."""
    path = Path(path)
    shipped = _shipped_rig(path)
    if shipped is not None:
        # A wheel installs its data as plain files, so the path stays valid after the block.
        with as_file(shipped) as real:
            return _load_rig_file(Path(real))
    return _load_rig_file(path)


def _shipped_rig(path: Path) -> Traversable | None:
    """The shipped rig a bare name means; a file of that name in the working directory wins."""
    if path.name != str(path) or path.exists():
        return None
    return rig_file(path.name)


def _load_rig_file(path: Path) -> Rig:
    if not path.exists():
        raise CanConfigError(
            f"{path}: no such rig file (shipped rigs, usable by name: {', '.join(rig_names())})"
        )
    data = checks.read_toml(path, CanConfigError, "rig")
    try:
        return rig_from_dict(data, path)
    except CanConfigError:
        raise
    except UserError as exc:  # a bad parameter file named by the rig
        raise CanConfigError(f"{path}: [rig] params: {exc}") from None
