"""Open-loop current profiles for identification: a pure function of time since the start.

Three kinds, each of amplitude A [A] and length ``duration`` [s]:

- **chirp**: I = A·sin φ(t), the frequency swept from f0 to f1 [Hz] over the
  duration, logarithmically (φ = 2π·f0·T/ln(f1/f0)·((f1/f0)^(t/T) − 1): equal time
  per octave, so the slow end, where the hanging pendulum and the wheel move most,
  is not rushed) or linearly (φ = 2π·(f0·t + (f1 − f0)·t²/(2T))). It starts at 0 A.
- **steps**: levels held ``step_time`` each, alternating in sign (so the wheel's
  speed does not random-walk away) with magnitudes A·{¼, ½, ¾, 1} chosen by a
  deterministic hash of (seed, step index): a PRBS-like sequence that excites the
  model's gain at every level and is the same for the same seed.
- **free-swing**: a doublet push, +A for ``push_time`` then −A for ``push_time``
  (the wheel is left nearly at rest), then 0 A while the pendulum swings freely;
  with ``push_time`` half the hanging pendulum's period the push is resonant.

Whatever the kind, a current that would spin the wheel further out is scaled down
linearly from ``wheel_soft`` to zero at ``wheel_limit`` [rad/s] (as
:mod:`rwp_twin.control.swing_up` does), so the supervisor's wheel-speed trip is not
reached by the experiment; braking the wheel is never scaled. The current is 0
before the start, from ``duration`` on, and for any non-finite input.

:func:`experiment_current` is one compiled scalar function of the packed profile
(:meth:`ExperimentSpec.as_array`), so the loop's tick, a future controller mode and
tests all call the same code.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np
from numba import njit

from rwp_twin.errors import UserError
from rwp_twin.params import MAX_CURRENT

EXPERIMENT_KINDS = ("chirp", "steps", "free-swing")
"""Profile kinds, in the order of the KIND_* codes."""
KIND_CHIRP, KIND_STEPS, KIND_FREE_SWING = range(3)
SWEEPS = ("log", "linear")
"""How a chirp's frequency moves from f0 to f1."""

(P_KIND, P_AMPLITUDE, P_DURATION, P_F0, P_F1, P_LOG_SWEEP, P_STEP_TIME, P_SEED,
 P_PUSH_TIME, P_WHEEL_SOFT, P_WHEEL_LIMIT) = range(11)  # fmt: skip
"""Slots of :meth:`ExperimentSpec.as_array`."""
PROFILE_SIZE = 11

STEP_MAGNITUDES = (0.25, 0.5, 0.75, 1.0)
"""Fractions of the amplitude a step level may take."""
FADE_LIMIT_FRACTION = 0.8
"""Default ``wheel_limit``: this fraction of the supervisor's wheel-speed limit."""
FADE_SOFT_FRACTION = 0.75
"""Default ``wheel_soft``: this fraction of ``wheel_limit``."""
FADE_MAX_FRACTION = 0.9
"""A ``wheel_limit`` is never above this fraction of the supervisor's limit: the fade must
finish before the trip, with room for the wheel's speed to overshoot one tick's worth."""
MAX_SEED = 2**31 - 1
MAX_DURATION = 600.0
"""Longest experiment accepted [s] (and longest step or push time): ten minutes, far beyond
what an identification needs (the default chirp is 10 s) and what a recording holds well."""
MIN_FREQUENCY = 1e-3
"""Lowest chirp frequency accepted [Hz]: one cycle in 17 minutes, longer than any experiment."""
MAX_BAND_CENTRE = 2.0 * math.pi
"""Largest |band_centre| accepted [rad]: one turn either way of upright (the band wraps it
into (−π, π]); a centre beyond is not an angle anyone means."""


@dataclass(frozen=True)
class ExperimentSpec:
    """One identification experiment: profile, length and envelope (SI units)."""

    kind: str = "chirp"
    """chirp, steps or free-swing (module docstring)."""
    amplitude: float = 1.0
    """Largest current commanded [A]."""
    duration: float = 10.0
    """Length of the experiment from the moment current may flow [s]; 0 A from then on."""
    f0: float = 0.3
    """Chirp start frequency [Hz]."""
    f1: float = 5.0
    """Chirp end frequency [Hz]."""
    sweep: str = "log"
    """Chirp sweep: log or linear."""
    step_time: float = 0.5
    """Steps: how long each level is held [s]."""
    seed: int = 0
    """Steps: which level sequence (0 … 2³¹ − 1)."""
    push_time: float = 0.45
    """Free swing: each half of the doublet push [s]."""
    wheel_soft: float | None = None
    """|θ̇_r| [rad/s] from which a current spinning the wheel further out is scaled down;
    None: FADE_SOFT_FRACTION of ``wheel_limit``."""
    wheel_limit: float | None = None
    """|θ̇_r| [rad/s] where that current reaches 0; None: FADE_LIMIT_FRACTION of the
    supervisor's wheel-speed limit (never above FADE_MAX_FRACTION of it)."""
    band_centre: float = math.pi
    """Centre of the pendulum envelope [rad]: π hanging, or where a clamp holds it."""
    band_half_width: float = 1.0
    """Half-width of the pendulum envelope around ``band_centre`` [rad]."""
    clamped: bool = False
    """The pendulum is clamped (a vise) at ``band_centre``: the recording is a clamped run
    for ``rwp-twin identify`` (only the wheel moves), whatever its θ trace looks like."""

    def __post_init__(self) -> None:
        if self.kind not in EXPERIMENT_KINDS:
            raise UserError(
                f"experiment kind must be one of {', '.join(EXPERIMENT_KINDS)}, got {self.kind!r}"
            )
        if self.sweep not in SWEEPS:
            raise UserError(f"chirp sweep must be log or linear, got {self.sweep!r}")
        positive = ("amplitude", "duration", "f0", "f1", "step_time", "push_time")
        for name in positive:
            value = getattr(self, name)
            if not (_is_number(value) and math.isfinite(value) and value > 0):
                raise UserError(f"experiment {name} must be a positive number, got {value!r}")
        bounds = {"amplitude": (MAX_CURRENT, "A"), "duration": (MAX_DURATION, "s"),
                  "step_time": (MAX_DURATION, "s"), "push_time": (MAX_DURATION, "s")}
        for name, (high, unit) in bounds.items():
            if getattr(self, name) > high:
                raise UserError(
                    f"experiment {name}: {getattr(self, name):.6g} {unit} is above {high:g} {unit}"
                )
        if self.f0 < MIN_FREQUENCY:
            raise UserError(
                f"experiment f0: {self.f0:.6g} Hz is below {MIN_FREQUENCY:g} Hz"
            )
        if not self.f1 >= self.f0:
            raise UserError(
                f"chirp f1 ({self.f1:g} Hz) must not be below f0 ({self.f0:g} Hz)"
            )
        for name in ("wheel_soft", "wheel_limit"):
            value = getattr(self, name)
            if value is not None and not (
                _is_number(value) and math.isfinite(value) and value > 0
            ):
                raise UserError(f"experiment {name} must be a positive number, got {value!r}")
        if (
            self.wheel_soft is not None
            and self.wheel_limit is not None
            and not self.wheel_limit > self.wheel_soft
        ):
            raise UserError(
                f"experiment wheel_limit ({self.wheel_limit:g} rad/s) must exceed wheel_soft "
                f"({self.wheel_soft:g} rad/s)"
            )
        seed = self.seed
        if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= MAX_SEED:
            raise UserError(f"experiment seed must be a whole number 0…{MAX_SEED}, got {seed!r}")
        if not isinstance(self.clamped, bool):
            raise UserError(f"experiment clamped must be true or false, got {self.clamped!r}")
        centre = self.band_centre
        if not (_is_number(centre) and math.isfinite(centre) and abs(centre) <= MAX_BAND_CENTRE):
            raise UserError(
                f"experiment band_centre must be an angle within ±2π rad, got {centre!r}"
            )
        width = self.band_half_width
        if not (_is_number(width) and math.isfinite(width) and 0 < width <= math.pi):
            raise UserError(f"experiment band_half_width must be in (0, π] rad, got {width!r}")

    def fade(self, wheel_speed_limit: float) -> tuple[float, float]:
        """(wheel_soft, wheel_limit) [rad/s] in force under a supervisor whose wheel-speed
        trip is at ``wheel_speed_limit`` [rad/s]: the fade always ends below the trip."""
        most = FADE_MAX_FRACTION * wheel_speed_limit
        limit = self.wheel_limit if self.wheel_limit is not None else (
            FADE_LIMIT_FRACTION * wheel_speed_limit
        )
        limit = min(limit, most)
        soft = self.wheel_soft if self.wheel_soft is not None else FADE_SOFT_FRACTION * limit
        if not soft < limit:
            soft = FADE_SOFT_FRACTION * limit
        return soft, limit

    def as_array(self, wheel_speed_limit: float) -> np.ndarray:
        """The packed profile for :func:`experiment_current` under a supervisor whose
        wheel-speed trip is ``wheel_speed_limit`` [rad/s]."""
        soft, limit = self.fade(wheel_speed_limit)
        p = np.zeros(PROFILE_SIZE)
        p[P_KIND] = EXPERIMENT_KINDS.index(self.kind)
        p[P_AMPLITUDE] = self.amplitude
        p[P_DURATION] = self.duration
        p[P_F0] = self.f0
        p[P_F1] = self.f1
        p[P_LOG_SWEEP] = 1.0 if self.sweep == "log" else 0.0
        p[P_STEP_TIME] = self.step_time
        p[P_SEED] = self.seed
        p[P_PUSH_TIME] = self.push_time
        p[P_WHEEL_SOFT] = soft
        p[P_WHEEL_LIMIT] = limit
        return p

    def to_dict(self) -> dict[str, Any]:
        """Plain data; :meth:`from_dict` reads it back."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ExperimentSpec:
        """A spec from :meth:`to_dict` data; an unknown key is a ValueError naming it."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise UserError(f"experiment: unknown key {unknown[0]!r}")
        return cls(**data)


def _is_number(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


@njit(cache=True)
def _step_level(seed: int, index: int) -> float:
    """The signed fraction of the amplitude held during step ``index`` (0, 1, …)."""
    # Knuth's multiplicative hash of (seed, index), masked to 32 bits: the same in
    # compiled int64 arithmetic (which wraps) and in Python's integers.
    mixed = ((index + 1) * 2654435761 + seed * 40503 + (index >> 3) * 97) & 0xFFFFFFFF
    magnitude = STEP_MAGNITUDES[(mixed >> 13) & 3]
    return magnitude if index % 2 == 0 else -magnitude


@njit(cache=True)
def profile_current(profile: np.ndarray, elapsed: float) -> float:
    """The profile's current [A] at ``elapsed`` [s] since the start, before the wheel fade."""
    if not math.isfinite(elapsed) or elapsed < 0.0 or elapsed >= profile[P_DURATION]:
        return 0.0
    amplitude = float(profile[P_AMPLITUDE])
    kind = int(profile[P_KIND])
    if kind == KIND_CHIRP:
        f0, f1, length = float(profile[P_F0]), float(profile[P_F1]), float(profile[P_DURATION])
        if profile[P_LOG_SWEEP] > 0.5 and f1 > f0:
            ratio = math.log(f1 / f0)
            phase = 2.0 * math.pi * f0 * length / ratio * (math.exp(ratio * elapsed / length) - 1.0)
        else:
            phase = 2.0 * math.pi * (f0 * elapsed + (f1 - f0) * elapsed * elapsed / (2.0 * length))
        return amplitude * math.sin(phase)
    if kind == KIND_STEPS:
        index = int(elapsed / profile[P_STEP_TIME])
        return amplitude * _step_level(int(profile[P_SEED]), index)
    push = float(profile[P_PUSH_TIME])
    if elapsed < push:
        return amplitude
    if elapsed < 2.0 * push:
        return -amplitude
    return 0.0


@njit(cache=True)
def experiment_current(profile: np.ndarray, elapsed: float, wheel_speed: float) -> float:
    """The current [A] to command at ``elapsed`` [s] with the wheel at ``wheel_speed`` [rad/s]:
    :func:`profile_current` with the wheel fade (module docstring). 0 on a non-finite speed."""
    if not math.isfinite(wheel_speed):
        return 0.0
    current = profile_current(profile, elapsed)
    # b2 > 0: a current of the wheel speed's sign spins the wheel further out.
    if current * wheel_speed > 0.0:
        speed = abs(wheel_speed)
        soft, limit = profile[P_WHEEL_SOFT], profile[P_WHEEL_LIMIT]
        if speed >= limit:
            return 0.0
        if speed > soft:
            current *= (limit - speed) / (limit - soft)
    return current
