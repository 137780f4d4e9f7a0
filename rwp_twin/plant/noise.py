"""A small, seedable Gaussian noise source for compiled kernels.

Each simulated plant (and each scenario of a batch) owns its generator state,
a one-element ``uint64`` array, so runs are reproducible from a seed and
independent of numba's global generator and of each other. The generator is
SplitMix64 (Steele, Lea and Flood, 2014); Gaussian pairs come from the
Box–Muller transform, which yields exactly the two numbers one sensor sample
needs (pendulum and wheel encoder).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_GOLDEN_GAMMA = np.uint64(0x9E3779B97F4A7C15)
_MIX_1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX_2 = np.uint64(0x94D049BB133111EB)
# Shift counts must be uint64 too: numba turns uint64 op int64 into float64.
_S30 = np.uint64(30)
_S27 = np.uint64(27)
_S31 = np.uint64(31)
_S11 = np.uint64(11)
_INV_2_53 = 1.0 / 9007199254740992.0


def new_rng_state(seed: int | None = None) -> np.ndarray:
    """A generator state (one-element uint64 array) from ``seed``, or from OS entropy."""
    if seed is None:
        seed = int(np.random.SeedSequence().generate_state(1, np.uint64)[0])
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
        raise ValueError(f"rng seed must be an integer, got {seed!r}")
    return np.array([int(seed) % 2**64], dtype=np.uint64)


@njit(cache=True)
def next_uint64(state: np.ndarray) -> np.uint64:
    """The next 64-bit output of SplitMix64; advances ``state[0]``."""
    state[0] += _GOLDEN_GAMMA
    z = state[0]
    z = (z ^ (z >> _S30)) * _MIX_1
    z = (z ^ (z >> _S27)) * _MIX_2
    return np.uint64(z ^ (z >> _S31))


@njit(cache=True)
def uniform_open(state: np.ndarray) -> float:
    """A uniform number in (0, 1]: 53 random bits, shifted off zero so log() is finite."""
    return (float(next_uint64(state) >> _S11) + 1.0) * _INV_2_53


@njit(cache=True)
def standard_normal_pair(state: np.ndarray) -> tuple[float, float]:
    """Two independent standard normal numbers (Box–Muller)."""
    radius = math.sqrt(-2.0 * math.log(uniform_open(state)))
    angle = 2.0 * math.pi * uniform_open(state)
    return radius * math.cos(angle), radius * math.sin(angle)
