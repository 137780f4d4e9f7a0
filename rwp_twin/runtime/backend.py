"""The hardware edge of the loop: the :class:`Backend` protocol and the simulated plant behind it.

A backend is what the loop reads measurements from and what the supervisor
(and nothing else) sends current commands to. Per tick the loop calls
:meth:`Backend.poll` with the tick's time, then :meth:`Backend.latest`; the
supervisor then calls :meth:`Backend.apply_current` exactly once.

Two optional hooks: ``warm_up(dt)``, called once before the first real-time
tick so that first-call costs (loading compiled code) stay out of the
schedule; ``safety_overrides() -> dict``, limits of the hardware (a rig file's
current or speed limit) that tighten the supervisor's, never loosen them.

Times are seconds on the loop's clock: ``time.monotonic()`` in real time, the
virtual tick time in headless runs. A backend whose device stamps frames on
another clock (python-can stamps with the epoch) converts to the loop clock
when it stores a measurement, so that staleness is judged by when the reading
was taken, not by when the loop got round to it.
"""

from __future__ import annotations

import importlib
import math
from typing import Any, NamedTuple, Protocol, runtime_checkable

import numpy as np

from rwp_twin.control.pendulum_sensor import (
    angle_from_python,
    encoder_block,
    observer_restart_from_python,
    sample_from_python,
    sensor_block,
)
from rwp_twin.errors import UserError
from rwp_twin.params import Params
from rwp_twin.plant.accelerometers import H_TIME, READINGS
from rwp_twin.plant.sensors import SP_BIAS
from rwp_twin.plant.simulated import SimulatedPlant


class Measurement(NamedTuple):
    """One reading of the rig, stamped with when it was taken."""

    timestamp: float
    """When the reading was taken, on the loop clock [s]. The estimators integrate the time
    between consecutive timestamps; an equal one is the same reading again (held)."""
    theta: float
    """Pendulum encoder angle y_θ [rad] (bias, noise and quantisation included)."""
    wheel_angle: float
    """Motor encoder angle y_θr, relative to the pendulum [rad]."""
    current: float = math.nan
    """Current that flowed over the last sample as the backend knows it [A]; NaN: unknown."""
    wheel_speed: float = math.nan
    """Wheel speed θ̇_r if the driver measures it [rad/s]; NaN: not measured."""
    true_state: np.ndarray | None = None
    """Simulated plant only: x = (θ_r, θ, θ̇_r, θ̇, I) at ``timestamp``."""
    accelerometers: np.ndarray | None = None
    """The pendulum's two accelerometers, (A x, A y, B x, B y) [g], the reading last taken
    (held between their samples); None: the backend has none (docs/accelerometers.md)."""
    accelerometers_at: float = math.nan
    """When ``accelerometers`` was taken, on the loop clock [s] (the loop judges its age
    as it judges the encoders': a reading older than the stale limit trips)."""


class Backend(Protocol):
    """What the loop needs from a plant, simulated or real."""

    name: str
    """Short identifier (``sim``, ``can``) for summaries and recordings."""

    def poll(self, now: float) -> None:
        """Bring the backend up to loop time ``now`` [s]: drain received frames (a bus),
        or integrate the plant to ``now`` (simulation). Called once at the start of every tick;
        must not block."""

    def latest(self) -> Measurement | None:
        """The newest measurement, or None before the first one arrived."""

    def apply_current(self, current: float) -> None:
        """Command ``current`` [A] until the next call (called once per tick, 0 when disarmed)."""

    def arm(self) -> None:
        """Enable the drive so that commanded current flows."""

    def disarm(self) -> None:
        """Command zero current and disable the drive."""

    def close(self) -> None:
        """Leave the hardware safe (zero current, drive disabled) and release it."""

    def describe(self) -> dict[str, Any]:
        """Plain-data description for recordings and summaries."""


@runtime_checkable
class SimulationControls(Protocol):
    """Extra controls a simulated backend offers (a rig cannot be reset by software)."""

    def reset(self, theta0: float = 0.0) -> None:
        """Restart the plant at rest, tilted by ``theta0`` [rad]."""

    def kick(self, impulse: float) -> None:
        """Angular impulse [N·m·s] on the pendulum."""

    def set_sensors(
        self, *, bias: float, noise_std: float, pendulum_cpr: int, wheel_cpr: int
    ) -> None:
        """Encoder bias δ [rad], noise standard deviation [rad], resolutions [counts/rev]."""

    def set_params(self, params: Params) -> None:
        """Replace the rig's parameters (e.g. a new flywheel), keeping the state."""

    def sensor_bias(self) -> float:
        """The encoder bias δ in force [rad]."""


class SimBackend:
    """A :class:`~rwp_twin.plant.simulated.SimulatedPlant` behind the :class:`Backend` interface.

    Each :meth:`poll` holds the last commanded current over the time since the
    previous poll, then takes a reading stamped ``now``. In real time that time
    is what the wall clock says elapsed (a late tick lets the plant run
    longer, as a real rig would); with ``fixed_step`` [s] (headless runs) every
    poll advances exactly ``fixed_step``. ``plant_options`` go to
    :class:`~rwp_twin.plant.simulated.SimulatedPlant` (rng_seed, current_lag, delay, …).
    ``accelerometers``: the plant also carries the two boards of ``params``'
    ``[accelerometers]`` (or the default boards), read after each step at their rate, and
    every measurement reports them (the loop's ``pendulum_sensor`` tunable then may use
    them); their readings are not delayed.
    """

    name = "sim"

    def __init__(
        self,
        params: Params,
        *,
        theta0: float = 0.0,
        fixed_step: float | None = None,
        accelerometers: bool = False,
        **plant_options: Any,
    ) -> None:
        self._options = plant_options
        self.plant = SimulatedPlant(params, **plant_options)
        self.accelerometers = bool(accelerometers)
        """Whether the measurements carry accelerometer readings."""
        self._boards = sensor_block(params, "accelerometers") if accelerometers \
            else encoder_block()
        self.plant.reset(theta0=theta0)
        self._sample_boards(restart=True)
        self._fixed_step = fixed_step
        self._time: float | None = None
        self._command = 0.0
        self._armed = False
        self._latest: Measurement | None = None

    def poll(self, now: float) -> None:
        """Integrate the plant up to ``now`` [s] under the held command; take a reading."""
        plant = self.plant
        if self._time is not None:
            step = self._fixed_step if self._fixed_step is not None else now - self._time
            if step > 0.0:
                plant.advance(self._command, step)
                self._sample_boards()
        self._time = now
        y_theta, y_wheel, taken = plant.reading()
        boards = self._boards.hold if self.accelerometers else None
        # A delayed reading is stamped with when it was taken, not when it was read.
        self._latest = Measurement(
            now - (plant.time - taken),
            y_theta,
            y_wheel,
            plant.applied_current,
            math.nan,
            plant.state.copy(),
            None if boards is None else boards[:READINGS].copy(),
            math.nan if boards is None else now - (plant.time - boards[H_TIME]),
        )

    def _sample_boards(self, restart: bool = False) -> None:
        """The boards' reading of the plant now, when due (``restart``: whatever the last)."""
        if not self.accelerometers:
            return
        if restart:
            self._boards.hold[H_TIME] = -math.inf
        sample_from_python(*self._boards, *self.plant.block())

    def latest(self) -> Measurement | None:
        """The reading taken at the last :meth:`poll`."""
        return self._latest

    def apply_current(self, current: float) -> None:
        """Hold ``current`` [A] from now on (zero while disarmed)."""
        self._command = current if self._armed else 0.0

    def arm(self) -> None:
        """Let commanded current flow."""
        self._armed = True

    def disarm(self) -> None:
        """Zero current from now on."""
        self._armed = False
        self._command = 0.0

    def close(self) -> None:
        """Zero current; nothing to release."""
        self.disarm()

    def warm_up(self, dt: float) -> None:
        """Run the plant's compiled code once on a spare plant (its first call loads it: ms),
        the kick and the reset included: a client's first kick or reset must not stall a tick."""
        spare = SimulatedPlant(self.plant.params, **self._options)
        spare.advance(0.0, dt)
        spare.measure()
        spare.kick(0.0)
        spare.reset(theta0=0.0)
        if self.accelerometers:
            # The loop's observer too: a client may switch the pendulum to the boards live.
            boards = sensor_block(spare.params, "accelerometers")
            sample_from_python(*boards, *spare.block())
            observer_restart_from_python(*boards, 0.0)
            angle_from_python(*boards, 0.0, 0.0, dt)

    def describe(self) -> dict[str, Any]:
        """The plant options and the sensor settings in force."""
        return {
            "backend": self.name,
            "fixed_step": self._fixed_step,
            "plant_options": dict(self._options),
            "sensor_bias": self.sensor_bias(),
            "accelerometers": self.accelerometers,
        }

    # --- SimulationControls -------------------------------------------------------

    def reset(self, theta0: float = 0.0) -> None:
        """Restart at rest with θ = ``theta0`` [rad]; the next reading is the new state."""
        self.plant.reset(theta0=theta0)
        self._sample_boards(restart=True)
        self._latest = None
        self._time = None

    def kick(self, impulse: float) -> None:
        """Angular impulse [N·m·s] on the pendulum, applied now."""
        self.plant.kick(impulse)

    def set_sensors(
        self, *, bias: float, noise_std: float, pendulum_cpr: int, wheel_cpr: int
    ) -> None:
        """Encoder bias δ [rad], Gaussian noise σ [rad] and resolutions [counts/rev, 0 = ideal]
        from the next reading on."""
        self.plant.set_sensors(
            bias=bias, noise_std=noise_std, pendulum_cpr=pendulum_cpr, wheel_cpr=wheel_cpr
        )

    def set_params(self, params: Params) -> None:
        """New physical parameters, continuing from the current state and sensor settings."""
        self.plant.set_params(params)

    def sensor_bias(self) -> float:
        """Encoder bias δ in force [rad]."""
        return float(self.plant.sensor_params[SP_BIAS])


BACKENDS: dict[str, str] = {
    "sim": "rwp_twin.runtime.backend:SimBackend",
    "can": "rwp_twin.can.backend:can_backend",
}
"""Backend name → ``module:factory``; a factory takes (params, *, fixed_step, **options).

Imported lazily, so that a backend's dependencies (a CAN stack) load only when used.
"""


def make_backend(
    name: str, params: Params, *, fixed_step: float | None = None, **options: Any
) -> Backend:
    """The backend called ``name``; ``fixed_step`` [s] asks for headless stepping.

    Raises UserError for an unknown backend or option.
    """
    try:
        target = BACKENDS[name]
    except KeyError:
        raise UserError(
            f"unknown backend {name!r} (expected one of {', '.join(BACKENDS)})"
        ) from None
    module, _, factory = target.partition(":")
    make = getattr(importlib.import_module(module), factory)
    try:
        return make(params, fixed_step=fixed_step, **options)
    except (TypeError, ValueError) as exc:
        raise UserError(f"backend {name}: {exc}") from None
