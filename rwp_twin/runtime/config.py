"""How a loop runs: its rate, duration, scheduling, safety limits and client policy."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

from rwp_twin.errors import UserError
from rwp_twin.experiments.profile import ExperimentSpec
from rwp_twin.runtime.scheduler import DEFAULT_SPIN, validate_rate
from rwp_twin.runtime.supervisor import SafetyLimits

CLIENT_POLICIES = ("keep-balancing", "disarm", "shutdown")
"""What a loop does once every client that attached has gone."""
MAX_RING_SECONDS = 600.0
"""Most telemetry a loop keeps in shared memory [s] (at 2 kHz, 1.2 M rows)."""
MAX_CLIENT_TIMEOUT = 3600.0
"""Longest grace a loop gives its departed clients [s]."""


def check_experiment_timing(spec: ExperimentSpec, rate: float) -> None:
    """ValueError unless the loop at ``rate`` [Hz] can play ``spec``: a chirp's end frequency
    at most the Nyquist frequency rate/2, a step or push at least one period long (a
    shorter one is skipped by the sampling and the profile is not the one asked for)."""
    nyquist, period = rate / 2.0, 1.0 / rate
    if spec.kind == "chirp" and spec.f1 > nyquist:
        raise UserError(
            f"experiment f1: {spec.f1:.6g} Hz is above the loop's Nyquist frequency "
            f"{nyquist:g} Hz (rate {rate:g} Hz)"
        )
    for name in ("step_time", "push_time"):
        if getattr(spec, name) < period:
            raise UserError(
                f"experiment {name}: {getattr(spec, name):.6g} s is shorter than the loop "
                f"period {period:g} s (rate {rate:g} Hz)"
            )


@dataclass(frozen=True)
class LoopConfig:
    """How the loop runs (fixed for its life)."""

    rate: float = 1000.0
    """Tick rate [Hz], 100–2000."""
    duration: float | None = None
    """Stop after this long [s]; None runs until told to stop."""
    rt_priority: int = 50
    """SCHED_FIFO priority to ask for (1–99); 0 does not ask."""
    cpu: int | None = None
    """Pin the loop to this CPU; None lets the OS choose."""
    spin: float = DEFAULT_SPIN
    """Busy-wait before each deadline [s]."""
    limits: SafetyLimits | None = None
    """Safety limits; None: defaults with the motor's current limit."""
    ring_seconds: float = 20.0
    """Telemetry kept in shared memory [s]."""
    on_clients_gone: str = "keep-balancing"
    """Once clients attached and all left, for ``client_timeout``: keep balancing, disarm
    (and wait for a new client), or shut down (zero current, exit)."""
    client_timeout: float = 2.0
    """Grace time before ``on_clients_gone`` acts [s]."""
    arm: bool = True
    """Arm at the first tick (refused, and recorded, if unsafe)."""
    max_missed_periods: int = 100
    """A sample arriving this many periods or more after the previous one disarms the loop:
    a loop that was stopped (0.1 s at 1 kHz). Shorter stalls are integrated as measured; a
    trip cannot undo a stall, only drop a pendulum that survived it (docs/runtime.md)."""
    status_interval: float | None = None
    """Print a one-line status this often [s] (a TTY's carriage-return line); None: never."""
    experiment: ExperimentSpec | None = None
    """Run this identification experiment's open-loop current in place of the controller's
    command, in its own tilt band, and stop when it ends (:mod:`rwp_twin.runtime.experiment`);
    None: the controller commands."""

    def __post_init__(self) -> None:
        try:
            validate_rate(self.rate)
        except ValueError as exc:
            raise UserError(f"rate: {exc}") from None
        if self.duration is not None and not (math.isfinite(self.duration) and self.duration > 0):
            raise UserError(f"duration must be positive, got {self.duration!r}")
        if not (0 <= self.rt_priority <= 99):
            raise UserError(f"rt_priority must be 0–99, got {self.rt_priority!r}")
        if self.on_clients_gone not in CLIENT_POLICIES:
            raise UserError(
                f"on_clients_gone must be one of {', '.join(CLIENT_POLICIES)}, "
                f"got {self.on_clients_gone!r}"
            )
        missed = self.max_missed_periods
        if isinstance(missed, bool) or not isinstance(missed, int) or missed < 1:
            raise UserError(f"max_missed_periods must be a whole number >= 1, got {missed!r}")
        for name in ("spin", "ring_seconds", "client_timeout"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise UserError(f"{name} must be positive, got {value!r}")
        for name, high in (("spin", self.period), ("ring_seconds", MAX_RING_SECONDS),
                           ("client_timeout", MAX_CLIENT_TIMEOUT)):
            if getattr(self, name) > high:
                raise UserError(f"{name}: {getattr(self, name):.6g} s is above {high:g} s")
        if self.experiment is not None:
            check_experiment_timing(self.experiment, self.rate)

    @property
    def period(self) -> float:
        """Tick period [s]."""
        return 1.0 / self.rate

    def to_dict(self) -> dict[str, Any]:
        """Plain data; :meth:`from_dict` reads it back."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> LoopConfig:
        """A config from :meth:`to_dict` data."""
        values = dict(data)
        if isinstance(values.get("limits"), dict):
            values["limits"] = SafetyLimits(**values["limits"])
        if isinstance(values.get("experiment"), dict):
            values["experiment"] = ExperimentSpec.from_dict(values["experiment"])
        return cls(**values)
