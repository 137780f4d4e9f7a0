"""Where the measured tilt may be while current flows: the supervisor's pendulum envelope.

Balancing allows a band around upright (the tilt cut-off), an identification
experiment a band around hanging, swing-up the full circle. An encoder that counts
whole turns (the pendulum swung over the top) is judged by where the pendulum is,
not by how many times it went round: the centre is wrapped into (−π, π] when the
band is made, and the test wraps θ first, then the difference, then wraps again.
``math.remainder`` is exact, so each wrap loses nothing, and the one subtraction is
of two numbers within ±π (its error is at most half an ulp of 2π, ≈ 4.4e-16 rad),
whatever the magnitude of θ or of the centre given. Subtracting first would not do:
θ − 1e300 rounds to −1e300 for every θ, and the band test would be a constant.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


def wrap_angle(angle: float) -> float:
    """``angle`` [rad] wrapped into (−π, π]."""
    wrapped = math.remainder(angle, 2.0 * math.pi)
    return math.pi if wrapped == -math.pi else wrapped


def angle_between(theta: float, centre: float) -> float:
    """θ − centre [rad] wrapped into (−π, π], without the round-off of subtracting first:
    wrap θ, subtract the wrapped centre (both within ±π), wrap again (module docstring)."""
    return wrap_angle(wrap_angle(theta) - wrap_angle(centre))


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
        if not (isinstance(self.centre, int | float) and math.isfinite(self.centre)):
            raise ValueError(f"tilt band centre must be a finite angle, got {self.centre!r}")
        # Wrapped once here: the band's test and its description then see one angle.
        object.__setattr__(self, "centre", wrap_angle(float(self.centre)))
        width = self.half_width
        if width is not None and not (math.isfinite(width) and 0.0 < width <= math.pi):
            raise ValueError(f"tilt band half-width must be in (0, π] rad or None, got {width!r}")

    def contains(self, theta: float) -> bool:
        """Whether a measured tilt θ [rad] is inside (NaN never is)."""
        if not math.isfinite(theta):
            return False
        if self.half_width is None:
            return True
        return abs(angle_between(theta, self.centre)) <= self.half_width

    def describe(self) -> str:
        """The band in words, for events and errors."""
        if self.half_width is None:
            return f"{self.name}: any tilt"
        if self.centre == 0.0:
            return f"{self.name}: ±{self.half_width:g} rad"
        return f"{self.name}: {self.centre:+.3f} ± {self.half_width:g} rad"
