"""Physical parameters of a reaction-wheel pendulum: dataclasses, presets, TOML files.

Every quantity is SI (m, kg, s, rad, A, V, N·m). The file format is the one of
DESIGN.md §6: four sections ``[pendulum]``, ``[flywheel]``, ``[motor]`` and
``[sensors]``. A bad file raises :class:`ParameterError` whose message is one
line naming the file, the key and the reason.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rwp_twin.errors import UserError

GRAVITY = 9.81
"""Standard gravity used by the note and both presets [m/s²]."""


class ParameterError(UserError):
    """A parameter file or value is invalid; the message is one line for the user."""


@dataclass(frozen=True)
class Pendulum:
    """The pendulum body without the rotor."""

    mass: float
    """m_p: pendulum mass [kg]."""
    com_distance: float
    """l_p: pivot to the pendulum's centre of mass [m]."""
    inertia: float
    """J_p: inertia about the pendulum's own centre of mass [kg·m²]."""
    friction: float = 0.0
    """C_p: viscous friction in the pivot [N·m·s/rad]."""


@dataclass(frozen=True)
class Flywheel:
    """The rotor: a solid disk on a hub, or explicit mass and inertia.

    With ``mass`` and ``inertia`` given they override the disk geometry for the
    dynamics; the geometry, when present, still sizes the drawing.
    """

    distance: float
    """l_r: pivot to the rotor's centre of mass [m]."""
    diameter: float | None = None
    """Disk diameter D [m]."""
    thickness: float | None = None
    """Disk thickness [m]."""
    density: float | None = None
    """Disk material density [kg/m³]."""
    hub_inertia: float = 0.0
    """Inertia of everything that spins besides the disk (motor rotor, hub) [kg·m²]."""
    hub_mass: float = 0.0
    """Mass carried at the rotor axis besides the disk (motor, hub) [kg]."""
    friction: float = 0.0
    """C_r: viscous friction of the rotor bearing [N·m·s/rad]."""
    mass: float | None = None
    """Explicit total rotor mass m_r [kg]; overrides the disk geometry."""
    inertia: float | None = None
    """Explicit total rotor inertia J_r [kg·m²]; overrides the disk geometry."""

    @property
    def disk_mass(self) -> float:
        """Mass of the disk alone, density·thickness·π·r² [kg] (0 without geometry)."""
        if self.diameter is None or self.thickness is None or self.density is None:
            return 0.0
        return self.density * self.thickness * math.pi * (self.diameter / 2.0) ** 2

    @property
    def total_mass(self) -> float:
        """m_r: everything carried at the rotor axis [kg]."""
        if self.mass is not None:
            return self.mass
        return self.disk_mass + self.hub_mass

    @property
    def total_inertia(self) -> float:
        """J_r: inertia of everything that spins about the rotor axis [kg·m²]."""
        if self.inertia is not None:
            return self.inertia
        radius = (self.diameter or 0.0) / 2.0
        return self.hub_inertia + 0.5 * self.disk_mass * radius**2

    @property
    def display_diameter(self) -> float:
        """Diameter to draw [m]: the geometry's, else that of a disk with J_r and m_r."""
        if self.diameter is not None:
            return self.diameter
        return 2.0 * math.sqrt(2.0 * self.total_inertia / self.total_mass)


@dataclass(frozen=True)
class Motor:
    """The BLDC motor and its driver."""

    torque_constant: float
    """k: torque per current, equal to the back-EMF constant [N·m/A] = [V·s/rad]."""
    resistance: float
    """R: winding resistance [Ω]."""
    max_voltage: float
    """U_max: largest terminal voltage [V]."""
    max_current: float
    """Largest current the driver delivers [A]."""
    inductance: float = 0.0
    """L: winding inductance [H]; 0 means neglected."""


@dataclass(frozen=True)
class Sensors:
    """Encoders and their imperfections."""

    pendulum_cpr: int = 0
    """Pendulum encoder counts per revolution; 0 means an ideal, unquantised angle."""
    wheel_cpr: int = 0
    """Motor encoder counts per revolution; 0 means ideal."""
    pendulum_bias: float = 0.0
    """δ: constant offset of the measured pendulum angle [rad]."""
    noise_std: float = 0.0
    """Standard deviation of Gaussian noise on both measured angles [rad]."""


@dataclass(frozen=True)
class Params:
    """A complete rig description and the constants derived from it."""

    pendulum: Pendulum
    flywheel: Flywheel
    motor: Motor
    sensors: Sensors = field(default_factory=Sensors)
    gravity: float = GRAVITY
    """g [m/s²]."""

    @property
    def rotor_inertia(self) -> float:
        """J_r [kg·m²]."""
        return self.flywheel.total_inertia

    @property
    def ml(self) -> float:
        """ml = m_p·l_p + m_r·l_r [kg·m]."""
        return (
            self.pendulum.mass * self.pendulum.com_distance
            + self.flywheel.total_mass * self.flywheel.distance
        )

    @property
    def J(self) -> float:
        """J = J_p + m_p·l_p² + m_r·l_r²: pendulum plus rotor mass about the pivot [kg·m²]."""
        return (
            self.pendulum.inertia
            + self.pendulum.mass * self.pendulum.com_distance**2
            + self.flywheel.total_mass * self.flywheel.distance**2
        )

    @property
    def a1(self) -> float:
        """a1 = ml·g/J [1/s²]."""
        return self.ml * self.gravity / self.J

    @property
    def b1(self) -> float:
        """b1 = −k/J: pendulum acceleration per ampere [rad/(s²·A)]."""
        return -self.motor.torque_constant / self.J

    @property
    def b2(self) -> float:
        """b2 = (J + J_r)·k/(J·J_r): relative wheel acceleration per ampere [rad/(s²·A)]."""
        jr = self.rotor_inertia
        return (self.J + jr) * self.motor.torque_constant / (self.J * jr)

    def with_flywheel(self, **changes: Any) -> Params:
        """A copy with some flywheel fields replaced (validated like a file)."""
        params = dataclasses.replace(self, flywheel=dataclasses.replace(self.flywheel, **changes))
        validate(params)
        return params

    def with_diameter(self, diameter: float) -> Params:
        """A copy whose disk has ``diameter`` [m]; explicit mass and inertia are dropped."""
        return self.with_flywheel(diameter=diameter, mass=None, inertia=None)

    def derived(self) -> dict[str, float]:
        """The derived constants by name, in SI units."""
        return {
            "rotor_mass": self.flywheel.total_mass,
            "rotor_inertia": self.rotor_inertia,
            "ml": self.ml,
            "J": self.J,
            "a1": self.a1,
            "b1": self.b1,
            "b2": self.b2,
        }

    def to_dict(self) -> dict[str, Any]:
        """The resolved parameters as nested plain data, sections as in a parameter file."""
        return {
            "pendulum": dataclasses.asdict(self.pendulum),
            "flywheel": dataclasses.asdict(self.flywheel),
            "motor": dataclasses.asdict(self.motor),
            "sensors": dataclasses.asdict(self.sensors),
            "gravity": self.gravity,
        }


# --- file format --------------------------------------------------------------

_SECTIONS: dict[str, type] = {
    "pendulum": Pendulum,
    "flywheel": Flywheel,
    "motor": Motor,
    "sensors": Sensors,
}
_REQUIRED_SECTIONS = ("pendulum", "flywheel", "motor")
# Quantities that must be > 0 (a zero mass, length, inertia or resistance is
# not a rig); those that may be 0 but never negative.
_POSITIVE = {
    "pendulum": ("mass", "com_distance", "inertia"),
    "flywheel": ("distance", "thickness", "density", "mass", "inertia"),
    "motor": ("torque_constant", "resistance", "max_voltage", "max_current"),
}
_NON_NEGATIVE = {
    "pendulum": ("friction",),
    # A zero diameter is the bare hub: the sizing sweep starts there.
    "flywheel": ("diameter", "hub_inertia", "hub_mass", "friction"),
    "motor": ("inductance",),
    "sensors": ("pendulum_cpr", "wheel_cpr", "noise_std"),
}
_INTEGER_KEYS = {("sensors", "pendulum_cpr"), ("sensors", "wheel_cpr")}


def _field_names(cls: type) -> list[str]:
    return [f.name for f in dataclasses.fields(cls)]


def _required_names(cls: type) -> list[str]:
    return [
        f.name
        for f in dataclasses.fields(cls)
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    ]


def _check_number(where: str, section: str, key: str, value: Any) -> float | int:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ParameterError(f"{where}: [{section}] {key}: expected a number, got {value!r}")
    if not math.isfinite(value):
        raise ParameterError(f"{where}: [{section}] {key}: must be finite, got {value!r}")
    if (section, key) in _INTEGER_KEYS:
        if not float(value).is_integer():
            raise ParameterError(
                f"{where}: [{section}] {key}: must be a whole number, got {value!r}"
            )
        value = int(value)
    if key in _POSITIVE.get(section, ()) and value <= 0:
        raise ParameterError(f"{where}: [{section}] {key}: must be positive, got {value!r}")
    if key in _NON_NEGATIVE.get(section, ()) and value < 0:
        raise ParameterError(f"{where}: [{section}] {key}: must not be negative, got {value!r}")
    number: float | int = value
    return number


def params_from_dict(data: dict[str, Any], where: str = "<parameters>") -> Params:
    """Build and validate :class:`Params` from nested data shaped like a parameter file.

    ``where`` names the source (a file path) in error messages. A top-level
    ``gravity`` key [m/s²] is accepted besides the four sections.
    """
    unknown = sorted(set(data) - set(_SECTIONS) - {"gravity"})
    if unknown:
        raise ParameterError(
            f"{where}: [{unknown[0]}]: unknown section (expected one of "
            f"{', '.join(_SECTIONS)}, or the key gravity)"
        )
    for section in _REQUIRED_SECTIONS:
        if section not in data:
            raise ParameterError(f"{where}: [{section}]: missing section")
    built: dict[str, Any] = {}
    for section, cls in _SECTIONS.items():
        table = data.get(section, {})
        if not isinstance(table, dict):
            raise ParameterError(f"{where}: [{section}]: expected a table, got {table!r}")
        names = _field_names(cls)
        for key in table:
            if key not in names:
                raise ParameterError(
                    f"{where}: [{section}] {key}: unknown key (expected one of {', '.join(names)})"
                )
        for key in _required_names(cls):
            if key not in table:
                raise ParameterError(f"{where}: [{section}] {key}: missing key")
        values = {key: _check_number(where, section, key, value) for key, value in table.items()}
        built[section] = cls(**values)
    gravity = _check_number(where, "", "gravity", data.get("gravity", GRAVITY))
    if gravity <= 0:
        raise ParameterError(f"{where}: gravity: must be positive, got {gravity!r}")
    params = Params(gravity=float(gravity), **built)
    validate(params, where)
    return params


def validate(params: Params, where: str = "<parameters>") -> None:
    """Check the cross-field rules a dataclass alone cannot; raise :class:`ParameterError`."""
    fly = params.flywheel
    geometry = [fly.diameter, fly.thickness, fly.density]
    explicit = [fly.mass, fly.inertia]
    if any(v is None for v in explicit) and not all(v is None for v in explicit):
        missing = "inertia" if fly.inertia is None else "mass"
        raise ParameterError(
            f"{where}: [flywheel] {missing}: missing key (mass and inertia go together)"
        )
    if fly.mass is None and any(v is None for v in geometry):
        missing = ("diameter", "thickness", "density")[[v is None for v in geometry].index(True)]
        raise ParameterError(
            f"{where}: [flywheel] {missing}: missing key (give diameter, thickness and density, "
            "or mass and inertia)"
        )
    if params.flywheel.total_inertia <= 0:
        raise ParameterError(f"{where}: [flywheel] inertia: the rotor inertia must be positive")
    for section, keys in _POSITIVE.items():
        obj = getattr(params, section)
        for key in keys:
            value = getattr(obj, key)
            if value is not None and not (math.isfinite(value) and value > 0):
                raise ParameterError(f"{where}: [{section}] {key}: must be positive, got {value!r}")
    for section, keys in _NON_NEGATIVE.items():
        obj = getattr(params, section)
        for key in keys:
            value = getattr(obj, key)
            if value is not None and not (math.isfinite(value) and value >= 0):
                raise ParameterError(
                    f"{where}: [{section}] {key}: must not be negative, got {value!r}"
                )
    if not math.isfinite(params.sensors.pendulum_bias):
        raise ParameterError(f"{where}: [sensors] pendulum_bias: must be finite")


def load_params(path: str | Path) -> Params:
    """Read a TOML parameter file (DESIGN.md §6) and validate it."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ParameterError(f"{path}: no such parameter file") from None
    except OSError as exc:
        raise ParameterError(f"{path}: cannot read: {exc.strerror}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"{path}: not valid TOML: {exc}") from None
    return params_from_dict(data, str(path))


def params_to_toml(params: Params) -> str:
    """Write ``params`` in the parameter-file format; :func:`load_params` reads it back."""
    lines: list[str] = []
    if params.gravity != GRAVITY:
        lines += [f"gravity = {params.gravity!r}", ""]
    for section in _SECTIONS:
        lines.append(f"[{section}]")
        for key, value in dataclasses.asdict(getattr(params, section)).items():
            if value is not None:
                lines.append(f"{key} = {value!r}")
        lines.append("")
    return "\n".join(lines)


# --- presets ------------------------------------------------------------------

ALUMINIUM_DENSITY = 2698.9
"""Density of aluminium used by the design study [kg/m³]."""


def design_study() -> Params:
    """The note's sizing study (seed §2, DESIGN.md §3): a 20 mm aluminium disk of any diameter."""
    return Params(
        pendulum=Pendulum(mass=0.350, com_distance=0.35, inertia=0.005),
        flywheel=Flywheel(
            distance=0.5,
            diameter=0.113,
            thickness=0.020,
            density=ALUMINIUM_DENSITY,
            hub_inertia=1.81e-5,
        ),
        motor=Motor(torque_constant=0.0369, resistance=0.608, max_voltage=24.0, max_current=5.0),
        sensors=Sensors(pendulum_cpr=10000, wheel_cpr=48),
    )


def rig() -> Params:
    """The authors' identified hardware (DESIGN.md §4): Maxon EC 45 flat class motor."""
    return Params(
        pendulum=Pendulum(mass=0.578, com_distance=0.10, inertia=0.0038),
        flywheel=Flywheel(distance=0.22, mass=0.35, inertia=0.001248),
        # max_voltage is the supply the authors' driver ran from; the
        # identification gave no inductance, so the electrical model keeps L = 0.
        motor=Motor(torque_constant=0.0369, resistance=0.608, max_voltage=24.0, max_current=5.0),
        sensors=Sensors(pendulum_cpr=10000, wheel_cpr=48),
    )


PRESETS = {"design-study": design_study, "rig": rig}
"""Preset name → factory."""


def preset(name: str) -> Params:
    """A preset by name (``design-study`` or ``rig``)."""
    try:
        return PRESETS[name]()
    except KeyError:
        raise ParameterError(
            f"unknown preset {name!r} (expected one of {', '.join(PRESETS)})"
        ) from None


def resolve(preset_name: str | None = None, params_file: str | Path | None = None) -> Params:
    """The parameters a CLI invocation asks for: a file wins, else a preset, else design-study."""
    if params_file is not None:
        return load_params(params_file)
    return preset(preset_name or "design-study")
