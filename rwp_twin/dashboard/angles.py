"""Angles as a person reads them: the pendulum's tilt wrapped into (−π, π].

The loop keeps θ unwrapped (an encoder counts turns: after two swing-ups a balanced
pendulum reads 4π, 12π …), which is right for the estimators and wrong on a chart or
a map, where a balanced pendulum must sit at 0. The wheel angle stays unwrapped where
it is shown: its turns are the point.
"""

from __future__ import annotations

import math

import numpy as np


def wrapped(theta: float) -> float:
    """``theta`` [rad] wrapped into (−π, π] (NaN stays NaN)."""
    if not math.isfinite(theta):
        return theta
    value = math.remainder(theta, 2.0 * math.pi)
    return math.pi if value == -math.pi else value


def wrapped_series(theta: np.ndarray) -> np.ndarray:
    """``theta`` [rad] wrapped into (−π, π], with NaN where consecutive samples jump
    across ±π, so that a chart breaks the line there instead of drawing a 2π stroke."""
    values = np.asarray(theta, dtype=float)
    out = np.remainder(values + math.pi, 2.0 * math.pi) - math.pi
    out[out == -math.pi] = math.pi  # remainder gives [−π, π): −π is the same angle as π
    if len(out) > 1:
        jumps = np.abs(np.diff(out)) > math.pi
        out[1:][jumps] = math.nan
    return out
