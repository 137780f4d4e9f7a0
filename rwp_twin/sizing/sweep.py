"""One parameter set with its flywheel disk swept over many diameters, as flat arrays.

The disk formulas are those of :class:`rwp_twin.params.Flywheel` (a solid disk
of the file's thickness and density on a hub) evaluated for a whole array of
diameters at once, so that both sizing methods can work on every diameter in
one vectorised or compiled pass. ``tests/test_sizing.py`` checks them against
``Params.with_diameter`` diameter by diameter.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rwp_twin.errors import UserError
from rwp_twin.model import PlantConstants
from rwp_twin.params import Params


@dataclass(frozen=True)
class FlywheelSweep:
    """The plant constants at each swept diameter (SI units; arrays have shape (n,))."""

    diameters: np.ndarray
    """D: disk diameters [m]."""
    J: np.ndarray
    """J = J_p + m_p l_p² + m_r l_r² at each diameter [kg·m²]."""
    rotor_inertia: np.ndarray
    """J_r at each diameter [kg·m²]."""
    mlg: np.ndarray
    """ml·g at each diameter [N·m]."""
    pivot_friction: float
    """C_p [N·m·s/rad]."""
    rotor_friction: float
    """C_r [N·m·s/rad]."""
    torque_constant: float
    """k [N·m/A]."""
    resistance: float
    """R [Ω]."""
    max_voltage: float
    """U_max [V]; the study applies U = −U_max."""

    def __len__(self) -> int:
        return int(self.diameters.shape[0])

    @property
    def stall_torque(self) -> float:
        """(k/R)·U_max: the torque the pendulum feels while the wheel is at rest [N·m]."""
        return self.torque_constant / self.resistance * self.max_voltage

    def plant_constants(self, index: int) -> PlantConstants:
        """The model's constants at diameter number ``index`` (inductance neglected)."""
        return PlantConstants(
            J=float(self.J[index]),
            Jr=float(self.rotor_inertia[index]),
            mlg=float(self.mlg[index]),
            Cp=self.pivot_friction,
            Cr=self.rotor_friction,
            k=self.torque_constant,
            R=self.resistance,
            L=0.0,
        )


def flywheel_sweep(
    params: Params, diameters: np.ndarray, source: str = "<parameters>"
) -> FlywheelSweep:
    """``params`` with its disk at each of ``diameters`` [m], like ``params.with_diameter``.

    Explicit rotor mass and inertia in ``params`` are dropped (they describe one
    wheel, not a family); the hub's mass and inertia are kept. ``source`` names
    the parameter file or preset in error messages. Raises :class:`UserError`
    if the disk geometry is missing or a diameter leaves no rotor inertia.
    """
    d = np.asarray(diameters, dtype=float)
    if d.ndim != 1 or d.size == 0:
        raise UserError("diameters: need a non-empty list of diameters")
    if not (np.all(np.isfinite(d)) and np.all(d >= 0)):
        raise UserError("diameters: must be finite and not negative")
    fly, pend = params.flywheel, params.pendulum
    missing = [key for key in ("thickness", "density") if getattr(fly, key) is None]
    if missing:
        raise UserError(
            f"{source}: [flywheel] {', '.join(missing)}: missing; sweeping the diameter needs "
            "the disk geometry (thickness and density), explicit mass and inertia describe "
            "one wheel only"
        )
    if fly.hub_inertia <= 0 and d.min() == 0:
        raise UserError(
            f"{source}: [flywheel] hub_inertia: is 0, so diameter 0 has no rotor inertia; "
            "start the sweep above 0 or give the hub's inertia"
        )
    assert fly.density is not None and fly.thickness is not None  # checked just above
    radius = d / 2.0
    disk_mass = fly.density * fly.thickness * np.pi * radius**2
    rotor_mass = disk_mass + fly.hub_mass
    return FlywheelSweep(
        diameters=d,
        J=pend.inertia + pend.mass * pend.com_distance**2 + rotor_mass * fly.distance**2,
        rotor_inertia=fly.hub_inertia + 0.5 * disk_mass * radius**2,
        mlg=(pend.mass * pend.com_distance + rotor_mass * fly.distance) * params.gravity,
        pivot_friction=pend.friction,
        rotor_friction=fly.friction,
        torque_constant=params.motor.torque_constant,
        resistance=params.motor.resistance,
        max_voltage=params.motor.max_voltage,
    )
