"""The loop's event history, in constant memory, with safety events kept apart.

Every event goes to the recording and the telemetry (``TelemetryWriter.event``);
this is what the loop itself remembers for ``status`` and the end-of-run
summary. Commands are cheap for a client to send by the thousand, so they
must never push a tilt cut-off or a fault out of memory: command and status
events live in one bounded ring, safety and fault events in another. The
safety history keeps its first :data:`SAFETY_FIRST` events (the first trip is
usually the cause of the rest) and its newest :data:`SAFETY_RECENT`, and counts
what it had to drop between them.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator
from typing import Any

SAFETY_KINDS = ("safety", "fault")
"""Event kinds of the safety history."""
OTHER_KEPT = 1000
"""Command, tunables and status events remembered (the newest)."""
SAFETY_FIRST = 100
"""Safety events remembered from the start of the run."""
SAFETY_RECENT = 900
"""Safety events remembered from the end of the run."""


class EventLog:
    """Bounded event history: every kind but safety/fault in one ring, those in their own."""

    def __init__(self) -> None:
        self._other: deque[dict[str, Any]] = deque(maxlen=OTHER_KEPT)
        self._first: list[dict[str, Any]] = []
        self._recent: deque[dict[str, Any]] = deque(maxlen=SAFETY_RECENT)
        self.safety_count = 0
        """Safety and fault events so far, kept or not."""

    def add(self, record: dict[str, Any]) -> None:
        """Remember one event (a dict with at least ``kind``)."""
        if record["kind"] not in SAFETY_KINDS:
            self._other.append(record)
            return
        self.safety_count += 1
        if len(self._first) < SAFETY_FIRST:
            self._first.append(record)
        else:
            self._recent.append(record)

    def safety(self) -> list[dict[str, Any]]:
        """The safety and fault events kept, oldest first."""
        return [*self._first, *self._recent]

    @property
    def safety_dropped(self) -> int:
        """Safety events forgotten between the first and the newest kept ones."""
        return self.safety_count - len(self._first) - len(self._recent)

    def recent(self) -> list[dict[str, Any]]:
        """The newest events of every other kind, oldest first."""
        return list(self._other)

    def __iter__(self) -> Iterator[dict[str, Any]]:
        """Every event kept, in tick order."""
        return iter(sorted([*self._other, *self.safety()], key=lambda e: e["tick"]))
