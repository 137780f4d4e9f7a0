"""Physical parameters of a reaction-wheel pendulum: dataclasses, presets, TOML files.

Every quantity is SI (m, kg, s, rad, A, V, N·m). The file format is the one of
docs/design.md §6: four sections ``[pendulum]``, ``[flywheel]``, ``[motor]`` and
``[sensors]``, optionally a friction law per joint (``[friction.pendulum]``,
``[friction.flywheel]``; viscous only without them), the optional ``[accelerometers]``
(docs/accelerometers.md) and ``[uncertainty]`` (the fit's covariance). A bad file raises
:class:`ParameterError` whose message is one line naming the file, the key and the reason.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

from rwp_twin import checks
from rwp_twin.errors import UserError
from rwp_twin.shipped import preset_file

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


UNCERTAINTY_NAMES = (
    "a1",
    "b1",
    "b2",
    "pendulum_viscous",
    "pendulum_coulomb",
    "wheel_viscous",
    "wheel_coulomb",
    "pendulum_drag",
    "wheel_drag",
)
"""The lumped constants an ``[uncertainty]`` table may name (rwp_twin.identify.model's
LUMPED_NAMES; a test holds them equal, since this layer may not import identify)."""
SYMMETRY_TOLERANCE = 1e-9
"""|C_ij − C_ji| allowed, relative to √(C_ii·C_jj): a covariance written with 17 digits
(repr) reads back exactly, and an edited one off by rounding only is still accepted."""
PSD_TOLERANCE = 1e-9
"""Smallest eigenvalue allowed, relative to the largest: round-off of a rank-deficient
but valid covariance is about 1e-16 of it; anything more negative is no covariance."""


@dataclass(frozen=True)
class Uncertainty:
    """The fitted constants' covariance: the ``[uncertainty]`` table ``identify --out``
    writes (docs/design.md §6). Tuples, so that a Params stays hashable and comparable."""

    names: tuple[str, ...]
    """Lumped constants, in the order of the rows (some of :data:`UNCERTAINTY_NAMES`)."""
    values: tuple[float, ...]
    """Their fitted values (units as the fit's: 1/s², rad/(s²·A), 1/s, rad/s²)."""
    covariance: tuple[tuple[float, ...], ...]
    """Covariance of the constants, row i and column j in the units of names i and j."""

    def stderr(self) -> dict[str, float]:
        """Standard error per constant (√ of the diagonal)."""
        return {n: math.sqrt(self.covariance[i][i]) for i, n in enumerate(self.names)}


ADXL345_RANGES = (2.0, 4.0, 8.0, 16.0)
"""The ADXL345's selectable full-scale ranges [g]."""


@dataclass(frozen=True)
class Accelerometers:
    """Two accelerometers fixed on the pendulum, A farther from the pivot than B
    (docs/accelerometers.md). Each reads its x axis along the pendulum's tangent (the
    direction θ grows) and its y axis along the pendulum, away from the pivot, in g.

    The defaults are ideal boards (no offset, misalignment or noise) at the distances
    ``rwp-twin identify --sensors`` found on the authors' chirps with accelerometers
    (tests/data/rig-2018-accel/), with the ADXL345's ±2 g range and 0.0078 g step there.
    """

    distance_a: float = 0.182
    """r_A: pivot to sensor A [m]."""
    distance_b: float = 0.0878
    """r_B: pivot to sensor B [m]; μ = r_A/r_B cancels the acceleration terms."""
    angle_a: float = 0.0
    """φ_A: mounting misalignment of sensor A in the pendulum's plane [rad]."""
    angle_b: float = 0.0
    """φ_B: mounting misalignment of sensor B [rad]."""
    offset_ax: float = 0.0
    """Zero-g offset of A's x axis [g]."""
    offset_ay: float = 0.0
    """Zero-g offset of A's y axis [g]."""
    offset_bx: float = 0.0
    """Zero-g offset of B's x axis [g]."""
    offset_by: float = 0.0
    """Zero-g offset of B's y axis [g]."""
    scale_ax: float = 1.0
    """Scale factor of A's x axis (1 is exact)."""
    scale_ay: float = 1.0
    """Scale factor of A's y axis."""
    scale_bx: float = 1.0
    """Scale factor of B's x axis."""
    scale_by: float = 1.0
    """Scale factor of B's y axis."""
    range: float = 2.0
    """Full scale [g]: readings clip at ±range (the ADXL345 offers 2, 4, 8, 16 g)."""
    resolution: float = 0.0078
    """Step of a reading [g]; 0 is unquantised (the authors' logs step 0.0078 g)."""
    rate: float = 500.0
    """Output data rate [Hz]: a reading is held between samples (the chirps' 500 Hz)."""
    noise_std: float = 0.0
    """White noise on every axis [g] with the wheel at rest."""
    vibration_current: float = 0.0
    """Wheel-induced vibration per ampere of motor current [g/A] (the mount's)."""
    vibration_speed: float = 0.0
    """Wheel-induced vibration per rad/s of wheel speed [g·s/rad] (the mount's): the axis
    noise is sqrt(noise_std² + (vibration_current·I)² + (vibration_speed·θ̇_r)²)."""

    @property
    def mu(self) -> float:
        """μ = r_A/r_B of the two-sensor tilt."""
        return self.distance_a / self.distance_b


FRICTION_TERMS = ("viscous", "coulomb", "stribeck", "drag")
"""The terms a friction law may combine (rwp_twin.plant.friction), in the order its name lists
them: ``law = "viscous+coulomb+drag"``."""


@dataclass(frozen=True)
class FrictionLaw:
    """A joint's friction law beyond its viscous coefficient (docs/design.md §6 and §9).

    Torque f(ω) = C·ω + c_c·tanh(ω/ω_s) + (c_s − c_c)·exp(−(ω/ω_st)²)·tanh(ω/ω_s)
    + c_d·ω·|ω|, the joint feeling −f(ω); C is the section's ``friction`` key. A
    term the law does not name contributes nothing whatever its constant.
    """

    law: str = "viscous"
    """The terms, joined by ``+`` in :data:`FRICTION_TERMS` order."""
    coulomb: float = 0.0
    """c_c: Coulomb torque [N·m]."""
    coulomb_speed: float = 1e-3
    """ω_s: the speed over which tanh smooths the Coulomb sign [rad/s]."""
    static: float = 0.0
    """c_s: Stribeck breakaway torque at rest [N·m]."""
    stribeck_speed: float = 0.1
    """ω_st: Stribeck speed, where the excess c_s − c_c has fallen to 1/e [rad/s]."""
    drag: float = 0.0
    """c_d: drag coefficient of the ω·|ω| term [N·m·s²/rad²]."""

    @property
    def terms(self) -> tuple[str, ...]:
        """The terms the law names."""
        return tuple(self.law.split("+"))

    def has(self, term: str) -> bool:
        """Whether the law has ``term``."""
        return term in self.terms


_FRICTION_TERM_KEYS: dict[str, tuple[str, ...]] = {
    "viscous": ("viscous",),
    "coulomb": ("coulomb", "coulomb_speed"),
    "stribeck": ("static", "stribeck_speed"),
    "drag": ("drag",),
}
"""Keys of a ``[friction.JOINT]`` table each term needs (``viscous`` may instead be the joint
section's ``friction`` key)."""


@dataclass(frozen=True)
class Friction:
    """The friction laws of both joints (``[friction.pendulum]``, ``[friction.flywheel]``)."""

    pendulum: FrictionLaw = field(default_factory=FrictionLaw)
    """The pivot's law."""
    flywheel: FrictionLaw = field(default_factory=FrictionLaw)
    """The rotor bearing's law."""

    def beyond_viscous(self) -> list[str]:
        """``friction.JOINT = LAW`` for each joint whose law has more than a viscous term
        (what a proof for viscous friction alone does not cover)."""
        return [f"friction.{joint} = {law.law}"
                for joint, law in (("pendulum", self.pendulum), ("flywheel", self.flywheel))
                if law.terms != ("viscous",)]


@dataclass(frozen=True)
class Params:
    """A complete rig description and the constants derived from it."""

    pendulum: Pendulum
    flywheel: Flywheel
    motor: Motor
    sensors: Sensors = field(default_factory=Sensors)
    gravity: float = GRAVITY
    """g [m/s²]."""
    uncertainty: Uncertainty | None = None
    """The identified constants' covariance, when the file has an ``[uncertainty]`` table."""
    accelerometers: Accelerometers | None = None
    """The pendulum's accelerometers, when the file has an ``[accelerometers]`` section."""
    friction: Friction = field(default_factory=Friction)
    """Friction laws beyond the viscous ``friction`` keys (viscous only by default)."""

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
        """The resolved parameters as nested plain data, sections as in a parameter file.

        A ``friction`` table appears only for a law beyond viscous (the data of a
        viscous-only rig is what it was before friction laws existed).
        """
        data: dict[str, Any] = {
            "pendulum": dataclasses.asdict(self.pendulum),
            "flywheel": dataclasses.asdict(self.flywheel),
            "motor": dataclasses.asdict(self.motor),
            "sensors": dataclasses.asdict(self.sensors),
            "gravity": self.gravity,
            **({"accelerometers": dataclasses.asdict(self.accelerometers)}
               if self.accelerometers is not None else {}),
        }
        if self.uncertainty is not None:
            data["uncertainty"] = {
                "names": list(self.uncertainty.names),
                "values": list(self.uncertainty.values),
                "covariance": [list(row) for row in self.uncertainty.covariance],
            }
        laws = friction_tables(self.friction)
        if laws:
            data["friction"] = laws
        return data


# --- file format --------------------------------------------------------------

_SECTIONS: dict[str, type] = {
    "pendulum": Pendulum,
    "flywheel": Flywheel,
    "motor": Motor,
    "sensors": Sensors,
    "accelerometers": Accelerometers,
}
_REQUIRED_SECTIONS = ("pendulum", "flywheel", "motor")
_OPTIONAL_SECTIONS = ("accelerometers",)
"""Sections that are None in :class:`Params` when the file leaves them out."""
MAX_CPR = 1 << 24
"""Finest encoder accepted [counts/rev]: 24 bits, a step of 0.37 µrad, about 1700× finer than
the authors' 10000-count pendulum encoder; anything finer is as well modelled by 0 (ideal)."""

MAX_LENGTH = 10.0
"""Largest length a parameter file may give (distances, diameter) [m]."""
MAX_CURRENT = 1e4
"""Largest motor current a parameter file may give [A]."""

# Each key's sign rule and largest value. A zero mass, length, inertia or
# resistance is not a rig; the upper bounds are far beyond any bench-top
# pendulum but keep the derived constants (J, ml·g, b2) finite in float64.
_POSITIVE, _NON_NEGATIVE, _WHOLE, _ANY = "positive", "non-negative", "whole", "any"
_LIMITS: dict[str, dict[str, tuple[str, float, str]]] = {
    "pendulum": {
        "mass": (_POSITIVE, 1e3, "kg"),
        "com_distance": (_POSITIVE, MAX_LENGTH, "m"),
        "inertia": (_POSITIVE, 1e3, "kg·m²"),
        "friction": (_NON_NEGATIVE, 1e3, "N·m·s/rad"),
    },
    "flywheel": {
        "distance": (_POSITIVE, MAX_LENGTH, "m"),
        # A zero diameter is the bare hub: the sizing sweep starts there.
        "diameter": (_NON_NEGATIVE, MAX_LENGTH, "m"),
        "thickness": (_POSITIVE, 1.0, "m"),
        "density": (_POSITIVE, 1e5, "kg/m³"),
        "hub_inertia": (_NON_NEGATIVE, 1e3, "kg·m²"),
        "hub_mass": (_NON_NEGATIVE, 1e3, "kg"),
        "friction": (_NON_NEGATIVE, 1e3, "N·m·s/rad"),
        "mass": (_POSITIVE, 1e3, "kg"),
        "inertia": (_POSITIVE, 1e3, "kg·m²"),
    },
    "motor": {
        "torque_constant": (_POSITIVE, 100.0, "N·m/A"),
        "resistance": (_POSITIVE, 1e4, "Ω"),
        "max_voltage": (_POSITIVE, 1e4, "V"),
        "max_current": (_POSITIVE, MAX_CURRENT, "A"),
        "inductance": (_NON_NEGATIVE, 10.0, "H"),
    },
    "sensors": {
        "pendulum_cpr": (_WHOLE, MAX_CPR, ""),
        "wheel_cpr": (_WHOLE, MAX_CPR, ""),
        "pendulum_bias": (_ANY, math.pi, "rad"),
        "noise_std": (_NON_NEGATIVE, 1.0, "rad"),
    },
    "accelerometers": {
        "distance_a": (_POSITIVE, MAX_LENGTH, "m"),
        "distance_b": (_POSITIVE, MAX_LENGTH, "m"),
        "angle_a": (_ANY, math.pi, "rad"),
        "angle_b": (_ANY, math.pi, "rad"),
        **{f"offset_{axis}": (_ANY, 16.0, "g") for axis in ("ax", "ay", "bx", "by")},
        **{f"scale_{axis}": (_POSITIVE, 10.0, "") for axis in ("ax", "ay", "bx", "by")},
        "range": (_POSITIVE, 1e3, "g"),
        "resolution": (_NON_NEGATIVE, 1.0, "g"),
        "rate": (_POSITIVE, 1e5, "Hz"),
        "noise_std": (_NON_NEGATIVE, 10.0, "g"),
        "vibration_current": (_NON_NEGATIVE, 10.0, "g/A"),
        "vibration_speed": (_NON_NEGATIVE, 10.0, "g·s/rad"),
    },
    "": {"gravity": (_POSITIVE, 100.0, "m/s²")},
    "friction": {
        "viscous": (_NON_NEGATIVE, 1e3, "N·m·s/rad"),
        "coulomb": (_NON_NEGATIVE, 1e3, "N·m"),
        "coulomb_speed": (_POSITIVE, 1e3, "rad/s"),
        "static": (_NON_NEGATIVE, 1e3, "N·m"),
        "stribeck_speed": (_POSITIVE, 1e3, "rad/s"),
        "drag": (_NON_NEGATIVE, 1e3, "N·m·s²/rad²"),
    },
}
"""section → key → (rule, largest magnitude, unit); ``""`` is the top level."""


def _field_names(cls: type) -> list[str]:
    return [f.name for f in dataclasses.fields(cls)]


def _required_names(cls: type) -> list[str]:
    return [
        f.name
        for f in dataclasses.fields(cls)
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    ]


def check_value(
    where: str, section: str, key: str, value: Any, table: str | None = None
) -> float | int:
    """One parameter checked by its rule in the limits table; ParameterError names the key
    (in ``[table]``, default the section: ``friction.flywheel`` for the section friction)."""
    rule, high, unit = _LIMITS[section][key]
    shown = table or section
    label = f"{where}: [{shown}] {key}" if section else f"{where}: {key}"
    with checks.as_error(ParameterError):
        if rule == _WHOLE:
            return checks.whole_number(label, value, 0, int(high))
        if rule == _POSITIVE:
            return checks.positive(label, value, high, unit)
        if rule == _NON_NEGATIVE:
            return checks.non_negative(label, value, high, unit)
        return checks.in_range(label, value, -high, high, unit)


def params_from_dict(data: dict[str, Any], where: str = "<parameters>") -> Params:
    """Build and validate :class:`Params` from nested data shaped like a parameter file.

    ``where`` names the source (a file path) in error messages. A top-level
    ``gravity`` key [m/s²] is accepted besides the four sections.
    """
    unknown = sorted(set(data) - set(_SECTIONS) - {"gravity", "uncertainty", "friction"})
    if unknown:
        raise ParameterError(
            f"{where}: [{unknown[0]}]: unknown section (expected one of "
            f"{', '.join(_SECTIONS)}, friction, uncertainty, or the key gravity)"
        )
    for section in _REQUIRED_SECTIONS:
        if section not in data:
            raise ParameterError(f"{where}: [{section}]: missing section")
    built: dict[str, Any] = {}
    for section, cls in _SECTIONS.items():
        if section in _OPTIONAL_SECTIONS and section not in data:
            built[section] = None
            continue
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
        values = {key: check_value(where, section, key, value) for key, value in table.items()}
        built[section] = cls(**values)
    gravity = check_value(where, "", "gravity", data.get("gravity", GRAVITY))
    uncertainty = uncertainty_from_dict(data["uncertainty"], where) \
        if "uncertainty" in data else None
    friction, viscous = _friction_from_dict(data, where)
    for joint, value in viscous.items():
        built[joint] = dataclasses.replace(built[joint], friction=value)
    params = Params(gravity=float(gravity), uncertainty=uncertainty, friction=friction,
                    **built)
    validate(params, where)
    return params


_UNCERTAINTY_KEYS = ("names", "values", "covariance")


def uncertainty_from_dict(table: Any, where: str = "<parameters>") -> Uncertainty:
    """The ``[uncertainty]`` table checked: known, distinct names; as many finite values;
    a square, symmetric, positive semi-definite covariance of that size. ParameterError
    names the file, the key and what is wrong, in one line."""
    label = f"{where}: [uncertainty]"
    if not isinstance(table, dict):
        raise ParameterError(f"{label}: expected a table, got {table!r}")
    for key in table:
        if key not in _UNCERTAINTY_KEYS:
            raise ParameterError(f"{label} {key}: unknown key (expected one of "
                                 f"{', '.join(_UNCERTAINTY_KEYS)})")
    for key in _UNCERTAINTY_KEYS:
        if key not in table:
            raise ParameterError(f"{label} {key}: missing key")
    names = table["names"]
    if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
        raise ParameterError(f"{label} names: expected a non-empty list of constant names")
    for name in names:
        if name not in UNCERTAINTY_NAMES:
            raise ParameterError(f"{label} names: unknown constant {name!r} (expected some "
                                 f"of {', '.join(UNCERTAINTY_NAMES)})")
    if len(set(names)) != len(names):
        twice = next(n for n in names if names.count(n) > 1)
        raise ParameterError(f"{label} names: {twice!r} is named twice")
    n = len(names)
    values = _number_row(f"{label} values", table["values"], n)
    rows = table["covariance"]
    if not isinstance(rows, list) or len(rows) != n:
        raise ParameterError(f"{label} covariance: expected {n} rows of {n} numbers (one per "
                             "name)")
    matrix = [_number_row(f"{label} covariance row {i + 1}", row, n)
              for i, row in enumerate(rows)]
    for i in range(n):
        if matrix[i][i] < 0:
            raise ParameterError(f"{label} covariance: the variance of {names[i]} is "
                                 f"{matrix[i][i]!r}, negative")
        for j in range(i):
            scale = math.sqrt(matrix[i][i] * matrix[j][j])
            if abs(matrix[i][j] - matrix[j][i]) > SYMMETRY_TOLERANCE * scale:
                raise ParameterError(
                    f"{label} covariance: not symmetric ({names[i]}, {names[j]}: "
                    f"{matrix[i][j]!r} against {matrix[j][i]!r})")
    import numpy as np  # only for a file with the table: the reader starts faster without

    eigenvalues = np.linalg.eigvalsh(np.array(matrix))
    if eigenvalues[0] < -PSD_TOLERANCE * max(float(eigenvalues[-1]), 0.0):
        raise ParameterError(f"{label} covariance: not positive semi-definite (smallest "
                             f"eigenvalue {eigenvalues[0]:.3g}, largest {eigenvalues[-1]:.3g})")
    return Uncertainty(tuple(names), tuple(values), tuple(tuple(row) for row in matrix))


def _number_row(label: str, row: Any, n: int) -> list[float]:
    if not isinstance(row, list) or len(row) != n:
        raise ParameterError(f"{label}: expected {n} numbers (one per name), got {row!r}")
    out = []
    for value in row:
        if isinstance(value, bool) or not isinstance(value, int | float) \
                or not math.isfinite(value):
            raise ParameterError(f"{label}: expected finite numbers, got {value!r}")
        out.append(float(value))
    return out


def _friction_from_dict(
    data: dict[str, Any], where: str
) -> tuple[Friction, dict[str, float]]:
    """The ``[friction.pendulum]`` and ``[friction.flywheel]`` tables: (laws, viscous
    coefficients a table gives in place of its joint section's ``friction`` key)."""
    tables = data.get("friction", {})
    if not isinstance(tables, dict):
        raise ParameterError(f"{where}: [friction]: expected a table, got {tables!r}")
    for joint in tables:
        if joint not in ("pendulum", "flywheel"):
            raise ParameterError(
                f"{where}: [friction.{joint}]: unknown joint (expected pendulum or flywheel)"
            )
    laws: dict[str, FrictionLaw] = {}
    viscous: dict[str, float] = {}
    for joint in ("pendulum", "flywheel"):
        table = tables.get(joint)
        if table is None:
            laws[joint] = FrictionLaw()
            continue
        label = f"{where}: [friction.{joint}]"
        if not isinstance(table, dict):
            raise ParameterError(f"{label}: expected a table, got {table!r}")
        keys = ("law", *_LIMITS["friction"])
        for key in table:
            if key not in keys:
                raise ParameterError(
                    f"{label} {key}: unknown key (expected one of {', '.join(keys)})"
                )
        if "law" not in table:
            raise ParameterError(f"{label} law: missing key (terms joined by +: "
                                 f"{', '.join(FRICTION_TERMS)})")
        law = table["law"]
        terms = law.split("+") if isinstance(law, str) else []
        if not terms or any(t not in FRICTION_TERMS for t in terms) or len(set(terms)) != len(
            terms
        ):
            raise ParameterError(f"{label} law: {law!r} is not terms joined by + (each of "
                                 f"{', '.join(FRICTION_TERMS)} at most once)")
        if "stribeck" in terms and "coulomb" not in terms:
            raise ParameterError(f"{label} law: a stribeck term needs a coulomb term "
                                 "(it rises from the Coulomb level to the static one)")
        values = {key: check_value(where, "friction", key, value, f"friction.{joint}")
                  for key, value in table.items() if key != "law"}
        for term, needed in _FRICTION_TERM_KEYS.items():
            for key in needed:
                if term not in terms and key in values:
                    raise ParameterError(f"{label} {key}: the law {law!r} has no {term} term")
                if term in terms and key not in values and term != "viscous":
                    raise ParameterError(f"{label} {key}: missing key (the law has a {term} "
                                         "term)")
        section = data.get(joint, {})
        given = isinstance(section, dict) and "friction" in section
        if "viscous" in values:
            if given:
                raise ParameterError(f"{label} viscous: also given as [{joint}] friction "
                                     "(give one of the two)")
            viscous[joint] = float(values.pop("viscous"))
        elif given and "viscous" not in terms and float(section["friction"]) != 0.0:
            raise ParameterError(f"{where}: [{joint}] friction: the law {law!r} of "
                                 f"[friction.{joint}] has no viscous term")
        ordered = "+".join(t for t in FRICTION_TERMS if t in terms)
        laws[joint] = FrictionLaw(law=ordered, **{k: float(v) for k, v in values.items()})
    return Friction(**laws), viscous


def friction_tables(friction: Friction) -> dict[str, dict[str, Any]]:
    """The ``[friction.JOINT]`` tables of ``friction`` (the viscous coefficient stays in the
    joint's section); a joint whose law is viscous only has none."""
    tables: dict[str, dict[str, Any]] = {}
    for joint in ("pendulum", "flywheel"):
        law: FrictionLaw = getattr(friction, joint)
        if law.terms == ("viscous",):
            continue
        table: dict[str, Any] = {"law": law.law}
        for term in law.terms:
            for key in _FRICTION_TERM_KEYS[term]:
                if key != "viscous":
                    table[key] = getattr(law, key)
        tables[joint] = table
    return tables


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
    for section, limits in _LIMITS.items():
        if section == "friction":
            continue  # per joint, below
        obj = getattr(params, section) if section else params
        if obj is None:
            continue  # an optional section the file leaves out
        for key in limits:
            value = getattr(obj, key)
            if value is not None:
                check_value(where, section, key, value)
    for joint in ("pendulum", "flywheel"):
        law: FrictionLaw = getattr(params.friction, joint)
        for key in _LIMITS["friction"]:
            if key != "viscous":
                check_value(where, "friction", key, getattr(law, key), f"friction.{joint}")
    if not params.flywheel.total_inertia > 0:
        raise ParameterError(f"{where}: [flywheel] inertia: the rotor inertia must be positive")
    _validate_accelerometers(params.accelerometers, where)


def _validate_accelerometers(acc: Accelerometers | None, where: str) -> None:
    """The cross-key rules of ``[accelerometers]``; ParameterError naming the key."""
    if acc is None:
        return
    if acc.distance_a == acc.distance_b:
        raise ParameterError(
            f"{where}: [accelerometers] distance_b: {acc.distance_b:g} m is distance_a's too: "
            "two sensors at the same distance cannot separate gravity from the pendulum's "
            "acceleration (μ = r_A/r_B would be 1)")
    if acc.resolution >= acc.range:
        raise ParameterError(
            f"{where}: [accelerometers] resolution: {acc.resolution:g} g is not below the "
            f"range {acc.range:g} g")


def load_params(path: str | Path) -> Params:
    """Read a TOML parameter file (docs/design.md §6) and validate it."""
    path = Path(path)
    return params_from_dict(checks.read_toml(path, ParameterError, "parameter"), str(path))


def params_from_toml(text: str, where: str = "<parameters>") -> Params:
    """Parse and validate the text of a parameter file; ``where`` names it in errors."""
    return params_from_dict(checks.parse_toml(text, ParameterError, where), where)


def params_to_toml(params: Params) -> str:
    """Write ``params`` in the parameter-file format; :func:`load_params` reads it back."""
    lines: list[str] = []
    if params.gravity != GRAVITY:
        lines += [f"gravity = {params.gravity!r}", ""]
    for section in _SECTIONS:
        if getattr(params, section) is None:
            continue  # an optional section left out
        lines.append(f"[{section}]")
        for key, value in dataclasses.asdict(getattr(params, section)).items():
            if value is not None:
                lines.append(f"{key} = {value!r}")
        lines.append("")
    if params.uncertainty is not None:
        lines += _uncertainty_lines(params.uncertainty)
    for joint, table in friction_tables(params.friction).items():
        lines.append(f"[friction.{joint}]")
        lines += [f"{key} = {value!r}" for key, value in table.items()]
        lines.append("")
    return "\n".join(lines)


def _uncertainty_lines(uncertainty: Uncertainty) -> list[str]:
    """The ``[uncertainty]`` table, one covariance row a line (docs/design.md §6)."""
    lines = [
        "# Covariance of the identified lumped constants (rwp-twin identify; docs/design.md §6):",
        "# row i, column j in the units of names i and j; simulate --monte-carlo and region",
        "# --uncertainty draw plants from it.",
        "[uncertainty]",
        "names = [" + ", ".join(f'"{n}"' for n in uncertainty.names) + "]",
        "values = [" + ", ".join(repr(v) for v in uncertainty.values) + "]",
        "covariance = [",
    ]
    lines += ["    [" + ", ".join(repr(v) for v in row) + "]," for row in uncertainty.covariance]
    return [*lines, "]", ""]


# --- presets ------------------------------------------------------------------

ALUMINIUM_DENSITY = 2698.9
"""Density of aluminium used by the design study [kg/m³]."""


def design_study() -> Params:
    """The note's sizing study (seed §2, docs/design.md §3): a 20 mm aluminium disk."""
    return preset("design-study")


RIG_ROTOR_MASS = 0.35
"""m_r identified on the authors' rig [kg] (docs/design.md §4)."""
RIG_ROTOR_INERTIA = 0.001248
"""J_r identified on the authors' rig [kg·m²] (docs/design.md §4)."""


def equivalent_disk(mass: float, inertia: float, density: float) -> tuple[float, float]:
    """(diameter, thickness) [m] of the solid disk of ``density`` [kg/m³] whose mass and
    inertia are ``mass`` [kg] and ``inertia`` [kg·m²]: J = m·r²/2 fixes r, m = ρ·t·π·r² t."""
    radius_squared = 2.0 * inertia / mass
    return 2.0 * math.sqrt(radius_squared), mass / (density * math.pi * radius_squared)


def rig() -> Params:
    """The authors' identified hardware (docs/design.md §4): Maxon EC 45 flat class motor.

    The identified m_r and J_r drive the dynamics; the shipped file also describes the wheel
    as the aluminium disk with that mass and inertia (:func:`equivalent_disk`: D ≈ 0.169 m,
    t ≈ 5.8 mm, no hub), so that a flywheel edit starting from it (the dashboard's diameter
    slider) changes the wheel continuously instead of jumping to an unrelated disk.
    """
    return preset("rig")


PRESETS = {"design-study": design_study, "rig": rig}
"""Preset name → factory; each reads the shipped ``params/<name>.toml`` (rwp_twin.shipped)."""


def preset(name: str) -> Params:
    """A preset by name (``design-study`` or ``rig``), read from the package's data."""
    if name not in PRESETS:
        raise ParameterError(
            f"unknown preset {name!r} (expected one of {', '.join(PRESETS)})"
        )
    return _shipped_preset(name)


@cache
def _shipped_preset(name: str) -> Params:
    # Params is frozen, so every caller may share the one parsed copy.
    resource = preset_file(name)
    if resource is None:
        raise ParameterError(f"preset {name!r}: its file params/{name}.toml is not installed")
    return params_from_toml(resource.read_text(encoding="utf-8"), f"preset {name}")


def resolve(preset_name: str | None = None, params_file: str | Path | None = None) -> Params:
    """The parameters a CLI invocation asks for: a file wins, else a preset, else design-study."""
    if params_file is not None:
        return load_params(params_file)
    return preset(preset_name or "design-study")
