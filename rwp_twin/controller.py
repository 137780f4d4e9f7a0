"""LQR balancing controller on the current-input model (seed §3, DESIGN.md §4).

``design_lqr`` computes the state-feedback gains K of I = −K·X for
X = (θ, θ̇, θ̇_r) with python-control, continuous or, for a sample time, on the
zero-order-hold discretisation. ``ControllerConfig`` holds K with the current
clamp and the tilt cut-off, and packs them for the compiled
``control_current`` that the closed loop calls every tick.

The closed loop sees the controller as a block (:class:`ControllerBlock`):
a parameter vector and a state vector, stepped by :func:`controller_step` with
the estimate and the *measured* time since the previous sample. The LQR law
is static, so its state is only the last command (what a repeated sample
holds, see :mod:`rwp_twin.loop`); a controller with modes keeps them in the
state vector and its timers advance by that measured time, so adding one
changes no kernel signature.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import ModuleType
from typing import NamedTuple

import numpy as np
from numba import njit

from rwp_twin import checks
from rwp_twin.errors import UserError
from rwp_twin.model import linearize_current
from rwp_twin.params import Params

DEFAULT_Q = 0.3 * np.diag([3.0, 2.0, 2.0])
"""The authors' state weight on (θ, θ̇, θ̇_r) (DESIGN.md §4)."""
DEFAULT_R = 1.0
"""The authors' weight on the current [1/A²]."""
CONTROLLER_SIZE = 5
"""Length of ``ControllerConfig.as_array()``: k1, k2, k3, max_current, tilt_limit."""
CP_K1, CP_K2, CP_K3 = 0, 1, 2
"""Indices of the gains on θ, θ̇, θ̇_r in ``ControllerConfig.as_array()``."""
CP_MAX_CURRENT = 3
"""Index of the current clamp [A]."""
CP_TILT_LIMIT = 4
"""Index of the tilt cut-off [rad]."""
CONTROLLER_STATE_SIZE = 1
"""Length of a :class:`ControllerBlock`'s state vector."""
CS_COMMAND = 0
"""state[CS_COMMAND]: the command of the last sample the controller stepped on [A]."""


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
            discrete = control.c2d(control.ss(a, b, np.eye(3), np.zeros((3, 1))), dt, "zoh")
            gains, _, _ = control.dlqr(discrete.A, discrete.B, q, r)
    except (ValueError, np.linalg.LinAlgError, control.ControlArgument) as exc:
        raise UserError(f"LQR: no solution for Q={q.tolist()}, R={r}: {exc}") from None
    k = np.asarray(gains, dtype=float).reshape(3)
    _check_stabilising(params, k, dt, q)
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
class ControllerConfig:
    """Balancing controller: gains, current clamp and tilt cut-off."""

    K: tuple[float, float, float]
    """State-feedback gains on (θ, θ̇, θ̇_r) [A/rad, A·s/rad, A·s/rad]; I = −K·X."""
    max_current: float = 5.0
    """Clamp on |I| [A]."""
    tilt_limit: float = 0.3
    """|θ| beyond this [rad] disarms: zero current."""

    def __post_init__(self) -> None:
        k = tuple(float(v) for v in _as_array(self.K, "controller: K").reshape(-1))
        if len(k) != 3 or not all(math.isfinite(v) for v in k):
            raise UserError(f"controller: K must be 3 finite gains, got {self.K!r}")
        object.__setattr__(self, "K", k)
        for name in ("max_current", "tilt_limit"):
            value = float(_as_array(getattr(self, name), f"controller: {name}").reshape(-1)[0])
            if not (math.isfinite(value) and value > 0):
                raise UserError(f"controller: {name} must be positive and finite, got {value!r}")
            object.__setattr__(self, name, value)

    @classmethod
    def from_params(
        cls,
        params: Params,
        Q: object = None,
        R: object = None,
        dt: float | None = None,
        K: object = None,
        tilt_limit: float = 0.3,
    ) -> ControllerConfig:
        """LQR gains for ``params`` (or the given ``K``), clamped at the motor's max_current."""
        gains = design_lqr(params, Q, R, dt) if K is None else _as_array(K, "controller: K")
        return cls(
            K=tuple(gains.reshape(-1).tolist()),
            max_current=params.motor.max_current,
            tilt_limit=tilt_limit,
        )

    def as_array(self) -> np.ndarray:
        """[k1, k2, k3, max_current, tilt_limit] for :func:`control_current`."""
        return np.array([*self.K, self.max_current, self.tilt_limit])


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
    """``ControllerConfig.as_array()`` (length :data:`CONTROLLER_SIZE`)."""
    state: np.ndarray
    """Length :data:`CONTROLLER_STATE_SIZE`; indices CS_*."""


def controller_block(config: ControllerConfig) -> ControllerBlock:
    """A fresh block (state reset) for ``config``."""
    return ControllerBlock(
        np.ascontiguousarray(config.as_array(), dtype=np.float64),
        np.zeros(CONTROLLER_STATE_SIZE),
    )


@njit(cache=True)
def controller_reset(ctrl: ControllerBlock) -> None:
    """Forget the past: no command yet (0 A)."""
    ctrl.state[:] = 0.0


@njit(cache=True)
def controller_step(ctrl: ControllerBlock, estimate: np.ndarray, dt: float) -> float:
    """The command [A] for ``estimate`` = (θ̂, θ̇̂, θ̇_r̂, …), ``dt`` [s] after the last sample.

    The LQR law is static and its gains are designed for the nominal period,
    so it does not read ``dt``; the command is kept in the state for holding.
    """
    command = control_current(ctrl.params, estimate[0], estimate[1], estimate[2])
    ctrl.state[CS_COMMAND] = command
    return command


@njit(cache=True)
def controller_hold(ctrl: ControllerBlock) -> float:
    """The last command again [A]: for a sample the controller has already acted on."""
    command: float = ctrl.state[CS_COMMAND]
    return command
