"""The shared-memory telemetry ring and event log: contents, wrap-around, cross-process reads."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from rwp_twin.runtime.shm import SharedSegment, shm_directory
from rwp_twin.runtime.telemetry import COLUMN_NAMES, TelemetryReader, TelemetryWriter

NCOLS = len(COLUMN_NAMES)


def constant_row(n: int) -> list[float]:
    return [float(n)] * NCOLS


def test_rows_come_back_in_order_with_their_columns():
    writer = TelemetryWriter.private(rate=1000.0, seconds=1.0)
    reader = TelemetryReader(writer.buffer)
    for n in range(300):
        writer.write([n + 0.5 * i for i in range(NCOLS)], now=float(n))
    latest = reader.latest(10)
    assert latest.shape == (10, NCOLS)
    assert latest[:, 0].tolist() == list(range(290, 300))
    assert latest[-1, 3] == 299 + 1.5
    snapshot = reader.snapshot(0.05)  # 50 rows at 1 kHz
    assert set(snapshot) == set(COLUMN_NAMES)
    assert snapshot["tick"].tolist() == list(range(250, 300))
    assert snapshot["t"].flags["C_CONTIGUOUS"]
    assert reader.heartbeat == 299.0


def test_wrap_around_reports_rows_lost_to_a_slow_reader():
    writer = TelemetryWriter.private(rate=16.0, seconds=1.0)  # capacity 16 rows
    reader = TelemetryReader(writer.buffer)
    for n in range(40):
        writer.write(constant_row(n), now=0.0)
    start, rows, lost = reader.rows_since(0)
    # The writer may be filling the oldest slot: the reader keeps capacity - 1 rows.
    assert start == 40 - 15 and lost == start
    assert rows[:, 0].tolist() == list(range(25, 40))
    start, rows, lost = reader.rows_since(40)
    assert (start, len(rows), lost) == (40, 0, 0)


def test_events_round_trip_and_long_ones_are_shortened():
    writer = TelemetryWriter.private(rate=100.0, seconds=1.0, event_slots=8)
    reader = TelemetryReader(writer.buffer)
    writer.event({"t": 0.1, "tick": 10, "kind": "safety", "what": "tilt cut-off", "reason": "x"})
    writer.event({"t": 0.2, "tick": 20, "kind": "fault", "what": "long", "reason": "y" * 5000})
    events, next_index, lost = reader.events_since(0)
    assert next_index == 2 and lost == 0
    assert events[0]["what"] == "tilt cut-off"
    assert events[1]["truncated"] is True and events[1]["kind"] == "fault"
    for n in range(20):
        writer.event({"kind": "command", "what": str(n)})
    events, next_index, lost = reader.events_since(2)
    assert next_index == 22 and lost == 22 - 7 - 2
    assert [e["what"] for e in events] == [str(n) for n in range(13, 20)]


def test_shared_segment_is_readable_from_another_process_and_unlinked_on_close():
    writer = TelemetryWriter.create_shared("test-ring", rate=100.0, seconds=1.0)
    try:
        for n in range(5):
            writer.write(constant_row(n), now=float(n))
        writer.event({"kind": "status", "what": "hello"})
        script = textwrap.dedent(
            f"""
            import json
            from rwp_twin.runtime.telemetry import TelemetryReader
            r = TelemetryReader.attach({writer.segment.name!r})
            events, _, _ = r.events_since(0)
            print(json.dumps([r.head, r.latest(5)[:, 0].tolist(), events[0]["what"], r.writer_pid]))
            """
        )
        out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
        assert out.returncode == 0, out.stderr
        assert json.loads(out.stdout) == [5, [0, 1, 2, 3, 4], "hello", os.getpid()]
    finally:
        path = writer.segment.path
        writer.close()
    assert not path.exists()


def test_a_segment_left_by_a_dead_process_is_swept():
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True)
    stale = shm_directory() / f"rwp-twin-leftover-{int(dead.stdout)}"
    stale.write_bytes(b"\0" * 64)
    segment = SharedSegment.create("sweeper", 64)
    segment.close()
    assert not stale.exists()


WRITER = """
import sys, threading, time
from rwp_twin.runtime.telemetry import COLUMN_NAMES, TelemetryWriter
w = TelemetryWriter.create_shared("torn-test", rate=64.0, seconds=1.0)  # 64 slots
print(w.segment.name, flush=True)
sys.stdin.readline()  # go
stop = threading.Event()
threading.Thread(target=lambda: (sys.stdin.readline(), stop.set()), daemon=True).start()
n, ncols, end = 0, len(COLUMN_NAMES), time.monotonic() + {seconds}
while not stop.is_set() and time.monotonic() < end:
    for _ in range(100):
        w.write([float(n)] * ncols, 0.0)
        n += 1
w.close()
"""

# What the reader must have seen before the test ends: enough copies while the writer laps the
# ring, and enough writing, however loaded the machine is (the test waits for them, up to
# READER_DEADLINE seconds, instead of counting what fits in a fixed time).
ENOUGH_COPIES, ENOUGH_ROWS, ENOUGH_WRITES = 1000, 10_000, 100_000
READER_DEADLINE = 120.0


def test_reader_in_another_process_never_sees_a_torn_or_overwritten_row():
    """The writer laps a 64-slot ring every ~100 µs; every copy must still be exact."""
    proc = subprocess.Popen(
        [sys.executable, "-c", WRITER.format(seconds=READER_DEADLINE + 10.0)],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
    )
    try:
        name = proc.stdout.readline().strip()
        reader = TelemetryReader.attach(name)
        proc.stdin.write("go\n")
        proc.stdin.flush()
        copies, rows_checked, head_at_start = 0, 0, reader.head
        deadline = time.monotonic() + READER_DEADLINE
        while time.monotonic() < deadline:
            rows = reader.latest(63)
            if len(rows):
                # No torn row (all columns equal) and no overwritten row (consecutive ticks).
                assert np.all(rows == rows[:, :1])
                ticks = rows[:, 0]
                assert np.all(np.diff(ticks) == 1.0)
                rows_checked += len(rows)
            copies += 1
            advanced = reader.head - head_at_start
            if copies > ENOUGH_COPIES and rows_checked > ENOUGH_ROWS and advanced > ENOUGH_WRITES:
                break
        reader.close()
        proc.stdin.write("stop\n")
        proc.stdin.flush()
    finally:
        proc.wait(10)
    assert copies > ENOUGH_COPIES and rows_checked > ENOUGH_ROWS, (
        f"in {READER_DEADLINE:g} s the reader made {copies} copies, {rows_checked} rows"
    )
    assert advanced > ENOUGH_WRITES, (
        f"the writer wrote only {advanced} rows in {READER_DEADLINE:g} s while being read"
    )


def test_reader_rejects_a_buffer_that_is_not_a_ring():
    with pytest.raises(ValueError, match="not an rwp-twin telemetry segment"):
        TelemetryReader(bytearray(8192))
