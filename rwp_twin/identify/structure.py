"""The model structures ``identify --model`` can fit: which friction terms, whether a lag is fitted.

A structure names the terms of each joint's friction law (:mod:`rwp_twin.plant.friction`)
that it fits; the constants of the terms it lacks are held at 0 (``absent``), the others
are free unless ``--fix`` holds them or the logs cannot determine them. With ``lag``,
the model is driven by the measured current through a first-order lag τ (τ·İ = I_meas − I)
fitted with the constants: the torque the wheel feels may trail the current the drive
reports.

``--model auto`` (the default) fits every one of :data:`CANDIDATES` and chooses by
cross-validated prediction (:mod:`rwp_twin.identify.choose`).
"""

from __future__ import annotations

from dataclasses import dataclass

from rwp_twin.errors import UserError

FRICTION_CONSTANTS = ("pendulum_coulomb", "wheel_coulomb", "pendulum_drag", "wheel_drag")
"""The lumped constants a structure may leave out (viscous friction is in every one)."""


@dataclass(frozen=True)
class Structure:
    """A candidate model structure."""

    name: str
    """As ``--model`` takes it."""
    absent: tuple[str, ...]
    """Lumped constants held at 0: terms this structure does not have."""
    lag: bool = False
    """Whether a torque lag behind the measured current [s] is fitted."""
    description: str = ""
    """One line for the table's legend."""
    warm_from: str | None = None
    """A simpler candidate whose fit starts this one's (``--model auto``): the same
    constants plus one term converge in fewer steps from there."""


CANDIDATES = (
    Structure("viscous", FRICTION_CONSTANTS, description="viscous friction at both joints"),
    Structure("viscous+coulomb", ("pendulum_drag", "wheel_drag"),
              description="viscous + Coulomb at both joints (the model before issue 17)"),
    Structure("viscous+drag", ("pendulum_coulomb", "wheel_coulomb", "pendulum_drag"),
              description="viscous at both joints, ω·|ω| drag at the bearing"),
    Structure("viscous+coulomb+drag", ("pendulum_drag",),
              description="viscous + Coulomb at both joints, ω·|ω| drag at the bearing",
              warm_from="viscous+coulomb"),
    Structure("viscous+coulomb+drag+lag", ("pendulum_drag",), lag=True,
              description="as viscous+coulomb+drag, and a torque lag behind the measured "
                          "current", warm_from="viscous+coulomb+drag"),
)
"""What ``--model auto`` compares, simplest first. Drag is fitted at the bearing only: the
pendulum's speeds (≤ 15 rad/s on the chirps) against the wheel's 100–250 rad/s leave a
pivot ω·|ω| indistinguishable from its viscous term on these logs."""

DEFAULT_STRUCTURE = CANDIDATES[1]
"""What :func:`rwp_twin.identify.fit.fit` fits unless told: viscous + Coulomb (callers that
name no structure, the dashboard's Identify folder among them, get the model they had)."""

AUTO = "auto"
"""``--model auto``: choose among :data:`CANDIDATES` by cross-validation."""

LAG_BOUNDS = (1e-5, 0.1)
"""Range of a fitted torque lag [s]."""


def by_name(name: str) -> Structure:
    """The candidate called ``name``; UserError naming ``--model`` otherwise."""
    for structure in CANDIDATES:
        if structure.name == name:
            return structure
    raise UserError(f"--model {name!r}: expected auto or one of "
                    f"{', '.join(s.name for s in CANDIDATES)}")


def free_count(structure: Structure, fixed: dict[str, float], names: tuple[str, ...]) -> int:
    """How many constants ``structure`` fits with ``fixed`` held (its parsimony rank)."""
    held = set(structure.absent) | set(fixed)
    return sum(1 for n in names if n not in held) + (1 if structure.lag else 0)
