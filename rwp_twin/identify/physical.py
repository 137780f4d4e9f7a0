"""From lumped constants to a parameter set of docs/design.md §6 and back.

With the torque constant k known (the datasheet's, or ``--fix k=...``), the
lumped constants give the three quantities the dynamics depend on:

    J = −k/b1,   J_r = k/(b1 + b2),   ml = a1·J/g.

Many physical sets share them. The one written keeps the base parameters'
rotor mass m_r, rotor distance l_r and pendulum mass m_p (weighed, not
fitted), sets the rotor inertia to J_r, and solves the pendulum's centre of
mass and inertia from ml and J:

    l_p = (ml − m_r·l_r)/m_p,   J_p = J − m_p·l_p² − m_r·l_r².

Viscous friction becomes the file's torques per speed, C_p = c_p·J and
C_r = c_w·k/b2; the Coulomb torques τ_p = F_p·J and τ_r = F_w·k/b2 [N·m] (with the
fit's smoothing speeds) and the drag coefficients D_p = d_p·J and D_r = d_w·k/b2
[N·m·s²/rad²] go to each joint's ``[friction.JOINT]`` law (docs/design.md §6),
which names only the terms with a nonzero constant.
"""

from __future__ import annotations

import dataclasses

from rwp_twin.errors import UserError
from rwp_twin.identify.model import PENDULUM_COULOMB_SPEED, WHEEL_COULOMB_SPEED, Lumped
from rwp_twin.params import Params, params_from_dict


def lumped_of(params: Params) -> Lumped:
    """The lumped constants of a parameter set (its friction laws' viscous, Coulomb and drag
    terms; a Stribeck term has no lumped constant and is left out)."""
    k, j = params.motor.torque_constant, params.J
    wheel = params.b2 / k
    pivot, bearing = params.friction.pendulum, params.friction.flywheel
    return Lumped(
        a1=params.a1,
        b1=params.b1,
        b2=params.b2,
        pendulum_viscous=params.pendulum.friction / j,
        pendulum_coulomb=pivot.coulomb / j if pivot.has("coulomb") else 0.0,
        wheel_viscous=params.flywheel.friction * wheel,
        wheel_coulomb=bearing.coulomb * wheel if bearing.has("coulomb") else 0.0,
        pendulum_drag=pivot.drag / j if pivot.has("drag") else 0.0,
        wheel_drag=bearing.drag * wheel if bearing.has("drag") else 0.0,
    )


def friction_law(viscous: float, coulomb: float, coulomb_speed: float,
                 drag: float) -> dict[str, float | str]:
    """A ``[friction.JOINT]`` table (SI torques) naming the terms with a nonzero constant."""
    terms = ["viscous"] if viscous > 0 or (coulomb <= 0 and drag <= 0) else []
    table: dict[str, float | str] = {}
    if coulomb > 0:
        terms.append("coulomb")
        table.update(coulomb=coulomb, coulomb_speed=coulomb_speed)
    if drag > 0:
        terms.append("drag")
        table["drag"] = drag
    return {"law": "+".join(terms), **table}





def coulomb_torques(lumped: Lumped, torque_constant: float) -> tuple[float, float]:
    """(pivot, bearing) Coulomb friction torques [N·m] for the simulated plant."""
    j = -torque_constant / lumped.b1
    return lumped.pendulum_coulomb * j, lumped.wheel_coulomb * torque_constant / lumped.b2


def params_of(lumped: Lumped, base: Params, torque_constant: float | None = None) -> Params:
    """The parameter set written for ``lumped`` (see the module docstring); UserError if none.

    ``torque_constant`` [N·m/A] defaults to the base's motor.
    """
    k = base.motor.torque_constant if torque_constant is None else torque_constant
    if not (lumped.b1 < 0 and lumped.b1 + lumped.b2 > 0):
        raise UserError(f"the fitted b1 = {lumped.b1:.6g}, b2 = {lumped.b2:.6g} describe no "
                        "rig (need b1 < 0 < b1 + b2)")
    j = -k / lumped.b1
    jr = k / (lumped.b1 + lumped.b2)
    ml = lumped.a1 * j / base.gravity
    fly = base.flywheel
    mr, lr = fly.total_mass, fly.distance
    pendulum_moment = ml - mr * lr  # m_p·l_p
    pendulum_inertia = j - mr * lr**2  # J_p + m_p·l_p²
    if pendulum_moment <= 0 or pendulum_inertia <= 0:
        raise UserError(
            f"the fitted constants (J = {j:.6g} kg·m², ml = {ml:.6g} kg·m) leave nothing for "
            f"the pendulum besides the base rotor (m_r = {mr:.6g} kg at l_r = {lr:.6g} m); "
            "give a --params file with the rig's rotor mass and distance"
        )
    mp, lp = base.pendulum.mass, pendulum_moment / base.pendulum.mass
    if pendulum_inertia - pendulum_moment * lp <= 0:
        # The weighed mass cannot carry that moment with a positive own inertia: keep
        # the base's centre-of-mass distance instead, else put it where J_p = half.
        lp = base.pendulum.com_distance
        if pendulum_inertia - pendulum_moment * lp <= 0:
            lp = 0.5 * pendulum_inertia / pendulum_moment
        mp = pendulum_moment / lp
    jp = pendulum_inertia - mp * lp**2
    data = base.to_dict()
    data["pendulum"].update(mass=mp, com_distance=lp, inertia=jp,
                            friction=lumped.pendulum_viscous * j)
    # Explicit mass and inertia override the disk for the dynamics; the geometry still draws it.
    data["flywheel"].update(mass=mr, inertia=jr, friction=lumped.wheel_viscous * k / lumped.b2)
    data["motor"] = dict(dataclasses.asdict(base.motor), torque_constant=k)
    to_wheel_torque = k / lumped.b2
    laws = {
        "pendulum": friction_law(lumped.pendulum_viscous, lumped.pendulum_coulomb * j,
                                 PENDULUM_COULOMB_SPEED, lumped.pendulum_drag * j),
        "flywheel": friction_law(lumped.wheel_viscous, lumped.wheel_coulomb * to_wheel_torque,
                                 WHEEL_COULOMB_SPEED, lumped.wheel_drag * to_wheel_torque),
    }
    data.pop("friction", None)
    data["friction"] = {joint: law for joint, law in laws.items() if law["law"] != "viscous"}
    for joint, law in laws.items():
        if "viscous" not in str(law["law"]).split("+"):
            data[joint]["friction"] = 0.0
    data = {s: {key: v for key, v in table.items() if v is not None}
            if isinstance(table, dict) else table for s, table in data.items()}
    return params_from_dict(data, "<identified parameters>")
