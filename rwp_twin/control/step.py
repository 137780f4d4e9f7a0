"""The one control-loop step: measurement → estimator → controller → current command.

:class:`ControlStep` is the piece the real-time runtime, the CAN backend and
the dashboard share with the headless simulator. Its :meth:`~ControlStep.tick`
is a single call into :func:`control_tick`, which the fused runner
(:mod:`rwp_twin.sim.runner`) and the batch (:mod:`rwp_twin.sim.batch`) call too, so
there is one copy of the loop logic.

Time is what was measured: every sample carries the time since the previous
sample (:attr:`Sample.dt`, from the measurement's own timestamps), and the
estimator integrates exactly that. A sample with ``dt`` ≤ 0 is one the step
has already acted on (a repeated or out-of-order measurement, or the reading
the estimator was just reset from): the estimate and the command are held,
nothing is integrated twice. What happens after long gaps (a stalled loop)
is the runtime's rule (docs/runtime.md, "Time as measured").

The ``true`` estimator (kind ``KIND_TRUE``) is the ideal-velocity reference of
the note's §3.3: the angle is the encoder reading (with its bias, quantisation
and noise), the velocities θ̇ and θ̇_r are the plant's exact ones. With a bias δ
it therefore feeds I = −K·(X + (δ, 0, 0)) and the wheel settles at −δ·k1/k3.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Protocol, runtime_checkable

import numpy as np
from numba import njit

from rwp_twin.control.layout import (
    CS_BALANCE_START,
    CS_FALLS,
    CS_MODE,
    MODE_IDLE,
    MODE_NAMES,
    MODE_SWING_UP,
)
from rwp_twin.control.lqr import (
    ControllerBlock,
    ControllerConfig,
    controller_block,
    controller_hold,
    controller_reset,
    controller_step,
)
from rwp_twin.control.modes import bias_estimation_allowed, enter_mode
from rwp_twin.estimators import (
    ESTIMATE_SIZE,
    KIND_TRUE,
    STATE_SIZE,
    EstimatorBlock,
    estimator_reset,
    estimator_step,
    make_estimator,
)
from rwp_twin.estimators.layout import (
    OUT_BIAS,
    OUT_THETA,
    OUT_THETA_DOT,
    OUT_WHEEL_SPEED,
    P_BIAS_FROZEN,
)
from rwp_twin.params import Params
from rwp_twin.plant.kernels import PLANT_STATE_SIZE, X_THETA_DOT, X_WHEEL_SPEED


class Sample(NamedTuple):
    """One measurement as the step consumes it (SI units)."""

    y_theta: float
    """Pendulum encoder angle [rad]."""
    y_wheel: float
    """Motor encoder angle, relative to the pendulum [rad]."""
    applied_current: float
    """Current that flowed since the previous sample [A]."""
    dt: float
    """Measured time since the previous sample [s]; ≤ 0: already acted on (hold)."""


@runtime_checkable
class EstimatorLike(Protocol):
    """An estimator as the loop takes it: a kind and its packed parameters."""

    @property
    def kind(self) -> int:
        """KIND_* of :mod:`rwp_twin.estimators.layout`."""
        ...

    def params_array(self) -> np.ndarray:
        """The flat parameter vector of the kernels (``rwp_twin.estimators.layout``)."""
        ...


@njit(cache=True)
def true_estimate(y_theta: float, true_state: np.ndarray, out: np.ndarray) -> None:
    """The ``true`` kind: measured angle, exact velocities from the plant state, no bias."""
    out[OUT_THETA] = y_theta
    out[OUT_THETA_DOT] = true_state[X_THETA_DOT]
    out[OUT_WHEEL_SPEED] = true_state[X_WHEEL_SPEED]
    out[OUT_BIAS] = math.nan


@njit(cache=True)
def gate_bias_estimation(est: EstimatorBlock, ctrl: ControllerBlock) -> None:
    """Let the estimator learn the bias only while the controller balances (docs/design.md §4)."""
    if est.params.shape[0] > P_BIAS_FROZEN:
        est.params[P_BIAS_FROZEN] = 0.0 if bias_estimation_allowed(ctrl.state) else 1.0


@njit(cache=True)
def control_reset(
    est: EstimatorBlock, ctrl: ControllerBlock, y_theta: float, y_wheel: float, out: np.ndarray
) -> None:
    """Initialise estimator and controller from a first reading; the estimate becomes NaN."""
    if est.kind != KIND_TRUE:
        estimator_reset(est.kind, est.state, est.params, y_theta, y_wheel)
    controller_reset(ctrl)
    gate_bias_estimation(est, ctrl)
    out[:] = math.nan


@njit(cache=True)
def control_tick(
    est: EstimatorBlock,
    ctrl: ControllerBlock,
    sample: Sample,
    true_state: np.ndarray,
    out: np.ndarray,
) -> float:
    """One sample: update the estimate ``out`` and return the current command [A].

    ``true_state`` (plant layout θ_r, θ, θ̇_r, θ̇, I) is read only by the
    ``true`` kind. A sample with ``dt`` ≤ 0 holds estimate and command; a
    non-finite ``dt`` is a dropped sample (NaN estimate, zero current).
    """
    dt = sample.dt
    if dt <= 0.0:
        return controller_hold(ctrl)
    if est.kind == KIND_TRUE:
        true_estimate(sample.y_theta, true_state, out)
    else:
        estimator_step(
            est.kind,
            est.state,
            est.params,
            sample.y_theta,
            sample.y_wheel,
            sample.applied_current,
            dt,
            out,
        )
    command = controller_step(ctrl, out, dt)
    gate_bias_estimation(est, ctrl)
    return command


# Python callers enter through these flat signatures: numba's dispatcher types a
# tuple argument in Python on every call (a NamedTuple of arrays costs several
# µs, more than the tick itself), arrays and scalars it types in C.


@njit(cache=True)
def tick_from_python(
    kind: int,
    est_state: np.ndarray,
    est_params: np.ndarray,
    ctrl_params: np.ndarray,
    ctrl_state: np.ndarray,
    y_theta: float,
    y_wheel: float,
    applied_current: float,
    dt: float,
    true_state: np.ndarray,
    out: np.ndarray,
) -> float:
    """:func:`control_tick` with the bundles built inside compiled code."""
    return control_tick(
        EstimatorBlock(kind, est_state, est_params),
        ControllerBlock(ctrl_params, ctrl_state),
        Sample(y_theta, y_wheel, applied_current, dt),
        true_state,
        out,
    )


@njit(cache=True)
def reset_from_python(
    kind: int,
    est_state: np.ndarray,
    est_params: np.ndarray,
    ctrl_params: np.ndarray,
    ctrl_state: np.ndarray,
    y_theta: float,
    y_wheel: float,
    out: np.ndarray,
) -> None:
    """:func:`control_reset` with the bundles built inside compiled code."""
    control_reset(
        EstimatorBlock(kind, est_state, est_params),
        ControllerBlock(ctrl_params, ctrl_state),
        y_theta,
        y_wheel,
        out,
    )


def resolve_estimator(estimator: str | EstimatorLike, params: Params, dt: float) -> EstimatorLike:
    """An estimator object from a name (``make_estimator`` with defaults) or an object as is."""
    if isinstance(estimator, str):
        return make_estimator(estimator, params, dt)
    if not isinstance(estimator, EstimatorLike):
        raise TypeError(f"expected an estimator name or object, got {estimator!r}")
    return estimator


class ControlStep:
    """Estimator plus LQR controller, stepped once per sample.

    ``estimator`` is a name of :data:`rwp_twin.estimators.ESTIMATOR_NAMES` or an
    object from :func:`rwp_twin.estimators.make_estimator`; ``controller`` a
    :class:`~rwp_twin.control.lqr.ControllerConfig` (default: the LQR of
    ``params`` for the nominal period ``dt`` [s]). Each :meth:`tick` integrates
    the time since the previous sample, from the timestamps it is given (or
    ``dt`` for callers that sample evenly and give none). All arrays are
    preallocated; :meth:`tick` does not allocate.
    """

    def __init__(
        self,
        params: Params,
        estimator: str | EstimatorLike = "homd-bias",
        controller: ControllerConfig | None = None,
        dt: float = 1e-3,
    ) -> None:
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be finite and > 0, got {dt!r}")
        self.params = params
        self.dt = float(dt)
        """Nominal sample period [s]: the LQR design's, and the step of untimed ticks."""
        self.est_state = np.zeros(STATE_SIZE)
        self.estimate = np.full(ESTIMATE_SIZE, math.nan)
        """[θ̂, θ̇̂, θ̇_r̂, d̂] after the last tick [rad, rad/s, rad/s, rad]; d̂ NaN if not made."""
        self.last_time: float | None = None
        """Timestamp [s] of the last sample integrated (or reset from); None: untimed so far."""
        self.estimating = False
        """Whether :attr:`estimate` comes from a sample after the last reset; until then it is
        NaN by design (a reset takes one reading, an estimate needs an interval)."""
        self._no_truth = np.zeros(PLANT_STATE_SIZE)
        self._last_reading = (0.0, 0.0)
        self.estimator: EstimatorLike = resolve_estimator(estimator, params, self.dt)
        self.kind = KIND_TRUE
        self.est_params = np.zeros(0)
        self.block = EstimatorBlock(KIND_TRUE, self.est_state, self.est_params)
        """The estimator as :func:`control_tick` takes it."""
        self.controller = controller or ControllerConfig.from_params(params, dt=self.dt)
        self.control = controller_block(self.controller)
        """The controller as :func:`control_tick` takes it."""
        self.configure(estimator=self.estimator, reset=False)

    @property
    def ctrl(self) -> np.ndarray:
        """The controller's parameter vector (``ControllerConfig.block_params()``)."""
        return self.control.params

    @property
    def mode(self) -> int:
        """The controller's mode (``rwp_twin.control.layout`` MODE_*)."""
        return int(self.control.state[CS_MODE])

    @property
    def mode_name(self) -> str:
        """The controller's mode by name: idle, swing-up, catch or balance."""
        return MODE_NAMES[self.mode]

    @property
    def balance_start(self) -> float:
        """Controller time [s] (measured, since the last reset) when balance last began;
        NaN while it has not."""
        return float(self.control.state[CS_BALANCE_START])

    def set_mode(self, name: str) -> None:
        """Switch the controller to mode ``name`` now (e.g. idle → swing-up on a button).

        Swing-up needs a controller built with the plant model
        (``ControllerConfig.from_params``); a ValueError names what is wrong.
        """
        if name not in MODE_NAMES:
            raise ValueError(f"controller mode must be one of {', '.join(MODE_NAMES)}, "
                             f"got {name!r}")
        if name in ("swing-up", "catch") and self.controller.model is None:
            raise ValueError(f"controller mode {name!r} needs a controller with the plant model")
        self._enter_mode(MODE_NAMES.index(name))

    def fall(self) -> None:
        """A fall seen outside the controller (the loop's measured tilt beyond the cut-off
        before the estimate is): apply the controller's after-fall policy now."""
        policy = self.controller.after_fall
        if policy == "stay":
            return
        self.control.state[CS_FALLS] += 1.0
        self._enter_mode(MODE_SWING_UP if policy == "swing-up" else MODE_IDLE)

    def _enter_mode(self, mode: int) -> None:
        # The kernels' own Python bodies: a compiled call from Python would compile its own
        # entry on first use (seconds under load, inside a loop's command) and type its
        # arguments on every call.
        enter_mode.py_func(self.control.state, mode)
        if self.est_params.shape[0] > P_BIAS_FROZEN:
            allowed = bias_estimation_allowed.py_func(self.control.state)
            self.est_params[P_BIAS_FROZEN] = 0.0 if allowed else 1.0

    def configure(
        self,
        *,
        estimator: str | EstimatorLike | None = None,
        controller: ControllerConfig | None = None,
        reset: bool = True,
    ) -> None:
        """Swap the estimator and/or the controller between ticks.

        A new estimator starts from the last reading this step saw (``reset``);
        pass ``reset=False`` to keep the shared state vector as it is. A new
        controller keeps the controller state (the command held).
        """
        if estimator is not None:
            self.estimator = resolve_estimator(estimator, self.params, self.dt)
            self.kind = int(self.estimator.kind)
            self.est_params = np.ascontiguousarray(self.estimator.params_array(), dtype=np.float64)
            self.block = EstimatorBlock(self.kind, self.est_state, self.est_params)
            if reset:
                self.reset(*self._last_reading, timestamp=self.last_time)
        if controller is not None:
            self.controller = controller
            self.control = ControllerBlock(
                np.ascontiguousarray(controller.block_params(), dtype=np.float64),
                self.control.state,
            )

    def reset(self, y_theta: float, y_wheel: float, timestamp: float | None = None) -> None:
        """Initialise the estimator from a reading (y_θ, y_θr) [rad] taken at ``timestamp`` [s].

        A later tick with the same timestamp is this very reading: it is held.
        """
        self._last_reading = (float(y_theta), float(y_wheel))
        self.last_time = None if timestamp is None else float(timestamp)
        self.estimating = False
        est, ctrl = self.block, self.control
        reset_from_python(
            est.kind,
            est.state,
            est.params,
            ctrl.params,
            ctrl.state,
            float(y_theta),
            float(y_wheel),
            self.estimate,
        )

    def interval(self, timestamp: float | None) -> float:
        """The time [s] a tick at ``timestamp`` would integrate (≤ 0: it would hold)."""
        if timestamp is None or self.last_time is None:
            return self.dt
        return timestamp - self.last_time

    def tick(
        self,
        y_theta: float,
        y_wheel: float,
        applied_current: float,
        true_state: np.ndarray | None = None,
        *,
        timestamp: float | None = None,
    ) -> float:
        """One sample: readings [rad], the current applied since the last sample [A] → command [A].

        ``timestamp`` [s] is when the readings were taken (the measurement's
        own stamp): the estimator integrates the time since the last sample,
        and a reading not newer than that one is held. Without it, one
        nominal period ``dt``. The command is before any supervisor.
        ``true_state`` (plant layout) is required by the ``true`` estimator
        and ignored by the others.
        """
        if true_state is None:
            if self.kind == KIND_TRUE:
                raise ValueError("the 'true' estimator needs true_state")
            true_state = self._no_truth
        dt = self.interval(timestamp)
        if dt > 0.0:
            self._last_reading = (y_theta, y_wheel)
            if timestamp is not None:
                self.last_time = float(timestamp)
        est, ctrl = self.block, self.control
        command: float = tick_from_python(
            est.kind,
            est.state,
            est.params,
            ctrl.params,
            ctrl.state,
            float(y_theta),
            float(y_wheel),
            float(applied_current),
            float(dt),
            true_state,
            self.estimate,
        )
        if dt > 0.0 or self.kind == KIND_TRUE:
            self.estimating = True
        return command
