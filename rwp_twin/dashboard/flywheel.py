"""Flywheel edits in the dashboard: disk parameters, materials and the sizing curve.

The Flywheel panel describes the wheel as a solid disk (diameter, thickness,
material) on the parameter set's hub, exactly as :meth:`Params.with_flywheel`
does; the Sizing panel shows the largest recoverable tilt versus diameter for
that disk family by both methods of :mod:`rwp_twin.sizing`, and the current
wheel's own value. A wheel given by explicit mass and inertia (the ``rig``
preset) is one point, not a family: it is evaluated as such and drawn at the
diameter of a solid disk with the same m_r and J_r.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rwp_twin.params import ALUMINIUM_DENSITY, Params
from rwp_twin.sizing import FlywheelSweep, flywheel_sweep, linear_max_tilt, nonlinear_max_tilt

MATERIALS: dict[str, float] = {
    "aluminium": ALUMINIUM_DENSITY,
    "steel": 7850.0,
    "brass": 8500.0,
    "PLA (printed)": 1240.0,
}
"""Disk material → density [kg/m³] (aluminium is the design study's value)."""
DEFAULT_THICKNESS = 0.020
"""Disk thickness offered when the parameters give none [m] (the design study's)."""
SIZING_DIAMETERS = np.linspace(0.02, 0.30, 57)
"""Diameters of the sizing curve [m]: 5 mm apart, around the study's 0.11 m optimum."""
DIAMETER_RANGE = (0.02, 0.40)
"""Diameters the Flywheel panel accepts [m]."""
THICKNESS_RANGE = (0.002, 0.060)
"""Thicknesses the Flywheel panel accepts [m]."""


def material_of(density: float | None) -> str:
    """The material name whose density is ``density`` (nearest), aluminium without one."""
    if density is None:
        return "aluminium"
    return min(MATERIALS, key=lambda name: abs(MATERIALS[name] - density))


def disk_params(params: Params, diameter: float, thickness: float, density: float) -> Params:
    """``params`` with a solid disk of these dimensions [m] and density [kg/m³] on its hub."""
    return params.with_flywheel(
        diameter=diameter, thickness=thickness, density=density, mass=None, inertia=None
    )


@dataclass(frozen=True)
class SizingCurve:
    """Largest recoverable tilt θ0 versus diameter and the current wheel's point."""

    diameters: np.ndarray
    """Swept diameters [m], ascending, including the current wheel's."""
    linear: np.ndarray
    """θ0 by the semi-analytic method [rad] (NaN where it has no answer)."""
    nonlinear: np.ndarray
    """θ0 by simulation and bisection [rad]."""
    current_index: int
    """Index of the current wheel in the arrays."""
    current_linear: float
    """The current wheel's θ0, semi-analytic [rad]."""
    current_nonlinear: float
    """The current wheel's θ0, nonlinear [rad]."""

    @property
    def current_diameter(self) -> float:
        """The current wheel's (drawn) diameter [m]."""
        return float(self.diameters[self.current_index])


def _single_wheel(params: Params) -> FlywheelSweep:
    """A one-entry sweep of ``params``' own wheel, explicit mass and inertia included."""
    p = params
    return FlywheelSweep(
        diameters=np.array([p.flywheel.display_diameter]),
        J=np.array([p.J]),
        rotor_inertia=np.array([p.rotor_inertia]),
        mlg=np.array([p.ml * p.gravity]),
        pivot_friction=p.pendulum.friction,
        rotor_friction=p.flywheel.friction,
        torque_constant=p.motor.torque_constant,
        resistance=p.motor.resistance,
        max_voltage=p.motor.max_voltage,
    )


def sizing_curve(params: Params, thickness: float, density: float) -> SizingCurve:
    """The sizing curve of disks of ``thickness`` [m] and ``density`` on ``params``' hub.

    The current wheel (``params`` as is) is inserted at its own diameter and
    evaluated by itself, so its θ0 is exact, not interpolated.
    """
    family = params.with_flywheel(thickness=thickness, density=density, diameter=0.1,
                                  mass=None, inertia=None)
    sweep = flywheel_sweep(family, SIZING_DIAMETERS)
    own = _single_wheel(params)
    lin = linear_max_tilt(sweep).theta
    nonlin = nonlinear_max_tilt(sweep).theta
    own_lin = float(linear_max_tilt(own).theta[0])
    own_nonlin = float(nonlinear_max_tilt(own).theta[0])
    at = int(np.searchsorted(SIZING_DIAMETERS, own.diameters[0]))
    return SizingCurve(
        diameters=np.insert(SIZING_DIAMETERS, at, own.diameters[0]),
        linear=np.insert(lin, at, own_lin),
        nonlinear=np.insert(nonlin, at, own_nonlin),
        current_index=at,
        current_linear=own_lin,
        current_nonlinear=own_nonlin,
    )
