"""Compiled sensor model: two encoders with bias, Gaussian noise, quantisation and delay.

One sample of the sensors, from the plant state x = (θ_r, θ, θ̇_r, θ̇, I)::

    y_θ   = Q(θ + δ + σ·n₁, cpr_p)      pendulum encoder [rad]
    y_θr  = Q(θ_r + σ·n₂, cpr_w)        motor encoder, relative to the pendulum [rad]
    Q(a, cpr) = 2π/cpr · round(a·cpr/2π)   (Q = identity for cpr = 0)

δ is a constant mounting offset of the pendulum encoder, n₁, n₂ independent
standard normal numbers. The noise enters before the quantiser (jitter of the
shaft against the code wheel), so with noise a reading dithers between
neighbouring counts. Rounding to the nearest count assumes the encoder zero
sits mid-count; any other offset is part of δ.

Delay: readings go into a ring of ``delay + 1`` slots, each with the time it
was taken; the loop reads the oldest slot, i.e. the reading taken ``delay``
samples ago, and its time stamps the measurement.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from rwp_twin.plant.noise import standard_normal_pair

SP_BIAS, SP_NOISE_STD, SP_PENDULUM_CPR, SP_WHEEL_CPR = range(4)
"""Indices of the sensor parameter vector: δ [rad], σ [rad], counts per revolution."""
SENSOR_PARAM_SIZE = 4
R_THETA, R_WHEEL, R_TIME = range(3)
"""Columns of a delay-ring slot: y_θ [rad], y_θr [rad], when the reading was taken [s]."""
READING_SIZE = 3


def sensor_params(bias: float, noise_std: float, pendulum_cpr: int, wheel_cpr: int) -> np.ndarray:
    """The sensor parameter vector; raises ValueError naming a bad argument."""
    if not math.isfinite(bias):
        raise ValueError(f"sensor bias must be finite, got {bias!r}")
    if not (math.isfinite(noise_std) and noise_std >= 0):
        raise ValueError(f"sensor noise_std must be finite and >= 0, got {noise_std!r}")
    for name, cpr in (("pendulum_cpr", pendulum_cpr), ("wheel_cpr", wheel_cpr)):
        if isinstance(cpr, bool) or int(cpr) != cpr or cpr < 0:
            raise ValueError(f"sensor {name} must be a whole number >= 0, got {cpr!r}")
    return np.array([bias, noise_std, pendulum_cpr, wheel_cpr], dtype=np.float64)


def new_delay_ring(delay_samples: int) -> tuple[np.ndarray, np.ndarray]:
    """(ring of shape (delay + 1, 3), head index array of one int64) for a measurement delay.

    Each slot is one reading (y_θ [rad], y_θr [rad], the time it was taken [s]).
    """
    if isinstance(delay_samples, bool) or int(delay_samples) != delay_samples or delay_samples < 0:
        raise ValueError(f"delay_samples must be a whole number >= 0, got {delay_samples!r}")
    return np.zeros((int(delay_samples) + 1, READING_SIZE)), np.zeros(1, dtype=np.int64)


@njit(cache=True)
def quantize(angle: float, cpr: float) -> float:
    """``angle`` [rad] rounded to the nearest of ``cpr`` counts per revolution (0 = ideal)."""
    if cpr <= 0.0:
        return angle
    step = 2.0 * math.pi / cpr
    return step * math.floor(angle / step + 0.5)


@njit(cache=True)
def sense(s: np.ndarray, x: np.ndarray, rng: np.ndarray) -> tuple[float, float]:
    """One reading (y_θ, y_θr) [rad] of the plant state ``x``; draws noise only if σ > 0."""
    theta = x[1] + s[SP_BIAS]
    wheel = x[0]
    sigma = s[SP_NOISE_STD]
    if sigma > 0.0:
        n1, n2 = standard_normal_pair(rng)
        theta += sigma * n1
        wheel += sigma * n2
    return quantize(theta, s[SP_PENDULUM_CPR]), quantize(wheel, s[SP_WHEEL_CPR])


@njit(cache=True)
def ring_push(
    ring: np.ndarray, head: np.ndarray, y_theta: float, y_wheel: float, taken: float
) -> None:
    """Store the newest reading, taken at time ``taken`` [s], in the delay ring."""
    head[0] = (head[0] + 1) % ring.shape[0]
    ring[head[0], R_THETA] = y_theta
    ring[head[0], R_WHEEL] = y_wheel
    ring[head[0], R_TIME] = taken


@njit(cache=True)
def ring_fill(
    ring: np.ndarray, head: np.ndarray, y_theta: float, y_wheel: float, taken: float
) -> None:
    """Fill every slot with one reading (at reset: the sensor has seen nothing else).

    Every slot gets the same time, so the loop knows them for one reading and
    holds (integrates nothing) until a new one comes out of the delay line.
    """
    head[0] = 0
    ring[:, R_THETA] = y_theta
    ring[:, R_WHEEL] = y_wheel
    ring[:, R_TIME] = taken


@njit(cache=True)
def ring_oldest(ring: np.ndarray, head: np.ndarray) -> tuple[float, float, float]:
    """The reading taken ``len(ring) − 1`` samples ago: (y_θ [rad], y_θr [rad], time [s])."""
    i = (head[0] + 1) % ring.shape[0]
    return ring[i, R_THETA], ring[i, R_WHEEL], ring[i, R_TIME]
