"""The one control-loop step: measurement → estimator → controller → current command.

:class:`ControlStep` is the piece the real-time runtime, the CAN backend and
the dashboard share with the headless simulator. Its :meth:`~ControlStep.tick`
is a single call into :func:`control_tick`, which the fused runner
(:mod:`rwp_twin.runner`) and the batch (:mod:`rwp_twin.batch`) call too, so
there is one copy of the loop logic.

The ``true`` estimator (kind ``KIND_TRUE``) is the ideal-velocity reference of
the note's §3.3: the angle is the encoder reading (with its bias, quantisation
and noise), the velocities θ̇ and θ̇_r are the plant's exact ones. With a bias δ
it therefore feeds I = −K·(X + (δ, 0, 0)) and the wheel settles at −δ·k1/k3.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit

from rwp_twin.controller import ControllerConfig, control_current
from rwp_twin.estimators import (
    ESTIMATE_SIZE,
    KIND_TRUE,
    STATE_SIZE,
    estimator_reset,
    estimator_step,
    make_estimator,
)
from rwp_twin.params import Params
from rwp_twin.plant_kernels import PLANT_STATE_SIZE


@njit(cache=True)
def true_estimate(y_theta: float, true_state: np.ndarray, out: np.ndarray) -> None:
    """The ``true`` kind: measured angle, exact velocities from the plant state, no bias."""
    out[0] = y_theta
    out[1] = true_state[3]
    out[2] = true_state[2]
    out[3] = math.nan


@njit(cache=True)
def control_reset(
    kind: int,
    est_state: np.ndarray,
    est_params: np.ndarray,
    y_theta: float,
    y_wheel: float,
    out: np.ndarray,
) -> None:
    """Initialise the estimator from a first reading; the estimate becomes undefined (NaN)."""
    if kind != KIND_TRUE:
        estimator_reset(kind, est_state, est_params, y_theta, y_wheel)
    out[:] = math.nan


@njit(cache=True)
def control_tick(
    kind: int,
    est_state: np.ndarray,
    est_params: np.ndarray,
    ctrl: np.ndarray,
    y_theta: float,
    y_wheel: float,
    applied_current: float,
    dt: float,
    true_state: np.ndarray,
    out: np.ndarray,
) -> float:
    """One sample: update the estimate ``out`` and return the current command [A].

    ``applied_current`` [A] is what flowed over the last sample; ``true_state``
    (plant layout θ_r, θ, θ̇_r, θ̇, I) is read only by the ``true`` kind.
    """
    if kind == KIND_TRUE:
        true_estimate(y_theta, true_state, out)
    else:
        estimator_step(kind, est_state, est_params, y_theta, y_wheel, applied_current, dt, out)
    return control_current(ctrl, out[0], out[1], out[2])


def resolve_estimator(estimator: Any, params: Params, dt: float) -> Any:
    """An estimator object from a name (``make_estimator`` with defaults) or an object as is."""
    if isinstance(estimator, str):
        return make_estimator(estimator, params, dt)
    if not hasattr(estimator, "kind") or not hasattr(estimator, "params_array"):
        raise TypeError(f"expected an estimator name or object, got {estimator!r}")
    return estimator


class ControlStep:
    """Estimator plus LQR controller, stepped once per sample of ``dt`` seconds.

    ``estimator`` is a name of :data:`rwp_twin.estimators.ESTIMATOR_NAMES` or an
    object from :func:`rwp_twin.estimators.make_estimator`; ``controller`` a
    :class:`~rwp_twin.controller.ControllerConfig` (default: the LQR of
    ``params`` for this ``dt``). All arrays are preallocated; :meth:`tick` does
    not allocate.
    """

    def __init__(
        self,
        params: Params,
        estimator: Any = "homd-bias",
        controller: ControllerConfig | None = None,
        dt: float = 1e-3,
    ) -> None:
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be finite and > 0, got {dt!r}")
        self.params = params
        self.dt = float(dt)
        self.est_state = np.zeros(STATE_SIZE)
        self.estimate = np.full(ESTIMATE_SIZE, math.nan)
        """[θ̂, θ̇̂, θ̇_r̂, d̂] after the last tick [rad, rad/s, rad/s, rad]; d̂ NaN if not made."""
        self._no_truth = np.zeros(PLANT_STATE_SIZE)
        self._last_reading = (0.0, 0.0)
        self.estimator: Any = None
        self.kind = KIND_TRUE
        self.est_params = np.zeros(0)
        self.ctrl = np.zeros(0)
        self.controller: ControllerConfig | None = None
        self.configure(estimator=estimator, controller=controller, reset=False)
        if controller is None:
            self.configure(controller=ControllerConfig.from_params(params, dt=self.dt))

    def configure(
        self,
        *,
        estimator: Any = None,
        controller: ControllerConfig | None = None,
        reset: bool = True,
    ) -> None:
        """Swap the estimator and/or the controller between ticks.

        A new estimator starts from the last reading this step saw (``reset``);
        pass ``reset=False`` to keep the shared state vector as it is.
        """
        if estimator is not None:
            self.estimator = resolve_estimator(estimator, self.params, self.dt)
            self.kind = int(self.estimator.kind)
            self.est_params = np.ascontiguousarray(self.estimator.params_array(), dtype=np.float64)
            if reset:
                self.reset(*self._last_reading)
        if controller is not None:
            self.controller = controller
            self.ctrl = np.ascontiguousarray(controller.as_array(), dtype=np.float64)

    def reset(self, y_theta: float, y_wheel: float) -> None:
        """Initialise the estimator from a reading (y_θ, y_θr) [rad]."""
        self._last_reading = (float(y_theta), float(y_wheel))
        control_reset(self.kind, self.est_state, self.est_params, y_theta, y_wheel, self.estimate)

    def tick(
        self,
        y_theta: float,
        y_wheel: float,
        applied_current: float,
        true_state: np.ndarray | None = None,
    ) -> float:
        """One sample: readings [rad], the current applied over the last sample [A] → command [A].

        The command is before any supervisor. ``true_state`` (plant layout) is
        required by the ``true`` estimator and ignored by the others.
        """
        if true_state is None:
            if self.kind == KIND_TRUE:
                raise ValueError("the 'true' estimator needs true_state")
            true_state = self._no_truth
        self._last_reading = (y_theta, y_wheel)
        return control_tick(
            self.kind,
            self.est_state,
            self.est_params,
            self.ctrl,
            y_theta,
            y_wheel,
            applied_current,
            self.dt,
            true_state,
            self.estimate,
        )
