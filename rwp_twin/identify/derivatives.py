"""Smoothed derivatives of quantised angles on uneven time stamps.

The angles are resampled linearly onto a uniform grid at the log's median
step (the logs' steps vary, the derivative filter needs a fixed one), then
differentiated by a Savitzky–Golay filter (a local cubic fitted by least
squares over ``window`` seconds), and the result is interpolated back onto the
log's own times. The window trades the encoders' quantisation (2π/48 rad on
the wheel) against the bandwidth of the motion; 60 ms passes the chirps'
swing (below 5 Hz) with a lag-free (centred) filter.
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict

import numpy as np
from scipy.signal import savgol_filter

DEFAULT_WINDOW = 0.06
"""Savitzky–Golay window [s]."""
POLY_ORDER = 3
GRID_FACTOR = 4
"""Most points of the uniform grid per sample of the log: an even log needs one, the vise
logs' 0.28–0.76 ms steps about 1.5."""
"""Order of the local polynomial: exact for cubics, so θ̈ of a smooth swing is unbiased."""


CACHE_SIZE = 64
"""Signals whose derivatives are kept (a few per log: angle and wheel of the pieces)."""

_cache: OrderedDict[tuple[float, bytes], tuple[np.ndarray, np.ndarray, np.ndarray]] = \
    OrderedDict()


def smoothed_derivatives(
    t: np.ndarray, y: np.ndarray, window: float = DEFAULT_WINDOW
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(y, ẏ, ÿ) smoothed, on the times ``t`` [s]; ``window`` [s] of the local fit.

    The result depends on the samples alone, and `identify --model auto --cross-validate`
    asks for the same logs' derivatives hundreds of times (every fit prepares its logs and
    starts from them): it is kept, keyed by the samples' bytes (a hash of some 0.5 MB, far
    cheaper than the three filters), and each call gets its own copies to change.
    """
    key = (float(window), _digest(t, y))
    kept = _cache.get(key)
    if kept is None:
        kept = _computed(t, y, window)
        _cache[key] = kept
        if len(_cache) > CACHE_SIZE:
            _cache.popitem(last=False)
    else:
        _cache.move_to_end(key)
    return kept[0].copy(), kept[1].copy(), kept[2].copy()


def _digest(t: np.ndarray, y: np.ndarray) -> bytes:
    h = hashlib.blake2b(digest_size=20)
    for a in (t, y):
        a = np.ascontiguousarray(a, dtype=np.float64)
        h.update(len(a).to_bytes(8, "little"))
        h.update(a.tobytes())
    return h.digest()


def _computed(
    t: np.ndarray, y: np.ndarray, window: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    step = float(np.median(np.diff(t)))
    # The grid at the median step over a log with a long gap asked for terabytes (one row
    # 1e8 s late); no grid is finer than needed for GRID_FACTOR points per sample.
    step = max(step, float(t[-1] - t[0]) / (GRID_FACTOR * len(t)))
    grid = np.arange(t[0], t[-1] + 0.5 * step, step)
    resampled = np.interp(grid, t, y)
    longest = len(grid) if len(grid) % 2 else len(grid) - 1
    length = min(max(round(window / step) | 1, POLY_ORDER + 2), longest)
    if length <= POLY_ORDER:
        # Too few samples for a local cubic: plain differences are all there is.
        slope = np.gradient(y, t)
        return y.copy(), slope, np.gradient(slope, t)
    out = []
    for order in range(3):
        smooth = savgol_filter(resampled, length, POLY_ORDER, deriv=order, delta=step,
                               mode="interp")
        out.append(np.interp(t, grid, smooth))
    return out[0], out[1], out[2]
