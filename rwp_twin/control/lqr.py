"""LQR balancing controller on the current-input model (seed §3, docs/design.md §4).

``design_lqr`` computes the state-feedback gains K of I = −K·X for
X = (θ, θ̇, θ̇_r) with python-control, continuous or, for a sample time, on the
zero-order-hold discretisation. ``ControllerConfig`` holds K with the current
clamp and the tilt cut-off, and packs them for the compiled
``control_current`` that the closed loop calls every tick.

The closed loop sees the controller as a block (:class:`ControllerBlock`):
a parameter vector and a state vector, stepped by :func:`controller_step` with
the estimate and the *measured* time since the previous sample. Its state is
the last command (what a repeated sample holds, see :mod:`rwp_twin.control.step`) and
the mode machine of :mod:`rwp_twin.control.modes` (idle, swing-up, catch,
balance), whose timers advance by that measured time; the slots of both vectors
are named in :mod:`rwp_twin.control.layout`. The defaults (start in balance,
stay there after a fall) are the static LQR with its cut-off.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from types import ModuleType
from typing import NamedTuple

import numpy as np
from numba import njit

from rwp_twin import checks
from rwp_twin.control.catching_bound import current_catching_bound
from rwp_twin.control.layout import (
    AFTER_FALL_NAMES,
    AFTER_FALL_STAY,
    CONTROLLER_SIZE,
    CONTROLLER_STATE_SIZE,
    CP_A1,
    CP_AFTER_FALL,
    CP_B1,
    CP_B2,
    CP_BEARING_LAW,
    CP_CATCH_ENTER,
    CP_CATCH_EXIT,
    CP_COMPENSATION,
    CP_K1,
    CP_K2,
    CP_K3,
    CP_LAW,
    CP_MAX_CURRENT,
    CP_MAX_VOLTAGE,
    CP_RESISTANCE,
    CP_SETTLE_BAND,
    CP_SETTLE_TIME,
    CP_SLAB_REACH,
    CP_SLAB_ROW,
    CP_START_MODE,
    CP_TILT_LIMIT,
    CP_TORQUE_CONSTANT,
    CP_WHEEL_TERM_LIMIT,
    CS_COMMAND,
    FRICTION_LAW_SIZE,
    LQR_SIZE,
    MODE_NAMES,
)
from rwp_twin.control.modes import deadbeat_gain, mode_step, modes_reset
from rwp_twin.control.swing_up import LAW_SIZE, SwingUpLaw
from rwp_twin.errors import UserError
from rwp_twin.model import linearize_current
from rwp_twin.params import Params
from rwp_twin.plant.simulated import friction_laws

__all__ = [
    "CONTROLLER_SIZE",
    "CONTROLLER_STATE_SIZE",
    "CP_K1",
    "CP_K2",
    "CP_K3",
    "CP_MAX_CURRENT",
    "CP_TILT_LIMIT",
    "CS_COMMAND",
    "LQR_SIZE",
    "ControllerBlock",
    "ControllerConfig",
    "ControllerModel",
    "control_current",
    "controller_block",
    "controller_hold",
    "controller_reset",
    "controller_step",
    "design_lqr",
]

DEFAULT_Q = 0.3 * np.diag([3.0, 2.0, 2.0])
"""The authors' state weight on (θ, θ̇, θ̇_r) (docs/design.md §4)."""
DEFAULT_R = 1.0
"""The authors' weight on the current [1/A²]."""

def _as_array(value: object, where: str) -> np.ndarray:
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise UserError(f"{where}: expected numbers, got {value!r}") from None


def _state_weight(Q: object) -> np.ndarray:
    """Q as a 3×3 symmetric positive semi-definite matrix, or a UserError."""
    q = _as_array(DEFAULT_Q if Q is None else Q, "LQR: Q")
    if not np.all(np.isfinite(q)):
        raise UserError(f"LQR: Q must be finite, got {q.tolist()}")
    if q.shape == (3,):
        if np.any(q < 0):
            raise UserError(f"LQR: diagonal weights Q must not be negative, got {q.tolist()}")
        return np.diag(q)
    if q.shape != (3, 3):
        raise UserError(
            f"LQR: Q must be a 3x3 matrix or 3 diagonal weights for (theta, theta_dot, "
            f"wheel_speed), got shape {q.shape}"
        )
    scale = max(float(np.max(np.abs(q))), 1.0)
    if not np.allclose(q, q.T, rtol=0.0, atol=1e-12 * scale):
        raise UserError(f"LQR: Q must be symmetric, got {q.tolist()}")
    smallest = float(np.min(np.linalg.eigvalsh(q)))
    if smallest < -1e-12 * scale:
        raise UserError(
            f"LQR: Q must be positive semi-definite (smallest eigenvalue {smallest:.4g})"
        )
    return q


def _input_weight(R: object) -> float:
    r = _as_array(DEFAULT_R if R is None else R, "LQR: R").reshape(-1)
    if r.shape != (1,) or not (math.isfinite(r[0]) and r[0] > 0):
        raise UserError(f"LQR: R must be one positive finite number, got {R!r}")
    return float(r[0])


def _python_control() -> ModuleType:
    # Imported on first design, not with the module: python-control loads
    # matplotlib (~0.7 s), which every CLI command would otherwise pay.
    import control

    module: ModuleType = control
    return module


def design_lqr(
    params: Params, Q: object = None, R: object = None, dt: float | None = None
) -> np.ndarray:
    """LQR gains K, shape (3,), for I = −K·X on ``model.linearize_current(params)``.

    Q: 3×3 symmetric PSD weight on X = (θ, θ̇, θ̇_r) or 3 diagonal weights
    (default 0.3·diag(3, 2, 2)); R: weight on the current [A] (default 1).
    With ``dt`` [s], ``control.dlqr`` on the zero-order-hold discretisation
    (per-sample cost Σ XᵀQX + R·I²); else continuous ``control.lqr``.
    A weight that leaves the loop without a stabilising gain is a UserError.
    """
    q, r = _state_weight(Q), _input_weight(R)
    if dt is not None:
        dt = float(_as_array(dt, "LQR: dt").reshape(-1)[0])
        if not (math.isfinite(dt) and dt > 0):
            raise UserError(f"LQR: sample time dt must be positive and finite, got {dt!r}")
    a, b = linearize_current(params)
    b = b.reshape(3, 1)
    control = _python_control()
    try:
        if dt is None:
            gains, _, _ = control.lqr(a, b, q, r)
        else:
            phi, gamma = zoh_current(params, dt)
            gains, _, _ = control.dlqr(phi, gamma.reshape(3, 1), q, r)
            gains = _polish_discrete(phi, gamma, q, float(r),
                                     np.asarray(gains, dtype=float).reshape(3))
    except (ValueError, np.linalg.LinAlgError, control.ControlArgument) as exc:
        raise UserError(f"LQR: no solution for Q={q.tolist()}, R={r}: {exc}") from None
    k = np.asarray(gains, dtype=float).reshape(3)
    _check_stabilising(params, k, dt, q)
    return k


def zoh_current(params: Params, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretisation (Φ, Γ) over ``dt`` [s] of ``linearize_current(params)``,
    friction kept: the model both :func:`design_lqr` and the loop's check of a client's K
    (``runtime.tunables.lqr_deviation``) use, so that the check never refuses the design.

    Without friction the closed form of :func:`rwp_twin.checks.zoh_current_model`
    (~8 µs); with it, the matrix exponential of the 4×4 augmented system (~120 µs, cached
    per plant and step). Why both: an identified rig's viscous friction moves the LQR gain by
    ~0.25 %, 25 times the check's tolerance, so a frictionless check refused every gain
    change of an identified twin.
    """
    if params.pendulum.friction == 0.0 and params.flywheel.friction == 0.0:
        return checks.zoh_current_model(params.a1, params.b1, params.b2, dt)
    phi, gamma = _zoh_with_friction(params, dt)
    return phi.copy(), gamma.copy()  # the cached arrays stay unchanged


@functools.lru_cache(maxsize=16)
def _zoh_with_friction(params: Params, dt: float) -> tuple[np.ndarray, np.ndarray]:
    # Cached: the loop checks every gain change against the same plant (only a flywheel
    # edit changes it), and scipy's expm costs ~0.1 ms of the loop's time between ticks.
    from scipy.linalg import expm  # only for a plant with friction

    a, b = linearize_current(params)
    augmented = np.zeros((4, 4))
    augmented[:3, :3], augmented[:3, 3] = a, b
    step = expm(augmented * dt)
    return step[:3, :3], step[:3, 3]


def _polish_discrete(
    phi: np.ndarray, gamma: np.ndarray, q: np.ndarray, r: float, k: np.ndarray, steps: int = 2
) -> np.ndarray:
    """``k`` refined by ``steps`` of Hewer's policy iteration (Newton's method on the DARE).

    Why: the Riccati solver's gain at extreme weights and fast rates (Q = diag(1e-3, 0, 1e-6),
    R = 1e6 at 2 kHz) is only within ~1e-5 of optimal, and how close depends on the machine's
    BLAS kernels; the loop's own check (``lqr_deviation``) measures exactly this fixed point.
    Each step solves the closed loop's Lyapunov equation for the cost-to-go P of ``k`` and
    takes the gain optimal for P; from a stabilising gain it converges quadratically (two steps
    reach ~1e-13). A step that leaves the loop unstable or not finite is not taken."""
    for _ in range(steps):
        closed = phi - np.outer(gamma, k)
        if not np.all(np.isfinite(closed)) or np.max(np.abs(np.linalg.eigvals(closed))) >= 1.0:
            break
        cost = q + r * np.outer(k, k)
        at = closed.T
        n = phi.shape[0]
        lyapunov = np.eye(n * n) - np.kron(at, at)
        try:
            p = np.linalg.solve(lyapunov, cost.reshape(-1)).reshape(n, n)
        except np.linalg.LinAlgError:
            break
        p = 0.5 * (p + p.T)
        refined = (gamma @ p @ phi) / (r + gamma @ p @ gamma)
        if not np.all(np.isfinite(refined)):
            break
        k = refined
    return k


def _check_stabilising(params: Params, k: np.ndarray, dt: float | None, q: np.ndarray) -> None:
    # A weight blind to a marginal mode (e.g. zero weight on the wheel speed,
    # whose open-loop eigenvalue is 0) yields gains that leave it marginal.
    if not np.all(np.isfinite(k)):
        margin, stable = math.nan, False
    elif dt is None:
        a, b = linearize_current(params)
        margin = float(np.max(np.linalg.eigvals(a - np.outer(b, k)).real))
        stable = margin < -1e-9
    else:
        margin = checks.spectral_radius(params.a1, params.b1, params.b2, k, dt)
        stable = margin < 1.0 - 1e-9
    if not stable:
        raise UserError(
            f"LQR: Q={q.tolist()} gives no stabilising gain (closed-loop margin {margin:.3g}); "
            "give every state some weight"
        )


@dataclass(frozen=True)
class ControllerModel:
    """What the mode machine needs of the plant: the lumped model, the drive and the slab."""

    a1: float
    """ml·g/J [1/s²]."""
    b1: float
    """−k/J [rad/(s²·A)]."""
    b2: float
    """(J + J_r)·k/(J·J_r) [rad/(s²·A)]."""
    torque_constant: float
    """k [N·m/A]."""
    resistance: float
    """R [Ω]."""
    max_voltage: float
    """U_max [V]."""
    slab_row: tuple[float, float, float]
    """w of the catching slab on (θ, θ̇, θ̇_r), w_θ = 1."""
    slab_reach_per_amp: float
    """The slab's reach per ampere of clamp [rad/A] (it is linear in the clamp)."""
    bearing_friction: tuple[float, ...] = ()
    """The bearing's friction law block [N·m] (``rwp_twin.plant.friction``), what friction
    compensation adds; empty: none known."""

    @classmethod
    def from_params(cls, params: Params) -> ControllerModel:
        """The model of ``params`` and its current-input catching slab."""
        return _controller_model(params)


@functools.lru_cache(maxsize=8)
def _controller_model(params: Params) -> ControllerModel:
    # Cached (params is frozen, so hashable): the slab's Riccati-free bound costs ~0.4 ms,
    # and the loop process rebuilds the model on every tunables snapshot, between ticks.
    bound = current_catching_bound(params, 1.0)
    motor = params.motor
    return ControllerModel(
        a1=params.a1,
        b1=params.b1,
        b2=params.b2,
        torque_constant=motor.torque_constant,
        resistance=motor.resistance,
        max_voltage=motor.max_voltage,
        slab_row=tuple(float(v) for v in bound.row),  # type: ignore[arg-type]
        slab_reach_per_amp=bound.reach,
        bearing_friction=tuple(float(v) for v in friction_laws(params)[1]),
    )


def _mode_code(name: str, names: tuple[str, ...], what: str) -> int:
    if name not in names:
        raise UserError(f"controller: {what} must be one of {', '.join(names)}, got {name!r}")
    return names.index(name)


@dataclass(frozen=True)
class ControllerConfig:
    """Balancing controller: gains, current clamp and tilt cut-off; swing-up and its modes."""

    K: tuple[float, float, float]
    """State-feedback gains on (θ, θ̇, θ̇_r) [A/rad, A·s/rad, A·s/rad]; I = −K·X."""
    max_current: float = 5.0
    """Clamp on |I| [A]."""
    tilt_limit: float = 0.3
    """|θ| beyond this [rad] disarms: zero current."""
    start_mode: str = "balance"
    """Mode after a reset: ``idle``, ``swing-up``, ``catch`` or ``balance``."""
    after_fall: str = "stay"
    """Catch/balance beyond the tilt cut-off: ``stay`` (the static LQR: 0 A there, the LQR
    again inside), ``swing-up`` (pump again) or ``disarm`` (idle, 0 A)."""
    swing_up: SwingUpLaw | None = None
    """The energy-pumping law's tunables; None: the defaults with the gain
    :func:`~rwp_twin.control.modes.deadbeat_gain` of the model."""
    catch_margin: float = 0.3
    """Fraction of the catching slab's reach kept as margin: swing-up hands over to catch
    once |w·X| < (1 − margin)·reach."""
    catch_hysteresis: float = 0.3
    """Catch gives up (back to swing-up) once |w·X| > (1 − margin + hysteresis)·reach."""
    wheel_share: float = 0.2
    """Fraction of the clamp the LQR's wheel-speed term may take in catch and balance once
    the controller swings up (a wheel spun up by pumping would otherwise saturate the
    current against the pendulum); the slab is judged on the rest of the clamp."""
    settle_band: float = 0.05
    """|θ| [rad] within which catch counts as settled."""
    settle_time: float = 0.5
    """Time [s] settled after which catch becomes balance (and the bias estimator runs)."""
    model: ControllerModel | None = None
    """The plant model for swing-up and the slab (required when swing-up can be entered)."""
    friction_compensation: bool = False
    """Add the bearing's friction torque at the estimated wheel speed, over k, to the LQR's
    current before the clamp (catch and balance; needs the model, whose friction law it
    is). Off: the plain LQR, bit for bit."""

    def __post_init__(self) -> None:
        k = tuple(float(v) for v in _as_array(self.K, "controller: K").reshape(-1))
        if len(k) != 3 or not all(math.isfinite(v) for v in k):
            raise UserError(f"controller: K must be 3 finite gains, got {self.K!r}")
        object.__setattr__(self, "K", k)
        for name in ("max_current", "tilt_limit", "settle_band"):
            value = float(_as_array(getattr(self, name), f"controller: {name}").reshape(-1)[0])
            if not (math.isfinite(value) and value > 0):
                raise UserError(f"controller: {name} must be positive and finite, got {value!r}")
            object.__setattr__(self, name, value)
        for name, high in (("catch_margin", 1.0), ("wheel_share", 1.0),
                           ("catch_hysteresis", math.inf),
                           ("settle_time", math.inf)):
            value = float(_as_array(getattr(self, name), f"controller: {name}").reshape(-1)[0])
            if not (math.isfinite(value) and 0.0 <= value < high):
                bound = "a fraction in [0, 1)" if high == 1.0 else "finite and >= 0"
                raise UserError(f"controller: {name} must be {bound}, got {value!r}")
            object.__setattr__(self, name, value)
        if not isinstance(self.friction_compensation, bool):
            raise UserError("controller: friction_compensation must be true or false, got "
                            f"{self.friction_compensation!r}")
        if self.friction_compensation and self.model is None:
            raise UserError("controller: friction_compensation needs the plant model "
                            "(ControllerConfig.from_params), whose bearing friction it adds")
        _mode_code(self.start_mode, MODE_NAMES, "start_mode")
        policy = _mode_code(self.after_fall, AFTER_FALL_NAMES, "after_fall")
        if self.swing_up is not None and not isinstance(self.swing_up, SwingUpLaw):
            raise UserError(f"controller: swing_up must be a SwingUpLaw, got {self.swing_up!r}")
        static = self.start_mode == "balance" and policy == AFTER_FALL_STAY
        if self.model is None and not static:
            raise UserError(
                f"controller: start_mode {self.start_mode!r} with after_fall "
                f"{self.after_fall!r} needs the plant model (ControllerConfig.from_params)"
            )

    @property
    def law(self) -> SwingUpLaw:
        """The swing-up law in force (the deadbeat gain unless one was given)."""
        if self.swing_up is not None:
            return self.swing_up
        if self.model is None:
            return SwingUpLaw()
        return SwingUpLaw(gain=deadbeat_gain(self.model.a1, self.model.b1))

    @property
    def catch_enter(self) -> float:
        """Fraction of the slab's reach inside which swing-up hands over to catch."""
        return 1.0 - self.catch_margin

    @property
    def catch_exit(self) -> float:
        """Fraction of the slab's reach beyond which catch goes back to swing-up."""
        return self.catch_enter + self.catch_hysteresis

    @classmethod
    def from_params(
        cls,
        params: Params,
        Q: object = None,
        R: object = None,
        dt: float | None = None,
        K: object = None,
        tilt_limit: float = 0.3,
        **modes: object,
    ) -> ControllerConfig:
        """LQR gains for ``params`` (or the given ``K``), clamped at the motor's max_current,
        with the plant model for swing-up; ``modes``: the mode fields (start_mode, ...)."""
        gains = design_lqr(params, Q, R, dt) if K is None else _as_array(K, "controller: K")
        return cls(
            K=tuple(gains.reshape(-1).tolist()),
            max_current=params.motor.max_current,
            tilt_limit=tilt_limit,
            model=ControllerModel.from_params(params),
            **modes,  # type: ignore[arg-type]
        )

    def as_array(self) -> np.ndarray:
        """[k1, k2, k3, max_current, tilt_limit] for :func:`control_current`."""
        return np.array([*self.K, self.max_current, self.tilt_limit])

    def block_params(self) -> np.ndarray:
        """The whole parameter vector of a :class:`ControllerBlock` (CP_* slots): the LQR's
        :meth:`as_array`, then the mode machine's."""
        p = np.zeros(CONTROLLER_SIZE)
        p[:LQR_SIZE] = self.as_array()
        p[CP_START_MODE] = MODE_NAMES.index(self.start_mode)
        p[CP_AFTER_FALL] = AFTER_FALL_NAMES.index(self.after_fall)
        p[CP_CATCH_ENTER] = self.catch_enter
        p[CP_CATCH_EXIT] = self.catch_exit
        p[CP_SETTLE_BAND] = self.settle_band
        p[CP_SETTLE_TIME] = self.settle_time
        # The static controller (never swinging up) is the plain LQR.
        share = self.wheel_share if self.swings_up else 0.0
        p[CP_WHEEL_TERM_LIMIT] = share * self.max_current if self.swings_up else math.inf
        model = self.model
        if model is not None:
            p[CP_LAW : CP_LAW + LAW_SIZE] = self.law.as_array(model.a1)
            p[CP_A1], p[CP_B1], p[CP_B2] = model.a1, model.b1, model.b2
            p[CP_MAX_VOLTAGE] = model.max_voltage
            p[CP_RESISTANCE] = model.resistance
            p[CP_TORQUE_CONSTANT] = model.torque_constant
            p[CP_SLAB_ROW : CP_SLAB_ROW + 3] = model.slab_row
            # What the wheel's term may take is not there for catching the pendulum.
            p[CP_SLAB_REACH] = model.slab_reach_per_amp * self.max_current * (1.0 - share)
            if self.friction_compensation:
                p[CP_COMPENSATION] = 1.0
                p[CP_BEARING_LAW:CP_BEARING_LAW + FRICTION_LAW_SIZE] = model.bearing_friction
        return p

    @property
    def swings_up(self) -> bool:
        """Whether this controller can pump (it starts in swing-up or returns to it)."""
        return self.start_mode == "swing-up" or self.after_fall == "swing-up"


@njit(cache=True)
def control_current(
    ctrl: np.ndarray, theta: float, theta_dot: float, wheel_speed: float
) -> float:
    """Current command [A]: −K·X clamped to ±max_current; 0 beyond the tilt limit or on NaN.

    ``ctrl`` is ``ControllerConfig.as_array()``; theta [rad], theta_dot and
    wheel_speed (θ̇_r, relative to the pendulum) [rad/s].
    """
    if not (math.isfinite(theta) and math.isfinite(theta_dot) and math.isfinite(wheel_speed)):
        return 0.0
    if abs(theta) > ctrl[CP_TILT_LIMIT]:
        return 0.0
    current: float = -(
        ctrl[CP_K1] * theta + ctrl[CP_K2] * theta_dot + ctrl[CP_K3] * wheel_speed
    )
    limit: float = ctrl[CP_MAX_CURRENT]
    if current > limit:
        return limit
    if current < -limit:
        return -limit
    return current


class ControllerBlock(NamedTuple):
    """The controller as the compiled loop sees it: parameters and state, both float64."""

    params: np.ndarray
    """``ControllerConfig.block_params()`` (length :data:`CONTROLLER_SIZE`; indices CP_*)."""
    state: np.ndarray
    """Length :data:`CONTROLLER_STATE_SIZE`; indices CS_*."""


def controller_block(config: ControllerConfig) -> ControllerBlock:
    """A fresh block for ``config``, reset: in its start mode, no command yet."""
    block = ControllerBlock(
        np.ascontiguousarray(config.block_params(), dtype=np.float64),
        np.zeros(CONTROLLER_STATE_SIZE),
    )
    controller_reset(block)
    return block


@njit(cache=True)
def controller_reset(ctrl: ControllerBlock) -> None:
    """Forget the past: no command yet (0 A), the start mode, its timers at 0."""
    modes_reset(ctrl.params, ctrl.state)


@njit(cache=True)
def controller_step(ctrl: ControllerBlock, estimate: np.ndarray, dt: float) -> float:
    """The command [A] for ``estimate`` = (θ̂, θ̇̂, θ̇_r̂, …), ``dt`` [s] after the last sample.

    The mode machine's timers advance by ``dt``; the LQR's gains are designed for the
    nominal period and do not read it. The command is kept in the state for holding.
    """
    command = mode_step(ctrl.params, ctrl.state, estimate, dt)
    ctrl.state[CS_COMMAND] = command
    return command


@njit(cache=True)
def controller_hold(ctrl: ControllerBlock) -> float:
    """The last command again [A]: for a sample the controller has already acted on."""
    command: float = ctrl.state[CS_COMMAND]
    return command
