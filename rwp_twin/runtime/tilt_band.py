"""Where the measured tilt may be while current flows: the supervisor's pendulum envelope.

Balancing allows a band around upright (the tilt cut-off), an identification
experiment a band around hanging, swing-up the full circle. The angle is compared
after wrapping θ − centre into (−π, π], so an encoder that counts whole turns
(the pendulum swung over the top) is judged by where the pendulum is, not by how
many times it went round.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


def wrap_angle(angle: float) -> float:
    """``angle`` [rad] wrapped into (−π, π]."""
    wrapped = math.remainder(angle, 2.0 * math.pi)
    return math.pi if wrapped == -math.pi else wrapped


@dataclass(frozen=True)
class TiltBand:
    """|wrap(θ − centre)| ≤ half_width [rad]; ``half_width`` None allows every angle."""

    centre: float = 0.0
    """Middle of the band [rad] (0: upright, π: hanging)."""
    half_width: float | None = 0.3
    """Largest allowed distance from ``centre`` [rad]; None: the full circle."""
    name: str = "balance"
    """What the band is for, as the safety events say it."""

    def __post_init__(self) -> None:
        if not math.isfinite(self.centre):
            raise ValueError(f"tilt band centre must be finite, got {self.centre!r}")
        width = self.half_width
        if width is not None and not (math.isfinite(width) and 0.0 < width <= math.pi):
            raise ValueError(f"tilt band half-width must be in (0, π] rad or None, got {width!r}")

    def contains(self, theta: float) -> bool:
        """Whether a measured tilt θ [rad] is inside (NaN never is)."""
        if not math.isfinite(theta):
            return False
        if self.half_width is None:
            return True
        return abs(wrap_angle(theta - self.centre)) <= self.half_width

    def describe(self) -> str:
        """The band in words, for events and errors."""
        if self.half_width is None:
            return f"{self.name}: any tilt"
        if self.centre == 0.0:
            return f"{self.name}: ±{self.half_width:g} rad"
        return f"{self.name}: {self.centre:+.3f} ± {self.half_width:g} rad"
