"""The dashboard's view of the loop's telemetry: one window of recent samples.

The runtime's ring (live) and a recording (replay) are both turned into a
:class:`TelemetryWindow`, so the scene and the plots have a single input.
Every array is 1-D, one entry per loop tick, oldest first, SI units. Channels
a backend cannot know are ``None``: the true state exists only for the
simulated plant.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields

import numpy as np

OPTIONAL_CHANNELS = (
    "theta", "theta_dot", "wheel_angle", "wheel_speed", "bias_injected", "current_measured",
    "controller_mode", "energy", "theta_accelerometers",
)
"""Channels that only some backends have."""


@dataclass(frozen=True)
class TelemetryWindow:
    """Samples of the last few seconds of the loop (arrays of equal length)."""

    tick: np.ndarray
    """Loop tick index (int64); keeps decimation aligned from frame to frame."""
    t: np.ndarray
    """Loop time [s]."""
    theta_measured: np.ndarray
    """y: pendulum encoder angle, with bias, noise and quantisation [rad]."""
    wheel_angle_measured: np.ndarray
    """Motor encoder angle θ_r relative to the pendulum [rad]."""
    theta_hat: np.ndarray
    """Estimated θ [rad]."""
    theta_dot_hat: np.ndarray
    """Estimated θ̇ [rad/s]."""
    wheel_speed_hat: np.ndarray
    """Estimated θ̇_r [rad/s]."""
    bias_hat: np.ndarray
    """Estimated encoder bias d̂ [rad] (0 for estimators without a bias state)."""
    current_command: np.ndarray
    """Current the supervisor let through [A]."""
    lateness: np.ndarray
    """How late each tick started against its absolute schedule [s]."""
    overruns: np.ndarray
    """Cumulative count of ticks that missed their deadline."""
    armed: np.ndarray
    """Whether the supervisor was armed at each tick (bool)."""
    theta: np.ndarray | None = None
    """True θ [rad] (simulated plant only)."""
    theta_dot: np.ndarray | None = None
    """True θ̇ [rad/s] (simulated plant only)."""
    wheel_angle: np.ndarray | None = None
    """True θ_r [rad] (simulated plant only)."""
    wheel_speed: np.ndarray | None = None
    """True θ̇_r [rad/s] (simulated plant only)."""
    bias_injected: np.ndarray | None = None
    """Injected encoder bias δ [rad] (simulated plant only)."""
    current_measured: np.ndarray | None = None
    """Current the driver reports [A] (CAN rig only)."""
    controller_mode: np.ndarray | None = None
    """Controller mode (0 idle, 1 swing-up, 2 catch, 3 balance); absent in old recordings."""
    energy: np.ndarray | None = None
    """Pendulum energy per J of the estimate [rad²/s²]: 0 on the orbit through upright."""
    theta_accelerometers: np.ndarray | None = None
    """The accelerometers' two-sensor tilt [rad], while the loop measures the pendulum with
    them (docs/accelerometers.md)."""

    def __post_init__(self) -> None:
        n = len(self.t)
        for f in fields(self):
            value = getattr(self, f.name)
            if value is not None and len(value) != n:
                raise ValueError(f"telemetry channel {f.name} has {len(value)} samples, t has {n}")

    def __len__(self) -> int:
        return len(self.t)

    @property
    def optional_channels(self) -> frozenset[str]:
        """Names of the optional channels present."""
        return frozenset(name for name in OPTIONAL_CHANNELS if getattr(self, name) is not None)

    @property
    def has_truth(self) -> bool:
        """Whether the true state is known (simulated plant)."""
        return self.theta is not None

    def last(self, name: str) -> float:
        """Newest value of channel ``name``."""
        return float(getattr(self, name)[-1])

    def since(self, start_time: float) -> TelemetryWindow:
        """The samples with t ≥ ``start_time``."""
        first = int(np.searchsorted(self.t, start_time, side="left"))
        return self.slice(first, len(self))

    def slice(self, start: int, stop: int) -> TelemetryWindow:
        """Samples ``start:stop``."""
        values = {
            f.name: (None if getattr(self, f.name) is None else getattr(self, f.name)[start:stop])
            for f in fields(self)
        }
        return TelemetryWindow(**values)


def decimation_indices(tick: np.ndarray, max_points: int) -> np.ndarray:
    """Indices of about ``max_points`` samples: ticks divisible by one stride, and the newest.

    Choosing samples by tick number rather than by position keeps the same
    samples from one frame to the next, so a scrolling trace does not shimmer;
    the newest sample is always kept so the trace reaches "now".
    """
    n = len(tick)
    if n <= max_points:
        return np.arange(n)
    stride = math.ceil(n / max_points)
    indices = np.flatnonzero(tick % stride == 0)
    if len(indices) == 0 or indices[-1] != n - 1:
        indices = np.append(indices, n - 1)
    return indices


def bucket_max(values: np.ndarray, indices: np.ndarray) -> np.ndarray:
    """Max of ``values`` over each bucket [indices[i], indices[i+1]) (the last to the end).

    Used for lateness so that a one-tick spike survives decimation.
    """
    if len(indices) == 0:
        return values[:0]
    return np.maximum.reduceat(values, indices)


def centred_difference(t: np.ndarray, y: np.ndarray, baseline: float) -> np.ndarray:
    """A finite-difference derivative of ``y`` over about ``baseline`` seconds, centred.

    dy/dt[k] ≈ (y[k+h] − y[k−h]) / (t[k+h] − t[k−h]) with h ≈ baseline/(2·dt);
    the ends use one-sided differences. A wide baseline averages encoder
    quantisation (q/baseline is the resolution) at the cost of smoothing fast
    changes; it is the reference for velocity errors when no true state exists.
    """
    n = len(t)
    if n < 2:
        return np.zeros(n)
    dt = (t[-1] - t[0]) / (n - 1)
    h = max(1, round(0.5 * baseline / dt)) if dt > 0 else 1
    h = min(h, n - 1)
    hi = np.minimum(np.arange(n) + h, n - 1)
    lo = np.maximum(np.arange(n) - h, 0)
    span = t[hi] - t[lo]
    with np.errstate(divide="ignore", invalid="ignore"):
        rate = (y[hi] - y[lo]) / span
    return np.where(span > 0, rate, 0.0)


_REQUIRED = ("tick", "t", "theta_measured", "wheel_angle_measured", "theta_hat", "theta_dot_hat",
             "wheel_speed_hat", "bias_hat", "current_command", "lateness", "overruns", "armed")


def window_from_columns(columns: Mapping[str, np.ndarray]) -> TelemetryWindow | None:
    """A window from the runtime's telemetry columns (live ring or recording), None if empty.

    Column names are those of :data:`rwp_twin.runtime.telemetry.COLUMN_NAMES`. An
    optional channel that is NaN throughout (the true state on the rig, the
    measured current in simulation) is absent from the window.
    """
    missing = [name for name in _REQUIRED if name not in columns]
    if missing:
        raise ValueError(f"telemetry lacks column {missing[0]!r}")
    if len(columns["t"]) == 0:
        return None
    values: dict[str, np.ndarray | None] = {
        name: np.asarray(columns[name]) for name in _REQUIRED
    }
    values["tick"] = values["tick"].astype(np.int64)
    values["armed"] = values["armed"] > 0.5
    for name in OPTIONAL_CHANNELS:
        channel = columns.get(name)
        values[name] = None if channel is None or np.isnan(channel).all() else np.asarray(channel)
    return TelemetryWindow(**values)
