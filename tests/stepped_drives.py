"""Any family's emulated drives and the CAN backend on one virtual channel, on a fake clock.

The moteus and MIT-mode tests step their rigs here as tests/test_can_backend.py steps
the ODrive's: the drive stamps its frames with the fake time and the backend reads the
same fake time as its wall clock, so frame ages do not depend on this machine's load.
"""

from __future__ import annotations

import dataclasses
import itertools
from pathlib import Path
from typing import Any

import can

from rwp_twin.can.backend import ENABLED, CanBackend
from rwp_twin.can.emulator_core import FaultPlan
from rwp_twin.can.registry import emulator_for
from rwp_twin.can.rig import Rig, load_rig
from rwp_twin.can.transport import BusConfig

HARDWARE = Path(__file__).resolve().parents[1] / "hardware"
_CHANNELS = itertools.count()


def virtual_rig(name: str, **wheel: Any) -> Rig:
    """The shipped rig ``name`` moved onto a virtual channel of its own, ``wheel`` changed."""
    rig = load_rig(HARDWARE / f"{name}.toml")
    channel = f"stepped-{name}-{next(_CHANNELS)}"
    return dataclasses.replace(rig, bus=BusConfig("virtual", channel),
                               wheel=dataclasses.replace(rig.wheel, **wheel))


class SteppedDrives:
    """The emulator of ``rig``'s family and a CanBackend, stepped together."""

    def __init__(self, rig: Rig, overrides: dict[str, Any] | None = None, **faults: Any) -> None:
        self.t = 0.0
        self.rig = rig
        self.drive_bus = can.Bus(interface="virtual", channel=rig.bus.channel,
                                 preserve_timestamps=True)
        self.host_bus = can.Bus(interface="virtual", channel=rig.bus.channel)
        self.emulator = emulator_for(rig, FaultPlan(**faults), 1, **(overrides or {}))
        self.emulator.start(0.0)
        self.to_drive: list[can.Message] = []
        self.step(0.0)
        self.backend = CanBackend(rig, bus=self.host_bus, clock=lambda: self.t,
                                  wall_clock=lambda: self.t, wait=False)

    def step(self, dt: float) -> None:
        """Advance the fake time by ``dt`` [s]: the drive reads, acts and answers."""
        self.t += dt
        while (message := self.drive_bus.recv(0.0)) is not None:
            self.to_drive.append(message)
            self.emulator.handle(message, self.t)
        self.emulator.update(self.t)
        for message in self.emulator.pop_due(self.t):
            message.timestamp = self.t
            self.drive_bus.send(message)

    def tick(self, current: float = 0.0, dt: float = 1e-3) -> None:
        """One loop tick on the host (poll, command), then ``dt`` of drive time; the
        answers of a drive that only answers arrive within the same tick."""
        self.backend.poll(self.t)
        self.backend.apply_current(current)
        self.step(0.0)
        self.step(dt)

    def run(self, ticks: int, current: float = 0.0) -> None:
        for _ in range(ticks):
            self.tick(current)

    def enable(self) -> None:
        """Arm and tick until the backend reports the drive enabled."""
        self.tick()
        self.backend.arm()
        for _ in range(200):
            self.tick()
            if self.backend.state == ENABLED:
                return
        raise AssertionError(f"not enabled: {self.backend.describe()}")

    def close(self) -> None:
        self.backend.close()
        self.step(0.0)
        self.drive_bus.shutdown()
        self.host_bus.shutdown()
