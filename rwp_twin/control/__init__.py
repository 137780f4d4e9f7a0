"""The controller: LQR, modes, swing-up, catching bound and the one control step.

The LQR design and compiled current law (:mod:`~rwp_twin.control.lqr`), the slots
of its flat arrays (:mod:`~rwp_twin.control.layout`), the mode machine
(:mod:`~rwp_twin.control.modes`), the energy-pumping law
(:mod:`~rwp_twin.control.swing_up`), the semi-analytic catching slab
(:mod:`~rwp_twin.control.catching_bound`) and :class:`ControlStep`, estimator then
controller in one tick (:mod:`~rwp_twin.control.step`). Docs: docs/controller.md,
docs/swing-up.md.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from rwp_twin.control.catching_bound import CatchingBound as CatchingBound
    from rwp_twin.control.catching_bound import current_catching_bound as current_catching_bound
    from rwp_twin.control.catching_bound import voltage_catching_bound as voltage_catching_bound
    from rwp_twin.control.layout import AFTER_FALL_NAMES as AFTER_FALL_NAMES
    from rwp_twin.control.layout import CONTROLLER_SIZE as CONTROLLER_SIZE
    from rwp_twin.control.layout import CONTROLLER_STATE_SIZE as CONTROLLER_STATE_SIZE
    from rwp_twin.control.layout import CP_K1 as CP_K1
    from rwp_twin.control.layout import CP_K2 as CP_K2
    from rwp_twin.control.layout import CP_K3 as CP_K3
    from rwp_twin.control.layout import CP_MAX_CURRENT as CP_MAX_CURRENT
    from rwp_twin.control.layout import CP_TILT_LIMIT as CP_TILT_LIMIT
    from rwp_twin.control.layout import CS_COMMAND as CS_COMMAND
    from rwp_twin.control.layout import LQR_SIZE as LQR_SIZE
    from rwp_twin.control.layout import MODE_NAMES as MODE_NAMES
    from rwp_twin.control.lqr import ControllerBlock as ControllerBlock
    from rwp_twin.control.lqr import ControllerConfig as ControllerConfig
    from rwp_twin.control.lqr import ControllerModel as ControllerModel
    from rwp_twin.control.lqr import control_current as control_current
    from rwp_twin.control.lqr import controller_block as controller_block
    from rwp_twin.control.lqr import controller_hold as controller_hold
    from rwp_twin.control.lqr import controller_reset as controller_reset
    from rwp_twin.control.lqr import controller_step as controller_step
    from rwp_twin.control.lqr import design_lqr as design_lqr
    from rwp_twin.control.modes import bias_estimation_allowed as bias_estimation_allowed
    from rwp_twin.control.modes import deadbeat_gain as deadbeat_gain
    from rwp_twin.control.modes import enter_mode as enter_mode
    from rwp_twin.control.modes import held_energy as held_energy
    from rwp_twin.control.modes import lqr_current as lqr_current
    from rwp_twin.control.modes import mode_step as mode_step
    from rwp_twin.control.modes import modes_reset as modes_reset
    from rwp_twin.control.modes import pumping_current as pumping_current
    from rwp_twin.control.modes import slab_coordinate as slab_coordinate
    from rwp_twin.control.modes import wrapped as wrapped
    from rwp_twin.control.step import ControlStep as ControlStep
    from rwp_twin.control.step import EstimatorLike as EstimatorLike
    from rwp_twin.control.step import Sample as Sample
    from rwp_twin.control.step import control_reset as control_reset
    from rwp_twin.control.step import control_tick as control_tick
    from rwp_twin.control.step import gate_bias_estimation as gate_bias_estimation
    from rwp_twin.control.step import reset_from_python as reset_from_python
    from rwp_twin.control.step import resolve_estimator as resolve_estimator
    from rwp_twin.control.step import tick_from_python as tick_from_python
    from rwp_twin.control.step import true_estimate as true_estimate
    from rwp_twin.control.swing_up import SwingUpLaw as SwingUpLaw
    from rwp_twin.control.swing_up import current_for_excess as current_for_excess
    from rwp_twin.control.swing_up import current_window as current_window
    from rwp_twin.control.swing_up import pendulum_energy as pendulum_energy
    from rwp_twin.control.swing_up import swing_up_current as swing_up_current

_EXPORTS = {
    "AFTER_FALL_NAMES": "rwp_twin.control.layout",
    "CONTROLLER_SIZE": "rwp_twin.control.layout",
    "CONTROLLER_STATE_SIZE": "rwp_twin.control.layout",
    "CP_K1": "rwp_twin.control.layout",
    "CP_K2": "rwp_twin.control.layout",
    "CP_K3": "rwp_twin.control.layout",
    "CP_MAX_CURRENT": "rwp_twin.control.layout",
    "CP_TILT_LIMIT": "rwp_twin.control.layout",
    "CS_COMMAND": "rwp_twin.control.layout",
    "LQR_SIZE": "rwp_twin.control.layout",
    "MODE_NAMES": "rwp_twin.control.layout",
    "CatchingBound": "rwp_twin.control.catching_bound",
    "ControlStep": "rwp_twin.control.step",
    "ControllerBlock": "rwp_twin.control.lqr",
    "ControllerConfig": "rwp_twin.control.lqr",
    "ControllerModel": "rwp_twin.control.lqr",
    "EstimatorLike": "rwp_twin.control.step",
    "Sample": "rwp_twin.control.step",
    "SwingUpLaw": "rwp_twin.control.swing_up",
    "bias_estimation_allowed": "rwp_twin.control.modes",
    "control_current": "rwp_twin.control.lqr",
    "control_reset": "rwp_twin.control.step",
    "control_tick": "rwp_twin.control.step",
    "controller_block": "rwp_twin.control.lqr",
    "controller_hold": "rwp_twin.control.lqr",
    "controller_reset": "rwp_twin.control.lqr",
    "controller_step": "rwp_twin.control.lqr",
    "current_catching_bound": "rwp_twin.control.catching_bound",
    "current_for_excess": "rwp_twin.control.swing_up",
    "current_window": "rwp_twin.control.swing_up",
    "deadbeat_gain": "rwp_twin.control.modes",
    "design_lqr": "rwp_twin.control.lqr",
    "enter_mode": "rwp_twin.control.modes",
    "gate_bias_estimation": "rwp_twin.control.step",
    "held_energy": "rwp_twin.control.modes",
    "lqr_current": "rwp_twin.control.modes",
    "mode_step": "rwp_twin.control.modes",
    "modes_reset": "rwp_twin.control.modes",
    "pendulum_energy": "rwp_twin.control.swing_up",
    "pumping_current": "rwp_twin.control.modes",
    "reset_from_python": "rwp_twin.control.step",
    "resolve_estimator": "rwp_twin.control.step",
    "slab_coordinate": "rwp_twin.control.modes",
    "swing_up_current": "rwp_twin.control.swing_up",
    "tick_from_python": "rwp_twin.control.step",
    "true_estimate": "rwp_twin.control.step",
    "voltage_catching_bound": "rwp_twin.control.catching_bound",
    "wrapped": "rwp_twin.control.modes",
}
"""Re-exported name -> the module that defines it."""

__all__ = [
    "AFTER_FALL_NAMES",
    "CONTROLLER_SIZE",
    "CONTROLLER_STATE_SIZE",
    "CP_K1",
    "CP_K2",
    "CP_K3",
    "CP_MAX_CURRENT",
    "CP_TILT_LIMIT",
    "CS_COMMAND",
    "LQR_SIZE",
    "MODE_NAMES",
    "CatchingBound",
    "ControlStep",
    "ControllerBlock",
    "ControllerConfig",
    "ControllerModel",
    "EstimatorLike",
    "Sample",
    "SwingUpLaw",
    "bias_estimation_allowed",
    "control_current",
    "control_reset",
    "control_tick",
    "controller_block",
    "controller_hold",
    "controller_reset",
    "controller_step",
    "current_catching_bound",
    "current_for_excess",
    "current_window",
    "deadbeat_gain",
    "design_lqr",
    "enter_mode",
    "gate_bias_estimation",
    "held_energy",
    "lqr_current",
    "mode_step",
    "modes_reset",
    "pendulum_energy",
    "pumping_current",
    "reset_from_python",
    "resolve_estimator",
    "slab_coordinate",
    "swing_up_current",
    "tick_from_python",
    "true_estimate",
    "voltage_catching_bound",
    "wrapped",
]

_SUBMODULES = ("catching_bound", "layout", "lqr", "modes", "step", "swing_up")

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
