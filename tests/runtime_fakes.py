"""Small stand-ins for the runtime tests: a scripted backend and an event sink."""

from __future__ import annotations

import math
from typing import Any

from rwp_twin.runtime.backend import Measurement


class ScriptedBackend:
    """A Backend whose measurements the test sets, and which logs every command it gets."""

    name = "scripted"

    def __init__(self) -> None:
        self.measurement: Measurement | None = None
        self.calls: list[tuple[str, float]] = []
        self.armed = False
        self.current = 0.0
        self.fail_on_apply = False

    def set(self, timestamp: float, theta: float = 0.0, wheel_angle: float = 0.0, **kw: Any):
        """The measurement the next ``latest`` returns."""
        self.measurement = Measurement(timestamp, theta, wheel_angle, **kw)

    def poll(self, now: float) -> None:
        self.calls.append(("poll", now))

    def latest(self) -> Measurement | None:
        return self.measurement

    def apply_current(self, current: float) -> None:
        self.calls.append(("apply_current", current))
        if self.fail_on_apply:
            raise OSError("bus gone")
        self.current = current if self.armed else 0.0

    def arm(self) -> None:
        self.calls.append(("arm", math.nan))
        self.armed = True

    def disarm(self) -> None:
        self.calls.append(("disarm", math.nan))
        self.armed = False
        self.current = 0.0

    def close(self) -> None:
        self.calls.append(("close", math.nan))
        self.armed = False
        self.current = 0.0

    def describe(self) -> dict[str, Any]:
        return {"backend": self.name}

    def commands(self) -> list[float]:
        """The currents commanded so far."""
        return [v for call, v in self.calls if call == "apply_current"]


class EventLog:
    """An ``emit`` callable that keeps what it was given."""

    def __init__(self) -> None:
        self.events: list[dict[str, Any]] = []

    def __call__(self, kind: str, what: str, reason: str, **details: Any) -> None:
        self.events.append({"kind": kind, "what": what, "reason": reason, **details})

    def of(self, kind: str) -> list[dict[str, Any]]:
        """Events of one kind."""
        return [e for e in self.events if e["kind"] == kind]
