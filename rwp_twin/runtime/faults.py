"""Fault injection through the backend interface, for tests and for ``rwp-twin run --inject``.

:class:`FaultInjector` wraps any :class:`~rwp_twin.runtime.backend.Backend`
and passes every call through until a fault is switched on, either by a call
(tests) or at a scheduled loop time (``--inject freeze@2.0``):

- ``freeze``: the backend keeps returning the last measurement, timestamp and
  all, as a sensor whose frames stopped arriving would;
- ``backend-error``: ``poll`` raises, as a driver that lost its bus would.

It also keeps a log of the commands the supervisor sent, so a test can check
what reached the "hardware".
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

from rwp_twin.errors import UserError
from rwp_twin.runtime.backend import Backend, Measurement

FAULTS = ("freeze", "backend-error")


class InjectedFault(RuntimeError):  # noqa: N818 - the name says what it is
    """The exception ``backend-error`` raises."""


def parse_injection(text: str) -> tuple[str, float]:
    """``FAULT@T`` (e.g. ``freeze@2.0``) → (fault, loop time [s]); UserError if malformed."""
    fault, sep, when = text.partition("@")
    try:
        at = float(when) if sep else math.nan
    except ValueError:
        at = math.nan
    if fault not in FAULTS or not (math.isfinite(at) and at >= 0):
        raise UserError(
            f"--inject: expected FAULT@SECONDS with FAULT one of {', '.join(FAULTS)}, got {text!r}"
        )
    return fault, at


class FaultInjector:
    """A backend wrapper that injects faults; see the module docstring."""

    def __init__(self, backend: Backend, schedule: list[tuple[str, float]] | None = None) -> None:
        self.inner = backend
        self.name = backend.name
        self.schedule = sorted(schedule or [], key=lambda item: item[1])
        self._planned = list(self.schedule)
        self.frozen: Measurement | None = None
        self.failing = False
        self.commands: deque[tuple[str, float]] = deque(maxlen=100_000)
        """(call, value) for apply_current, arm, disarm and close, oldest first."""
        self._origin: float | None = None

    def freeze(self) -> None:
        """From now on, return the current measurement for ever."""
        self.frozen = self.inner.latest()

    def fail(self) -> None:
        """From now on, raise :class:`InjectedFault` in ``poll``."""
        self.failing = True

    def poll(self, now: float) -> None:
        """Pass through, after switching on the faults that are due."""
        if self._origin is None:
            self._origin = now
        while self.schedule and now - self._origin >= self.schedule[0][1]:
            fault, _ = self.schedule.pop(0)
            if fault == "freeze":
                self.freeze()
            else:
                self.fail()
        if self.failing:
            raise InjectedFault("injected backend error: the driver stopped answering")
        self.inner.poll(now)

    def latest(self) -> Measurement | None:
        """The inner backend's measurement, or the frozen one."""
        return self.frozen if self.frozen is not None else self.inner.latest()

    def apply_current(self, current: float) -> None:
        """Log and pass through."""
        self.commands.append(("apply_current", current))
        self.inner.apply_current(current)

    def arm(self) -> None:
        """Log and pass through."""
        self.commands.append(("arm", math.nan))
        self.inner.arm()

    def disarm(self) -> None:
        """Log and pass through."""
        self.commands.append(("disarm", math.nan))
        self.inner.disarm()

    def close(self) -> None:
        """Log and pass through."""
        self.commands.append(("close", math.nan))
        self.inner.close()

    def describe(self) -> dict[str, Any]:
        """The inner description plus the injection schedule."""
        return {**self.inner.describe(), "injected": [list(item) for item in self._planned]}

    def __getattr__(self, name: str) -> Any:
        # Simulation controls (reset, kick, …) and warm_up pass straight through.
        return getattr(self.inner, name)
