"""``rwp-twin emulate --firmware DIR``: the emulated rig balances itself with the exported C.

The emulator runs on the wall clock (python-can's in-process ``virtual`` bus), but the
firmware steps on the plant's own timeline (each due time, however late the process
wakes), so what is checked does not depend on the machine keeping time.
"""

from __future__ import annotations

import math
import shutil
import time

import can
import pytest

from rwp_twin.can.emulator_core import run_emulator
from rwp_twin.can.odrive.emulator import EmulatorConfig, OdriveEmulator
from rwp_twin.cli import main
from rwp_twin.export.loop import FirmwareStep
from rwp_twin.params import rig

pytestmark = pytest.mark.skipif(
    shutil.which("gcc") is None, reason="no gcc on PATH: the export cannot be compiled"
)


def test_the_emulated_rig_balances_itself_while_the_host_watches(tmp_path, capsys):
    out = tmp_path / "fw"
    assert main(["export", "c", "--preset", "rig", "--out", str(out)]) == 0
    firmware = FirmwareStep(out)
    emulator = OdriveEmulator(rig(), EmulatorConfig(theta0=0.05), rng_seed=0)
    emulator.firmware = firmware
    channel = f"firmware-{time.monotonic_ns()}"
    host = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    drive = can.Bus(interface="virtual", channel=channel)
    try:
        run_emulator(emulator, drive, duration=3.0)
        frames = 0
        while host.recv(timeout=0.0) is not None:
            frames += 1
    finally:
        host.shutdown()
        drive.shutdown()
    summary = firmware.summary()
    # 3 s of plant time at the export's 1 kHz, stepped on the plant's clock.
    assert summary["steps"] >= 2990
    assert summary["armed"] and summary["mode"] == "balance"
    theta = math.remainder(float(emulator.plant.state[1]), 2 * math.pi)
    assert abs(theta) < 0.01, "the pendulum started at 0.05 rad and must be caught"
    assert frames > 100, "the host sees the rig's frames"


def test_firmware_folder_must_be_an_export(tmp_path, capsys):
    assert main(["emulate", "--firmware", str(tmp_path), "--duration", "0.1"]) == 2
    err = capsys.readouterr().err.strip()
    assert "no rwp_controller.h" in err and len(err.splitlines()) == 1


def test_the_rigs_frames_report_the_firmwares_command_not_the_hosts(tmp_path):
    # The host only watches (it sends nothing): the Get_Torques frame's target is what the
    # firmware asks for, in the drive's direction, as a drive running its own loop reports it.
    out = tmp_path / "fw"
    assert main(["export", "c", "--preset", "rig", "--out", str(out)]) == 0
    emulator = OdriveEmulator(rig(), EmulatorConfig(theta0=0.05), rng_seed=0)
    emulator.firmware = FirmwareStep(out)
    emulator.start(0.0)
    now, targets = 0.0, []
    for _ in range(300):  # 0.3 s of plant time, while the pendulum is caught
        now += 1e-3
        emulator.update(now)
        for frame in emulator.pop_due(now):
            decoded = emulator.codec.decode(frame)
            if decoded.name == "Get_Torques" and decoded.node == emulator.config.wheel_node:
                firmware = emulator.config.wheel_sign * emulator._firmware_current
                targets.append((decoded.signals["torque_target"],
                                firmware * emulator.config.torque_constant))
    assert len(targets) > 10
    assert any(abs(asked) > 1e-3 for _, asked in targets), "the firmware pushed"
    for reported, asked in targets:
        assert reported == pytest.approx(asked, abs=1e-6)
