"""Worker processes of ``rwp-twin bench loop``, kept free of heavy imports so they start fast.

``python -m rwp_twin.bench.loop_workers bare RATE SECONDS PRIORITY`` runs the
scheduler with no work and prints its timing as JSON;
``python -m rwp_twin.bench.loop_workers reader NAME SECONDS`` attaches to a
loop as a client, prints ``ready``, copies the last 5 s of telemetry 30 times a
second until SECONDS have passed (or stdin closes), then prints its figures.
Both end with the bench that started them (:func:`rwp_twin.runtime.lifetime.bind_to_parent`).
"""

from __future__ import annotations

import json
import select
import sys
import time
from pathlib import Path
from typing import Any

from rwp_twin.runtime.channel import CommandClient
from rwp_twin.runtime.discovery import read_announcement
from rwp_twin.runtime.lifetime import bind_to_parent
from rwp_twin.runtime.scheduler import Scheduler, request_realtime
from rwp_twin.runtime.telemetry import TelemetryReader

READER_HZ = 30.0
READER_SECONDS = 5.0


def bare(rate: float, duration: float, priority: int) -> dict[str, Any]:
    """The scheduler with no work per tick: the floor of lateness on this machine."""
    status = request_realtime(priority)
    scheduler = Scheduler(1.0 / rate)
    scheduler.start()
    ticks = round(duration * rate)
    index = 0
    while index < ticks:
        index, _ = scheduler.wait()
    summary = scheduler.stats.summary()
    summary["scheduling"] = status.message
    return summary


def reader(name: str, duration: float) -> dict[str, Any]:
    """Copy the last READER_SECONDS of telemetry at READER_HZ, as a dashboard does."""
    announcement = read_announcement(name)
    channel = CommandClient(Path(announcement["socket"]))  # the loop counts it as a client
    ring = TelemetryReader.attach(announcement["segment"])
    print("ready", flush=True)
    copies, rows, worst = 0, 0, 0.0
    end = time.monotonic() + duration
    next_read = time.monotonic()
    while time.monotonic() < end:
        start = time.perf_counter()
        snapshot = ring.snapshot(READER_SECONDS)
        worst = max(worst, time.perf_counter() - start)
        copies += 1
        rows += len(snapshot["t"])
        next_read += 1.0 / READER_HZ
        # Sleep until the next copy, or stop early when the bench closes our stdin.
        if select.select([sys.stdin], [], [], max(next_read - time.monotonic(), 0.0))[0]:
            break
    ring.close()
    channel.close()
    return {"snapshots": copies, "mean_rows": rows / max(copies, 1), "worst_copy_us": 1e6 * worst}


if __name__ == "__main__":
    if not bind_to_parent():
        sys.exit("bench worker: the bench that started it has exited")
    kind, *rest = sys.argv[1:]
    if kind == "bare":
        result = bare(float(rest[0]), float(rest[1]), int(rest[2]))
    else:
        result = reader(rest[0], float(rest[1]))
    print(json.dumps(result))
