"""The simulated plant: eq. (1) integrated between samples, encoders, noise.

The compiled physics (:mod:`~rwp_twin.plant.kernels`), the encoder model
(:mod:`~rwp_twin.plant.sensors`), the per-plant noise source
(:mod:`~rwp_twin.plant.noise`) and :class:`SimulatedPlant`, the simulation
backend (:mod:`~rwp_twin.plant.simulated`). Overview: docs/simulation.md. The
accelerometers on the pendulum (:mod:`~rwp_twin.plant.accelerometers`):
docs/accelerometers.md.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from rwp_twin.plant.kernels import clamp_command as clamp_command
    from rwp_twin.plant.kernels import constants_of as constants_of
    from rwp_twin.plant.kernels import current_at as current_at
    from rwp_twin.plant.kernels import mean_current as mean_current
    from rwp_twin.plant.kernels import mechanics_derivative as mechanics_derivative
    from rwp_twin.plant.kernels import plant_advance as plant_advance
    from rwp_twin.plant.kernels import plant_kick as plant_kick
    from rwp_twin.plant.kernels import substep_limit as substep_limit
    from rwp_twin.plant.noise import new_rng_state as new_rng_state
    from rwp_twin.plant.noise import next_uint64 as next_uint64
    from rwp_twin.plant.noise import standard_normal_pair as standard_normal_pair
    from rwp_twin.plant.noise import uniform_open as uniform_open
    from rwp_twin.plant.sensors import new_delay_ring as new_delay_ring
    from rwp_twin.plant.sensors import quantize as quantize
    from rwp_twin.plant.sensors import ring_fill as ring_fill
    from rwp_twin.plant.sensors import ring_oldest as ring_oldest
    from rwp_twin.plant.sensors import ring_push as ring_push
    from rwp_twin.plant.sensors import sense as sense
    from rwp_twin.plant.sensors import sensor_params as sensor_params
    from rwp_twin.plant.simulated import PlantBlock as PlantBlock
    from rwp_twin.plant.simulated import SimulatedPlant as SimulatedPlant
    from rwp_twin.plant.simulated import advance_and_sense as advance_and_sense
    from rwp_twin.plant.simulated import plant_params as plant_params
    from rwp_twin.plant.simulated import read_sensors as read_sensors
    from rwp_twin.plant.simulated import restart_sensors as restart_sensors

_EXPORTS = {
    "PlantBlock": "rwp_twin.plant.simulated",
    "SimulatedPlant": "rwp_twin.plant.simulated",
    "advance_and_sense": "rwp_twin.plant.simulated",
    "clamp_command": "rwp_twin.plant.kernels",
    "constants_of": "rwp_twin.plant.kernels",
    "current_at": "rwp_twin.plant.kernels",
    "mean_current": "rwp_twin.plant.kernels",
    "mechanics_derivative": "rwp_twin.plant.kernels",
    "new_delay_ring": "rwp_twin.plant.sensors",
    "new_rng_state": "rwp_twin.plant.noise",
    "next_uint64": "rwp_twin.plant.noise",
    "plant_advance": "rwp_twin.plant.kernels",
    "plant_kick": "rwp_twin.plant.kernels",
    "plant_params": "rwp_twin.plant.simulated",
    "quantize": "rwp_twin.plant.sensors",
    "read_sensors": "rwp_twin.plant.simulated",
    "restart_sensors": "rwp_twin.plant.simulated",
    "ring_fill": "rwp_twin.plant.sensors",
    "ring_oldest": "rwp_twin.plant.sensors",
    "ring_push": "rwp_twin.plant.sensors",
    "sense": "rwp_twin.plant.sensors",
    "sensor_params": "rwp_twin.plant.sensors",
    "standard_normal_pair": "rwp_twin.plant.noise",
    "substep_limit": "rwp_twin.plant.kernels",
    "uniform_open": "rwp_twin.plant.noise",
}
"""Re-exported name -> the module that defines it."""

__all__ = [
    "PlantBlock",
    "SimulatedPlant",
    "advance_and_sense",
    "clamp_command",
    "constants_of",
    "current_at",
    "mean_current",
    "mechanics_derivative",
    "new_delay_ring",
    "new_rng_state",
    "next_uint64",
    "plant_advance",
    "plant_kick",
    "plant_params",
    "quantize",
    "read_sensors",
    "restart_sensors",
    "ring_fill",
    "ring_oldest",
    "ring_push",
    "sense",
    "sensor_params",
    "standard_normal_pair",
    "substep_limit",
    "uniform_open",
]

_SUBMODULES = ("kernels", "noise", "sensors", "simulated")

if not TYPE_CHECKING:  # mypy sees the imports above; an unknown name stays an error for it

    def __getattr__(name: str) -> Any:
        """Import a re-exported name's module on first use (a light module of this package
        does not pull in the heavy ones)."""
        module = _EXPORTS.get(name)
        if module is None:
            raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(module), name)
        globals()[name] = value
        return value

    def __dir__() -> list[str]:
        return sorted([*globals(), *__all__, *_SUBMODULES])
