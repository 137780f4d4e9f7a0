"""The serving loop every emulated family shares: frames are acted on when they arrived."""

from __future__ import annotations

import time
from typing import Any

import can
import pytest

from rwp_twin.can.emulator_core import EmulatorStats, run_emulator

# Serial (docs/testing.md): it checks frame stamps against the wall clock within 5 ms.
pytestmark = pytest.mark.serial


class Recorder:
    """A served emulator that records what happened, in order; its first update stalls
    while ``host`` sends three frames, as a busy machine stalls an emulator's process."""

    def __init__(self, host: can.BusABC) -> None:
        self.stats = EmulatorStats()
        self.log: list[tuple[str, float, Any]] = []
        self.host = host
        self.sent_at: list[float] = []

    def start(self, now: float) -> None:
        self.log.append(("start", now, None))

    def next_wakeup(self) -> float:
        return time.monotonic() + 0.01

    def handle(self, message: can.Message, now: float) -> None:
        self.log.append(("handle", now, message.arbitration_id))

    def update(self, now: float) -> None:
        self.log.append(("update", now, None))
        if len(self.sent_at) == 0:
            for cob in (0x77F, 0x201, 0x77F):
                time.sleep(0.02)
                self.sent_at.append(time.monotonic())
                self.host.send(can.Message(arbitration_id=cob, data=b"\x05", is_extended_id=False))
            time.sleep(0.02)

    def pop_due(self, now: float) -> list[can.Message]:
        return []

    def summary(self) -> dict[str, Any]:
        return {"events": len(self.log)}


def test_frames_waiting_on_the_bus_are_all_handled_at_their_arrival_before_time_moves_on():
    channel = f"emulator-core-{time.monotonic_ns()}"
    host = can.Bus(interface="virtual", channel=channel)
    drive = can.Bus(interface="virtual", channel=channel)
    recorder = Recorder(host)
    try:
        run_emulator(recorder, drive, duration=0.2)
    finally:
        host.shutdown()
        drive.shutdown()
    kinds = [kind for kind, _, _ in recorder.log]
    assert kinds[:6] == ["start", "update", "handle", "handle", "handle", "update"], (
        f"every frame waiting after the stall is handled before the next update: {kinds[:6]}"
    )
    handled = [now for kind, now, _ in recorder.log if kind == "handle"]
    next_update = recorder.log[5][1]
    # Stamped on arrival (the virtual bus stamps on send): within 5 ms of when each was sent,
    # not all at the moment they were read (≥ 20 ms after the last).
    for stamp, sent in zip(handled, recorder.sent_at, strict=True):
        assert abs(stamp - sent) < 5e-3, f"handled at {stamp - sent:+.4f} s from its arrival"
    assert handled == sorted(handled) and handled[-1] <= next_update
