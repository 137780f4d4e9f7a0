"""The loop's telemetry: one row per tick and a log of events, in shared memory.

Layout of one segment (all little-endian, native alignment)::

    header   4096 bytes: int64/float64 fields (below) and the column schema as JSON
    rows     capacity × columns float64, a ring indexed by tick count
    events   slots × slot_size bytes, a ring of JSON records (int64 length + UTF-8)

There is exactly one writer (the loop). It stores row ``n`` in slot
``n % capacity`` and only then publishes ``head = n + 1``. A reader never
blocks it and never takes a lock: it reads ``head``, copies the rows it wants,
reads ``head`` again, and keeps only rows the writer cannot have touched in
between (index > head_after − capacity; the writer may be filling slot
``head_after % capacity`` at that moment). The event ring works the same way.
On x86-64 stores become visible in program order, which is all this needs.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from rwp_twin.runtime.shm import SharedSegment

MAGIC = 0x52575054574E31  # "RWPTWN1"
LAYOUT_VERSION = 1
HEADER_BYTES = 4096
_SCHEMA_OFFSET = 256
H_MAGIC, H_VERSION, H_COLUMNS, H_CAPACITY, H_EVENT_SLOTS, H_EVENT_SIZE = range(6)
H_HEAD, H_EVENT_HEAD, H_STATE, H_PID, H_SCHEMA_LEN = range(6, 11)
F_RATE, F_HEARTBEAT = 16, 17
"""Float header fields: loop rate [Hz], clock time of the newest row [s]."""

STATE_STARTING, STATE_RUNNING, STATE_STOPPED, STATE_FAULTED = range(4)
STATE_NAMES = ("starting", "running", "stopped", "faulted")


@dataclass(frozen=True)
class Column:
    """One telemetry channel."""

    name: str
    unit: str
    description: str


TELEMETRY_COLUMNS: tuple[Column, ...] = (
    Column("tick", "1", "tick number: index of the deadline since the loop started"),
    Column("t", "s", "loop time: wake-up time of the tick since tick 0's deadline"),
    Column("lateness", "s", "wake-up time minus the tick's deadline"),
    Column("compute", "s", "time the tick's work took, wake-up to telemetry write"),
    Column("overruns", "1", "deadlines skipped so far (ticks that could not start in time)"),
    Column("theta_measured", "rad", "pendulum encoder reading y_theta (bias, noise, counts)"),
    Column("wheel_angle_measured", "rad", "motor encoder reading y_theta_r, relative to pendulum"),
    Column("measurement_age", "s", "tick wake-up time minus the measurement's timestamp"),
    Column("theta_hat", "rad", "estimated pendulum angle from upright"),
    Column("theta_dot_hat", "rad/s", "estimated pendulum angular velocity"),
    Column("wheel_speed_hat", "rad/s", "estimated wheel speed relative to the pendulum"),
    Column("bias_hat", "rad", "estimated pendulum encoder bias (NaN: not estimated)"),
    Column("current_request", "A", "controller output, before the supervisor"),
    Column("current_command", "A", "current the supervisor commanded to the backend"),
    Column("current_measured", "A", "current the backend reports flowing (NaN: unknown)"),
    Column("wheel_speed_checked", "rad/s", "wheel speed the supervisor held against its limit"),
    Column("armed", "1", "1 while armed (current may flow), else 0"),
    Column("mode", "1", "0 disarmed, 1 armed, 2 e-stop latched, 3 faulted"),
    Column("tunables_version", "1", "serial number of the tunables snapshot in force"),
    Column("theta", "rad", "true pendulum angle (simulated plant; NaN otherwise)"),
    Column("theta_dot", "rad/s", "true pendulum angular velocity (simulated plant)"),
    Column("wheel_angle", "rad", "true wheel angle relative to the pendulum (simulated plant)"),
    Column("wheel_speed", "rad/s", "true wheel speed relative to the pendulum (simulated plant)"),
    Column("current", "A", "true motor current (simulated plant)"),
    Column("bias_injected", "rad", "simulated encoder bias delta (simulated plant)"),
    Column("controller_mode", "1", "controller mode: 0 idle, 1 swing-up, 2 catch, 3 balance"),
    Column("balance_start", "s", "controller time when balance last began (NaN: not yet)"),
    Column("energy", "rad²/s²", "pendulum energy per J of the estimate, ½θ̇̂² + a1·(cos θ̂ − 1)"),
    Column("theta_accelerometers", "rad",
           "two-sensor tilt of the accelerometers' reading (NaN: the backend has none)"),
    Column("theta_sensed", "rad",
           "pendulum angle the estimator got: the encoder's, or the accelerometer observer's"),
)
COLUMN_NAMES = tuple(c.name for c in TELEMETRY_COLUMNS)
COLUMN_INDEX = {name: i for i, name in enumerate(COLUMN_NAMES)}


def _layout(columns: int, capacity: int, slots: int, slot_size: int) -> tuple[int, int, int]:
    """(rows offset, events offset, total size) in bytes."""
    rows = HEADER_BYTES
    events = rows + columns * capacity * 8
    return rows, events, events + slots * slot_size


class _Views:
    """numpy views of a segment's header, rows and event slots."""

    def __init__(self, buffer: Any, columns: int, capacity: int, slots: int, slot_size: int):
        rows_at, events_at, size = _layout(columns, capacity, slots, slot_size)
        self.ints = np.frombuffer(buffer, dtype=np.int64, count=_SCHEMA_OFFSET // 8)
        self.floats = np.frombuffer(buffer, dtype=np.float64, count=_SCHEMA_OFFSET // 8)
        self.rows = np.frombuffer(buffer, np.float64, columns * capacity, rows_at).reshape(
            capacity, columns
        )
        self.events = np.frombuffer(buffer, np.uint8, slots * slot_size, events_at).reshape(
            slots, slot_size
        )
        self.size = size


def _copy_ring(ring: np.ndarray, start: int, stop: int) -> np.ndarray:
    """Copy of ring entries with absolute indices [start, stop)."""
    capacity = ring.shape[0]
    first = start % capacity
    n = stop - start
    if first + n <= capacity:
        return ring[first : first + n].copy()
    return np.concatenate((ring[first:], ring[: first + n - capacity]))


class TelemetryWriter:
    """The loop's side: writes one row per tick and appends events; never waits."""

    def __init__(
        self,
        buffer: Any,
        *,
        rate: float,
        capacity: int,
        event_slots: int = 1024,
        event_size: int = 1024,
        pid: int = 0,
        segment: SharedSegment | None = None,
    ) -> None:
        columns = len(TELEMETRY_COLUMNS)
        self._views = _Views(buffer, columns, capacity, event_slots, event_size)
        self.buffer = buffer
        self.segment = segment
        self.capacity = capacity
        schema = json.dumps([c.__dict__ for c in TELEMETRY_COLUMNS]).encode()
        if _SCHEMA_OFFSET + len(schema) > HEADER_BYTES:
            raise ValueError("telemetry schema does not fit in the header")
        header = np.frombuffer(buffer, np.uint8, HEADER_BYTES)
        header[_SCHEMA_OFFSET : _SCHEMA_OFFSET + len(schema)] = np.frombuffer(schema, np.uint8)
        ints = self._views.ints
        ints[[H_VERSION, H_COLUMNS, H_CAPACITY, H_EVENT_SLOTS, H_EVENT_SIZE]] = (
            LAYOUT_VERSION, columns, capacity, event_slots, event_size
        )
        ints[H_PID], ints[H_SCHEMA_LEN] = pid, len(schema)
        self._views.floats[F_RATE] = rate
        self._views.floats[F_HEARTBEAT] = math.nan
        # Touch every page now: a first write to a fresh page is a page fault, which the
        # loop would otherwise take in the middle of a tick, twenty rows at a time.
        self._views.rows[:] = math.nan
        self._views.events[:] = 0
        ints[H_MAGIC] = MAGIC  # last: a reader that sees the magic sees a complete header
        self._head = 0
        self._event_head = 0

    @classmethod
    def create_shared(
        cls, label: str, *, rate: float, seconds: float, event_slots: int = 1024
    ) -> TelemetryWriter:
        """A writer on a new shared segment holding ``seconds`` of rows at ``rate`` Hz."""
        capacity = max(math.ceil(rate * seconds), 16)
        size = _layout(len(TELEMETRY_COLUMNS), capacity, event_slots, 1024)[2]
        segment = SharedSegment.create(label, size)
        return cls(
            segment.buffer,
            rate=rate,
            capacity=capacity,
            event_slots=event_slots,
            pid=os.getpid(),
            segment=segment,
        )

    @classmethod
    def private(cls, *, rate: float, seconds: float, event_slots: int = 256) -> TelemetryWriter:
        """A writer on process-private memory (headless runs, tests)."""
        capacity = max(math.ceil(rate * seconds), 16)
        size = _layout(len(TELEMETRY_COLUMNS), capacity, event_slots, 1024)[2]
        return cls(bytearray(size), rate=rate, capacity=capacity, event_slots=event_slots)

    @property
    def rows_written(self) -> int:
        """How many rows were written since the start."""
        return self._head

    def write(self, row: Sequence[float], now: float) -> None:
        """Store one tick's row (in :data:`COLUMN_NAMES` order); ``now`` [s] is the heartbeat."""
        head = self._head
        self._views.rows[head % self.capacity] = row
        self._head = head + 1
        self._views.ints[H_HEAD] = head + 1
        self._views.floats[F_HEARTBEAT] = now

    def event(self, record: dict[str, Any]) -> None:
        """Append one event (JSON-serialisable; shortened if it does not fit a slot)."""
        views = self._views
        slot_size = views.events.shape[1]
        payload = json.dumps(record, default=str).encode()
        if len(payload) > slot_size - 8:
            short = {k: record[k] for k in ("t", "tick", "kind", "what") if k in record}
            short["reason"] = str(record.get("reason", ""))[: slot_size // 2]
            short["truncated"] = True
            payload = json.dumps(short).encode()[: slot_size - 8]
        slot = views.events[self._event_head % views.events.shape[0]]
        slot[8 : 8 + len(payload)] = np.frombuffer(payload, np.uint8)
        slot[:8] = np.frombuffer(np.int64(len(payload)).tobytes(), np.uint8)
        self._event_head += 1
        views.ints[H_EVENT_HEAD] = self._event_head

    def set_state(self, state: int) -> None:
        """Publish the loop's state (``STATE_*``)."""
        self._views.ints[H_STATE] = state

    def close(self) -> None:
        """Release the views; unlink the shared segment if this writer created it."""
        self._views = None  # type: ignore[assignment]
        if self.segment is not None:
            self.segment.close()


class TelemetryReader:
    """Any process's side: consistent copies of recent rows and events, never blocking."""

    def __init__(self, buffer: Any, segment: SharedSegment | None = None) -> None:
        ints = np.frombuffer(buffer, dtype=np.int64, count=_SCHEMA_OFFSET // 8)
        if ints[H_MAGIC] != MAGIC or ints[H_VERSION] != LAYOUT_VERSION:
            raise ValueError("not an rwp-twin telemetry segment of layout version 1")
        columns, capacity = int(ints[H_COLUMNS]), int(ints[H_CAPACITY])
        slots, slot_size = int(ints[H_EVENT_SLOTS]), int(ints[H_EVENT_SIZE])
        self._views = _Views(buffer, columns, capacity, slots, slot_size)
        schema = bytes(buffer[_SCHEMA_OFFSET : _SCHEMA_OFFSET + int(ints[H_SCHEMA_LEN])])
        self.columns: tuple[Column, ...] = tuple(Column(**c) for c in json.loads(schema))
        self.column_names = tuple(c.name for c in self.columns)
        self.capacity = capacity
        self.segment = segment

    @classmethod
    def attach(cls, name: str) -> TelemetryReader:
        """Attach to the shared segment ``name`` (FileNotFoundError when the loop is gone)."""
        segment = SharedSegment.attach(name)
        return cls(segment.buffer, segment)

    @property
    def head(self) -> int:
        """Rows written so far by the loop."""
        return int(self._views.ints[H_HEAD])

    @property
    def state(self) -> str:
        """The loop's state: starting, running, stopped or faulted."""
        return STATE_NAMES[int(self._views.ints[H_STATE])]

    @property
    def rate(self) -> float:
        """Loop rate [Hz]."""
        return float(self._views.floats[F_RATE])

    @property
    def heartbeat(self) -> float:
        """Loop clock time of the newest row [s] (NaN before the first)."""
        return float(self._views.floats[F_HEARTBEAT])

    @property
    def writer_pid(self) -> int:
        """Process id of the loop (0 for a private, in-process ring)."""
        return int(self._views.ints[H_PID])

    def oldest(self) -> tuple[int, int]:
        """(index of the oldest row, of the oldest event) the ring still holds: where a reader
        that attaches to a running loop starts without counting older ones as lost."""
        slots = self._views.events.shape[0]
        events = int(self._views.ints[H_EVENT_HEAD])
        return max(self.head - self.capacity + 1, 0), max(events - slots + 1, 0)

    def rows_since(self, start: int) -> tuple[int, np.ndarray, int]:
        """Rows with index ≥ ``start`` written so far: (first index, rows, rows lost).

        Rows already overwritten before they could be copied are skipped and
        counted as lost.
        """
        ring = self._views.rows
        head = self.head
        oldest = max(head - self.capacity + 1, 0)
        lost = max(oldest - start, 0)
        start = max(start, oldest)
        rows = _copy_ring(ring, start, head) if head > start else ring[:0].copy()
        first_valid = self.head - self.capacity + 1
        if start < first_valid:
            drop = min(first_valid - start, len(rows))
            rows, start, lost = rows[drop:], start + drop, lost + drop
        return start, rows, lost

    def latest(self, n: int) -> np.ndarray:
        """The newest ``n`` rows (fewer if fewer exist), oldest first; shape (rows, columns)."""
        head = self.head
        n = max(min(n, head, self.capacity - 1), 0)
        return self.rows_since(head - n)[1]

    def snapshot(self, seconds: float) -> dict[str, np.ndarray]:
        """The last ``seconds`` of telemetry as column name → contiguous 1-D array."""
        return as_columns(self.latest(math.ceil(seconds * self.rate)), self.column_names)

    def events_since(self, start: int) -> tuple[list[dict[str, Any]], int, int]:
        """Events with index ≥ ``start``: (events, next index, events lost)."""
        views = self._views
        slots = views.events.shape[0]
        head = int(views.ints[H_EVENT_HEAD])
        oldest = max(head - slots + 1, 0)
        lost = max(oldest - start, 0)
        start = max(start, oldest)
        raw = _copy_ring(views.events, start, head) if head > start else views.events[:0]
        first_valid = int(views.ints[H_EVENT_HEAD]) - slots + 1
        events = []
        for offset, slot in enumerate(raw):
            if start + offset < first_valid:
                lost += 1
                continue
            length = int(slot[:8].view(np.int64)[0])
            events.append(json.loads(bytes(slot[8 : 8 + length])))
        return events, head, lost

    def close(self) -> None:
        """Drop the views and unmap the segment."""
        self._views = None  # type: ignore[assignment]
        if self.segment is not None:
            self.segment.close()


def as_columns(rows: np.ndarray, names: Sequence[str] = COLUMN_NAMES) -> dict[str, np.ndarray]:
    """Rows of shape (n, columns) as column name → contiguous 1-D array."""
    return dict(zip(names, rows.T.copy(), strict=True))
