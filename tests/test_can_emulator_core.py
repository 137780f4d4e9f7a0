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


def test_both_families_take_the_shared_rig_settings_and_faults_from_one_place() -> None:
    """Issue 20 item 5: the shared fields (twelve, and the accelerometer boards' two since issue
    18), one from_rig, one fault timeline."""
    from dataclasses import fields
    from pathlib import Path

    from rwp_twin.can.canopen.emulator import CanopenEmulator, CanopenEmulatorConfig
    from rwp_twin.can.emulator_core import EmulatedRig
    from rwp_twin.can.odrive.emulator import EmulatorConfig, OdriveEmulator
    from rwp_twin.can.rig import load_rig

    shared = [f.name for f in fields(EmulatedRig)]
    assert len(shared) == 14
    assert shared[-2:] == ["accelerometer_frame_id", "accelerometer_extended"]
    hardware = Path(__file__).resolve().parents[1] / "hardware"
    for config, emulator, rig_name in (
        (EmulatorConfig, OdriveEmulator, "emulated-odrive"),
        (CanopenEmulatorConfig, CanopenEmulator, "emulated-epos2"),
    ):
        assert issubclass(config, EmulatedRig) and "from_rig" not in vars(config)
        assert "apply_faults" not in vars(emulator) and "_apply_faults" not in vars(emulator)
        loaded = load_rig(hardware / f"{rig_name}.toml")
        made = config.from_rig(loaded, theta0=0.1)
        assert (made.wheel_node, made.pendulum_offset, made.theta0) == (
            loaded.wheel.node, loaded.pendulum.offset, 0.1
        )
        with pytest.raises(ValueError, match=f"bogus: not an option of the {config.family} "):
            config.from_rig(loaded, bogus=1)

