"""The controller's mode machine: idle → swing-up → catch → balance, and after a fall.

One compiled step per sample (:func:`mode_step`), on the block's flat vectors
(slots in :mod:`rwp_twin.control.layout`); every timer advances by the
*measured* interval of the sample. With X = (θ, θ̇, θ̇_r), θ wrapped into
(−π, π] (an encoder that counts whole turns after the pendulum went over the
top), and z = w·X the unstable modal coordinate of the catching slab
|z| < reach (:mod:`rwp_twin.control.catching_bound`, at the controller's clamp):

- **idle**: 0 A.
- **swing-up**: the energy-pumping law (:mod:`rwp_twin.control.swing_up`) inside the
  drive's back-EMF window, on the energy judged where the model's error does not
  bias it: at turning points (θ̇ = 0, E = a1·(cos θ − 1): zero exactly when the
  turn is at upright, whatever the true a1) and at upright crossings
  (cos θ = 1, E = ½·θ̇², exact), held in between. Judged at every sample instead,
  a plant whose a1 is 10 % above the model's settles on a swing that never
  reaches upright (the law's fixed point is where the θ̇²-weighted mean of the
  model's energy is 0, not the plant's). The gain defaults to the deadbeat one
  (:func:`deadbeat_gain`). Hands over to catch once |z| < enter·reach and |θ| is
  within the tilt cut-off.
- **catch**: the LQR, its wheel-speed term k3·θ̇_r bounded by a share of the
  clamp (a wheel spun up by pumping would otherwise saturate the current against
  the pendulum); the slab's reach is that of the rest of the clamp. Back to
  swing-up once |z| > exit·reach (exit ≥ enter: the gap is the hysteresis, so
  noise at the edge does not chatter); balance once |θ| stayed within the
  settle band for the settle time.
- **balance**: the same bounded LQR (while |k3·θ̇_r| is within the bound, the LQR
  itself: the wheel is slowed at that current and then held); the only mode in
  which the bias estimator integrates (docs/design.md §4: its injection is stable near
  upright only).
- A **fall** (catch or balance with |θ| beyond the tilt cut-off) follows the
  after-fall policy: ``stay`` keeps the mode (the LQR's 0 A beyond the cut-off,
  the LQR again inside: exactly the static controller), ``swing-up`` pumps
  again, ``disarm`` goes idle.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from rwp_twin.control.layout import (
    AFTER_FALL_DISARM,
    AFTER_FALL_SWING_UP,
    CP_A1,
    CP_AFTER_FALL,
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
    CS_BALANCE_START,
    CS_ENERGY_HELD,
    CS_FALLS,
    CS_MODE,
    CS_PREVIOUS_RATE,
    CS_PREVIOUS_THETA,
    CS_SETTLED_FOR,
    CS_TIME,
    CS_TIME_IN_MODE,
    MODE_BALANCE,
    MODE_CATCH,
    MODE_IDLE,
    MODE_SWING_UP,
)
from rwp_twin.control.swing_up import (
    LAW_SIZE,
    LAW_TARGET,
    current_for_excess,
    current_window,
    pendulum_energy,
)
from rwp_twin.plant.friction import friction_torque


@njit(cache=True)
def wrapped(theta: float) -> float:
    """θ [rad] wrapped into (−π, π] (NaN stays NaN); an angle inside is returned as is."""
    if -math.pi < theta <= math.pi or not math.isfinite(theta):
        return theta
    turn = 2.0 * math.pi
    angle = theta - turn * math.floor((theta + math.pi) / turn)
    return angle + turn if angle <= -math.pi else angle


@njit(cache=True)
def modes_reset(p: np.ndarray, state: np.ndarray) -> None:
    """Start in the configured mode; timers at 0; balance not yet begun unless started in it."""
    state[:] = 0.0
    state[CS_BALANCE_START] = math.nan
    enter_mode(state, int(p[CP_START_MODE]))


@njit(cache=True)
def enter_mode(state: np.ndarray, mode: int) -> None:
    """Switch to ``mode`` (MODE_*) now: its timer restarts; balance notes when it began."""
    state[CS_MODE] = mode
    state[CS_TIME_IN_MODE] = 0.0
    state[CS_SETTLED_FOR] = 0.0
    state[CS_ENERGY_HELD] = math.nan
    if mode == MODE_BALANCE:
        state[CS_BALANCE_START] = state[CS_TIME]


@njit(cache=True)
def bias_estimation_allowed(state: np.ndarray) -> bool:
    """Whether the bias estimator may integrate: only in balance (near upright, settled)."""
    return int(state[CS_MODE]) == MODE_BALANCE


@njit(cache=True)
def slab_coordinate(p: np.ndarray, theta: float, theta_dot: float, wheel_speed: float) -> float:
    """z = w·X [rad] of the catching slab (θ already wrapped)."""
    return float(
        p[CP_SLAB_ROW] * theta
        + p[CP_SLAB_ROW + 1] * theta_dot
        + p[CP_SLAB_ROW + 2] * wheel_speed
    )


@njit(cache=True)
def lqr_current(p: np.ndarray, theta: float, theta_dot: float, wheel_speed: float) -> float:
    """−K·X clamped to ±max_current [A], the wheel's term k3·θ̇_r bounded by
    CP_WHEEL_TERM_LIMIT; 0 beyond the tilt cut-off (θ already wrapped).

    With CP_COMPENSATION set, f_r(θ̇_r)/k is added before the clamp: the motor then also
    delivers the bearing's friction torque at the estimated wheel speed, which the
    bearing takes back (the pendulum feels −k·I + f_r, so the LQR's part is what it
    feels), and a Coulomb bearing no longer makes the linear law cycle.
    """
    if abs(theta) > p[CP_TILT_LIMIT]:
        return 0.0
    bound = p[CP_WHEEL_TERM_LIMIT]
    wheel_term = min(max(p[CP_K3] * wheel_speed, -bound), bound)
    current: float = -(p[CP_K1] * theta + p[CP_K2] * theta_dot + wheel_term)
    if p[CP_COMPENSATION] != 0.0:
        current += friction_torque(p, CP_BEARING_LAW, wheel_speed) / p[CP_TORQUE_CONSTANT]
    limit: float = p[CP_MAX_CURRENT]
    return min(max(current, -limit), limit)


def deadbeat_gain(a1: float, b1: float) -> float:
    """The law's gain G [A·s³/rad³] that pumps a held energy error away in one half swing.

    Between two turning points near the orbit through upright θ̇ = 2·√a1·sin(φ/2) over
    φ ∈ [0, 2π] (φ from upright), so ∫θ̇²dt = ∫|θ̇|dφ = 8·√a1 and a held error e changes the
    energy by |b1|·G·e·8·√a1: G = 1/(8·|b1|·√a1) removes it. Twice that and the error
    only flips sign; more, and the swings grow (the law's 0.05 is 4× this on the rig).
    A model error of ±20 % in |b1|·√a1 leaves the half-swing factor within (−0.2, 0.2).
    """
    return 1.0 / (8.0 * abs(b1) * math.sqrt(a1))


@njit(cache=True)
def held_energy(p: np.ndarray, state: np.ndarray, theta: float, theta_dot: float) -> float:
    """E − E* [rad²/s²] as last judged at a turning point or an upright crossing (θ wrapped);
    the first sample in swing-up judges it on the spot."""
    held = state[CS_ENERGY_HELD]
    target = p[CP_LAW + LAW_TARGET]
    previous_theta = state[CS_PREVIOUS_THETA]
    if math.isnan(held) or state[CS_PREVIOUS_RATE] * theta_dot <= 0.0:
        held = pendulum_energy(p[CP_A1], theta, theta_dot) - target
    elif previous_theta * theta < 0.0 and abs(theta) < 0.5 * math.pi:
        held = 0.5 * theta_dot * theta_dot - target
    state[CS_ENERGY_HELD] = held
    state[CS_PREVIOUS_RATE] = theta_dot
    state[CS_PREVIOUS_THETA] = theta
    return float(held)


@njit(cache=True)
def pumping_current(
    p: np.ndarray, state: np.ndarray, theta: float, theta_dot: float, wheel_speed: float
) -> float:
    """The swing-up law's current [A] on the held energy, within the drive's window."""
    low, high = current_window(
        p[CP_MAX_CURRENT],
        p[CP_MAX_VOLTAGE],
        p[CP_RESISTANCE],
        p[CP_TORQUE_CONSTANT],
        wheel_speed,
    )
    excess = held_energy(p, state, theta, theta_dot)
    law = p[CP_LAW : CP_LAW + LAW_SIZE]
    return current_for_excess(law, excess, p[CP_B2], theta_dot, wheel_speed, low, high)


@njit(cache=True)
def _next_mode(p: np.ndarray, state: np.ndarray, theta: float, z: float) -> int:
    """The mode after this sample's transitions (θ wrapped, z the slab coordinate)."""
    mode = int(state[CS_MODE])
    reach = p[CP_SLAB_REACH]
    upright = abs(theta) <= p[CP_TILT_LIMIT]
    if mode == MODE_SWING_UP:
        if upright and abs(z) < p[CP_CATCH_ENTER] * reach:
            return MODE_CATCH
        return mode
    if mode != MODE_CATCH and mode != MODE_BALANCE:
        return mode
    if not upright:
        state[CS_FALLS] += 1.0
        policy = int(p[CP_AFTER_FALL])
        if policy == AFTER_FALL_SWING_UP:
            return MODE_SWING_UP
        if policy == AFTER_FALL_DISARM:
            return MODE_IDLE
        return mode  # AFTER_FALL_STAY: the static controller's 0 A beyond the cut-off
    if mode == MODE_CATCH:
        if abs(z) > p[CP_CATCH_EXIT] * reach:
            return MODE_SWING_UP
        if state[CS_SETTLED_FOR] >= p[CP_SETTLE_TIME]:
            return MODE_BALANCE
    return mode


@njit(cache=True)
def mode_step(p: np.ndarray, state: np.ndarray, estimate: np.ndarray, dt: float) -> float:
    """Advance the mode machine by ``dt`` [s] on ``estimate`` = (θ̂, θ̇̂, θ̇_r̂, …); the command [A].

    A non-finite estimate commands 0 A and changes no mode (a dropped sample).
    """
    if math.isfinite(dt) and dt > 0.0:
        state[CS_TIME] += dt
        state[CS_TIME_IN_MODE] += dt
    theta, theta_dot, wheel_speed = wrapped(estimate[0]), estimate[1], estimate[2]
    if not (math.isfinite(theta) and math.isfinite(theta_dot) and math.isfinite(wheel_speed)):
        return 0.0
    mode = int(state[CS_MODE])
    if mode == MODE_CATCH and math.isfinite(dt) and dt > 0.0:
        inside = abs(theta) <= p[CP_SETTLE_BAND]
        state[CS_SETTLED_FOR] = state[CS_SETTLED_FOR] + dt if inside else 0.0
    following = _next_mode(p, state, theta, slab_coordinate(p, theta, theta_dot, wheel_speed))
    if following != mode:
        enter_mode(state, following)
    if following == MODE_SWING_UP:
        return pumping_current(p, state, theta, theta_dot, wheel_speed)
    if following == MODE_CATCH or following == MODE_BALANCE:
        return lqr_current(p, theta, theta_dot, wheel_speed)
    return 0.0

