"""The simulated plant: the rig's mechanics, motor current loop and encoders.

:class:`SimulatedPlant` is the simulation backend of the control loop. Per
sample, the loop calls :meth:`~SimulatedPlant.measure` (what the encoders
read), computes a current command, then :meth:`~SimulatedPlant.advance` (hold
that command for ``dt``). Each call is one compiled kernel on preallocated
arrays. The physics and the sensor model are documented in
:mod:`rwp_twin.plant.kernels` and :mod:`rwp_twin.plant.sensors`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, NamedTuple

import numpy as np
from numba import njit

from rwp_twin.model import energy, plant_constants
from rwp_twin.params import FRICTION_TERMS, Friction, FrictionLaw, Params
from rwp_twin.plant.friction import LAW_COULOMB, LAW_COULOMB_SPEED, LAW_SIZE, law_block
from rwp_twin.plant.kernels import (
    P_CP,
    P_CR,
    P_CURRENT_LAG,
    P_FRICTION_PENDULUM,
    P_FRICTION_WHEEL,
    P_MAX_CURRENT,
    P_SUBSTEP,
    PLANT_PARAM_SIZE,
    PLANT_STATE_SIZE,
    plant_advance,
    plant_kick,
    substep_limit,
)
from rwp_twin.plant.noise import new_rng_state
from rwp_twin.plant.sensors import (
    SP_BIAS,
    SP_NOISE_STD,
    SP_PENDULUM_CPR,
    SP_WHEEL_CPR,
    new_delay_ring,
    ring_fill,
    ring_oldest,
    ring_push,
    sense,
    sensor_params,
)

DEFAULT_MAX_SUBSTEP = 1e-3
"""Default longest RK4 sub-step [s]: one per 1 kHz sample; 1e-11 rad from solve_ivp over 10 s
of closed loop (the fastest closed-loop pole is far below 1/h, so RK4's h⁵ error is tiny)."""
DEFAULT_COULOMB_SPEED = FrictionLaw().coulomb_speed
"""Default velocity scale of the tanh friction law [rad/s] (1e-3)."""


def _non_negative(name: str, value: float) -> float:
    if not (math.isfinite(value) and value >= 0):
        raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
    return float(value)


def friction_laws(params: Params) -> tuple[np.ndarray, np.ndarray]:
    """(pivot, bearing) friction law blocks [N·m] (:mod:`rwp_twin.plant.friction`) of
    ``params``: each joint's viscous ``friction`` key and its ``[friction.JOINT]`` law."""
    return (
        _law_of(params.pendulum.friction, params.friction.pendulum),
        _law_of(params.flywheel.friction, params.friction.flywheel),
    )


def with_coulomb(params: Params, pendulum: float = 0.0, wheel: float = 0.0) -> Params:
    """``params`` with the Coulomb torques [N·m] of the command line's ``--coulomb-*`` in its
    friction laws (0 leaves a joint's law as it is), so that the model the estimators and
    the controller's friction compensation know has the friction the plant gets: the plant
    of the result is the plant :func:`plant_params` makes from ``params`` with the same
    ``coulomb_*`` overrides. Raises ValueError naming a bad torque."""
    laws = {}
    for joint, value, name in (("pendulum", pendulum, "coulomb_pendulum"),
                               ("flywheel", wheel, "coulomb_wheel")):
        law: FrictionLaw = getattr(params.friction, joint)
        if _non_negative(name, value) > 0.0:
            terms = set(law.terms) | {"coulomb"}
            named = "+".join(t for t in FRICTION_TERMS if t in terms)
            law = dataclasses.replace(law, law=named, coulomb=float(value))
        laws[joint] = law
    if pendulum == 0.0 and wheel == 0.0:
        return params
    return dataclasses.replace(params, friction=Friction(**laws))


def _law_of(viscous: float, law: FrictionLaw) -> np.ndarray:
    return law_block(
        viscous=viscous,
        coulomb=law.coulomb if law.has("coulomb") else 0.0,
        coulomb_speed=law.coulomb_speed,
        static=law.static if law.has("stribeck") else None,
        stribeck_speed=law.stribeck_speed,
        drag=law.drag if law.has("drag") else 0.0,
    )


def plant_params(
    params: Params,
    *,
    current_lag: float = 0.0,
    coulomb_pendulum: float = 0.0,
    coulomb_wheel: float = 0.0,
    coulomb_speed: float | None = None,
    max_current: float | None = None,
    max_substep: float = DEFAULT_MAX_SUBSTEP,
) -> np.ndarray:
    """The plant parameter vector of :mod:`rwp_twin.plant.kernels` (SI units).

    ``max_current`` defaults to ``params.motor.max_current``; the friction laws come
    from ``params`` (:func:`friction_laws`). A nonzero ``coulomb_pendulum`` or
    ``coulomb_wheel`` [N·m] (the command line's ``--coulomb-*``) replaces that joint's
    Coulomb torque; ``coulomb_speed`` [rad/s], when given, replaces both laws' ω_s
    (default: the laws' own, 1e-3 rad/s unless the file states one). Raises
    ValueError naming a bad argument.
    """
    limit = params.motor.max_current if max_current is None else max_current
    if not (math.isfinite(limit) and limit > 0):
        raise ValueError(f"max_current must be finite and > 0, got {limit!r}")
    if coulomb_speed is not None and not (math.isfinite(coulomb_speed) and coulomb_speed > 0):
        raise ValueError(f"coulomb_speed must be finite and > 0, got {coulomb_speed!r}")
    if not (math.isfinite(max_substep) and max_substep > 0):
        raise ValueError(f"max_substep must be finite and > 0, got {max_substep!r}")
    constants = plant_constants(params)
    p = np.zeros(PLANT_PARAM_SIZE)
    p[: len(constants)] = constants
    # The viscous coefficients are the law blocks' own (rwp_twin.plant.kernels).
    p[P_CP] = p[P_CR] = 0.0
    p[P_MAX_CURRENT] = limit
    p[P_CURRENT_LAG] = _non_negative("current_lag", current_lag)
    pivot, bearing = friction_laws(params)
    for start, law, coulomb, name in (
        (P_FRICTION_PENDULUM, pivot, coulomb_pendulum, "coulomb_pendulum"),
        (P_FRICTION_WHEEL, bearing, coulomb_wheel, "coulomb_wheel"),
    ):
        if _non_negative(name, coulomb) > 0.0:
            law[LAW_COULOMB] = coulomb
        if coulomb_speed is not None:
            law[LAW_COULOMB_SPEED] = coulomb_speed
        p[start : start + LAW_SIZE] = law
    p[P_SUBSTEP] = substep_limit(constants, max_substep, p)
    return p


class PlantBlock(NamedTuple):
    """The simulated plant as compiled kernels take it: every array it owns, by role."""

    params: np.ndarray
    """Physics, float64 of PLANT_PARAM_SIZE (:mod:`rwp_twin.plant.kernels` P_*)."""
    sensors: np.ndarray
    """Encoder model, float64 of SENSOR_PARAM_SIZE (:mod:`rwp_twin.plant.sensors` S_*)."""
    state: np.ndarray
    """x = (θ_r, θ, θ̇_r, θ̇, I), float64 of PLANT_STATE_SIZE."""
    rng: np.ndarray
    """Noise generator state, one uint64 (:mod:`rwp_twin.plant.noise`)."""
    ring: np.ndarray
    """Delay line of readings, shape (delay + 1, 2)."""
    head: np.ndarray
    """Newest slot of ``ring``, one int64."""
    clock: np.ndarray
    """Simulated time since the last reset [s], one float64: the time of every reading."""


@njit(cache=True)
def advance_and_sense(plant: PlantBlock, command: float, dt: float) -> float:
    """Integrate one sample of ``dt`` [s], then take the reading at its end; the mean current."""
    applied = plant_advance(plant.params, plant.state, command, dt)
    plant.clock[0] += dt
    y_theta, y_wheel = sense(plant.sensors, plant.state, plant.rng)
    ring_push(plant.ring, plant.head, y_theta, y_wheel, plant.clock[0])
    return applied


@njit(cache=True)
def restart_sensors(plant: PlantBlock) -> None:
    """At a reset: the clock at 0 and the delay line full of the reading of the state now."""
    plant.clock[0] = 0.0
    y_theta, y_wheel = sense(plant.sensors, plant.state, plant.rng)
    ring_fill(plant.ring, plant.head, y_theta, y_wheel, 0.0)


@njit(cache=True)
def read_sensors(plant: PlantBlock) -> tuple[float, float, float]:
    """What the loop gets now, the oldest reading in the delay line: (y_θ, y_θr [rad], t [s])."""
    return ring_oldest(plant.ring, plant.head)


# Python callers enter through flat signatures (see rwp_twin.control.step.tick_from_python).


@njit(cache=True)
def _advance_from_python(
    p: np.ndarray,
    s: np.ndarray,
    x: np.ndarray,
    rng: np.ndarray,
    ring: np.ndarray,
    head: np.ndarray,
    clock: np.ndarray,
    command: float,
    dt: float,
) -> float:
    return advance_and_sense(PlantBlock(p, s, x, rng, ring, head, clock), command, dt)


@njit(cache=True)
def _restart_from_python(
    p: np.ndarray,
    s: np.ndarray,
    x: np.ndarray,
    rng: np.ndarray,
    ring: np.ndarray,
    head: np.ndarray,
    clock: np.ndarray,
) -> None:
    restart_sensors(PlantBlock(p, s, x, rng, ring, head, clock))


class SimulatedPlant:
    """The nonlinear plant with current loop and encoders, stepped one sample at a time.

    ``state`` is x = (θ_r, θ, θ̇_r, θ̇, I) [rad, rad, rad/s, rad/s, A], θ_r the
    rotor angle relative to the pendulum, I the current actually flowing.
    Sensor settings default to ``params.sensors``; ``current_lag`` is the
    current loop's time constant [s] (0 = ideal); the friction laws are
    ``params``' (:func:`friction_laws`), ``coulomb_*`` replace their Coulomb torques
    [N·m] and smoothing speed [rad/s] (:func:`plant_params`); ``delay_samples``
    delays the readings by whole samples; ``rng_seed`` makes the noise reproducible.
    """

    def __init__(
        self,
        params: Params,
        *,
        rng_seed: int | None = None,
        current_lag: float = 0.0,
        coulomb_pendulum: float = 0.0,
        coulomb_wheel: float = 0.0,
        coulomb_speed: float | None = None,
        delay_samples: int = 0,
        max_current: float | None = None,
        max_substep: float = DEFAULT_MAX_SUBSTEP,
    ) -> None:
        self.params = params
        self._physics_options: dict[str, Any] = {
            "current_lag": current_lag,
            "coulomb_pendulum": coulomb_pendulum,
            "coulomb_wheel": coulomb_wheel,
            "coulomb_speed": coulomb_speed,
            "max_current": max_current,
            "max_substep": max_substep,
        }
        self.plant_params = plant_params(params, **self._physics_options)
        sensors = params.sensors
        self.sensor_params = sensor_params(
            sensors.pendulum_bias, sensors.noise_std, sensors.pendulum_cpr, sensors.wheel_cpr
        )
        self.rng_state = new_rng_state(rng_seed)
        self.ring, self.ring_head = new_delay_ring(delay_samples)
        self._block: PlantBlock | None = None
        self.state = np.zeros(PLANT_STATE_SIZE)
        self.clock = np.zeros(1)
        """Simulated time since the last reset [s], in an array the kernels advance."""
        self.applied_current = 0.0
        """Mean current over the last sample [A] (what the estimators' model parts need)."""
        start = self.rng_state.copy()
        self.reset()
        # Rewind, so that seed s gives the same noise whether or not the user
        # resets again (and the same as scenario s of a batch).
        self.rng_state[:] = start

    def set_params(self, params: Params) -> None:
        """Swap the physical parameters (a new flywheel, say) between samples.

        State, sensor settings, noise stream and delay line carry on; the
        sensor settings stay those in force, not ``params.sensors``.
        """
        self.plant_params = plant_params(params, **self._physics_options)
        self.params = params

    def block(self) -> PlantBlock:
        """This plant's arrays as the compiled kernels take them (shared, not copied)."""
        block = self._block
        # Rebuilt when an array was replaced (set_params does), not only mutated.
        if (
            block is None
            or block.params is not self.plant_params
            or block.sensors is not self.sensor_params
            or block.state is not self.state
        ):
            block = self._block = PlantBlock(
                self.plant_params,
                self.sensor_params,
                self.state,
                self.rng_state,
                self.ring,
                self.ring_head,
                self.clock,
            )
        return block

    @property
    def time(self) -> float:
        """Simulated time since the last reset [s]."""
        return float(self.clock[0])

    @property
    def delay_samples(self) -> int:
        """Measurement delay in samples."""
        return int(self.ring.shape[0]) - 1

    def reset(
        self,
        theta0: float = 0.0,
        theta_dot0: float = 0.0,
        wheel_speed0: float = 0.0,
        wheel_angle0: float = 0.0,
        current0: float = 0.0,
    ) -> None:
        """Restart at the given state (rad, rad/s, A); the delay line holds this reading."""
        values = (wheel_angle0, theta0, wheel_speed0, theta_dot0, current0)
        names = ("wheel_angle0", "theta0", "wheel_speed0", "theta_dot0", "current0")
        for name, value in zip(names, values, strict=True):
            if not math.isfinite(value):
                raise ValueError(f"{name} must be finite, got {value!r}")
        self.state[:] = values
        self.applied_current = float(current0)
        _restart_from_python(*self.block())

    def advance(self, current_command: float, dt: float) -> None:
        """Hold ``current_command`` [A] for ``dt`` [s] (clamped, through the current lag)."""
        if not dt > 0.0 or not math.isfinite(current_command):
            raise ValueError(
                f"advance needs dt > 0 and a finite command, got dt={dt!r}, "
                f"current_command={current_command!r}"
            )
        self.applied_current = float(
            _advance_from_python(*self.block(), float(current_command), float(dt))
        )

    def measure(self) -> tuple[float, float]:
        """(y_θ, y_θr) [rad]: the encoder readings, ``delay_samples`` samples old."""
        y_theta, y_wheel, _ = ring_oldest(self.ring, self.ring_head)
        return y_theta, y_wheel

    def reading(self) -> tuple[float, float, float]:
        """(y_θ, y_θr) [rad] as :meth:`measure`, and the simulated time they were taken [s]."""
        return ring_oldest(self.ring, self.ring_head)

    def kick(self, impulse: float) -> None:
        """An angular impulse [N·m·s] on the pendulum (a tap), applied now."""
        if not math.isfinite(impulse):
            raise ValueError(f"kick impulse must be finite, got {impulse!r}")
        plant_kick(self.plant_params, self.state, impulse)

    def set_sensors(
        self,
        *,
        bias: float | None = None,
        noise_std: float | None = None,
        pendulum_cpr: int | None = None,
        wheel_cpr: int | None = None,
    ) -> None:
        """Change some sensor settings (δ [rad], σ [rad], counts per revolution); None keeps."""
        old = self.sensor_params
        self.sensor_params[:] = sensor_params(
            old[SP_BIAS] if bias is None else bias,
            old[SP_NOISE_STD] if noise_std is None else noise_std,
            int(old[SP_PENDULUM_CPR]) if pendulum_cpr is None else pendulum_cpr,
            int(old[SP_WHEEL_CPR]) if wheel_cpr is None else wheel_cpr,
        )

    def energy(self) -> float:
        """Mechanical energy [J] of the current state (potential zero at the pivot height)."""
        return energy(self.params, self.state)
