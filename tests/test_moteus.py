"""The moteus family: mjbots' own client against the emulated controllers, the host side
through the CAN backend, the watchdog and faults, garbage, and its rig files."""

from __future__ import annotations

import asyncio
import math
import threading
import tomllib
from collections import Counter
from collections.abc import Iterator
from typing import Any

import can
import moteus
import pytest
from moteus.protocol import Mode, Register, parse_registers

from rwp_twin.can.backend import DISARMED, ENABLED, DriveFaultError
from rwp_twin.can.emulator_core import run_emulator
from rwp_twin.can.errors import CanConfigError, MalformedFrame
from rwp_twin.can.moteus.emulator import MoteusEmulator, MoteusEmulatorConfig
from rwp_twin.can.moteus.garbage import MoteusGarbage
from rwp_twin.can.moteus.protocol import PADDING, MoteusProtocol, fd_length, parse_bounded
from rwp_twin.can.rig import Rig, load_rig, rig_from_dict
from rwp_twin.params import preset
from tests.stepped_drives import HARDWARE, SteppedDrives, virtual_rig

TAU = 2 * math.pi
RIG_FILE = HARDWARE / "emulated-moteus.toml"
K = 0.0369  # the rig file's torque constant [N·m/A]


@pytest.fixture
def stepped() -> Iterator[SteppedDrives]:
    rig = SteppedDrives(virtual_rig("emulated-moteus"))
    yield rig
    rig.close()


def _served(
    channel: str, **config: Any
) -> tuple[MoteusEmulator, threading.Event, threading.Thread]:
    emulator = MoteusEmulator(preset("rig"), MoteusEmulatorConfig(**config), rng_seed=1)
    bus = can.Bus(interface="virtual", channel=channel)
    stop = threading.Event()

    def serve() -> None:
        try:
            run_emulator(emulator, bus, stop=stop)
        finally:
            bus.shutdown()

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    return emulator, stop, thread


def test_mjbots_client_queries_stops_and_commands_current_on_the_emulator() -> None:
    channel = "moteus-client"
    emulator, stop, thread = _served(channel, theta0=0.02)

    async def session() -> list[Any]:
        transport = moteus.PythonCan(interface="virtual", channel=channel)
        wheel = moteus.Controller(id=1, transport=transport)
        pendulum = moteus.Controller(id=2, transport=transport)
        try:
            first = await wheel.query()
            held = await pendulum.query()
            await wheel.set_stop()
            current = await wheel.set_current(q_A=1.0, d_A=0.0, query=True)
            await asyncio.sleep(0.2)
            later = await wheel.query()
            stopped = await wheel.set_stop(query=True)
            return [first, held, current, later, stopped]
        finally:
            transport.close() if hasattr(transport, "close") else None

    try:
        first, held, current, later, stopped = asyncio.run(asyncio.wait_for(session(), 20))
    finally:
        stop.set()
        thread.join(10)
    values = first.values
    assert values[Register.MODE] == Mode.STOPPED and values[Register.FAULT] == 0
    # The package's documented scaling of the int8 registers: 0.5 V and 1 °C per count.
    assert values[Register.VOLTAGE] == 24.0 and values[Register.TEMPERATURE] == 30.0
    # The pendulum's controller: (sign·θ0 + offset)/2π rev, within one of 10 000 counts.
    expected = (-1 * 0.02 + 0.5) / TAU
    assert held.values[Register.POSITION] == pytest.approx(expected, abs=1 / 10000)
    assert current.values[Register.MODE] == Mode.CURRENT
    # 1 A for 0.2 s: the torque register reads k·1 A (drive direction), the wheel spins up.
    assert later.values[Register.TORQUE] == pytest.approx(K * 1.0, rel=1e-6)
    assert later.values[Register.VELOCITY] > 0.0
    assert stopped.values[Register.MODE] == Mode.STOPPED
    assert emulator.wheel.handled["CURRENT"] == 1 and emulator.wheel.handled["STOPPED"] == 2


def test_the_backend_reads_both_controllers_through_the_rigs_signs_and_offsets(
    stepped: SteppedDrives,
) -> None:
    stepped.run(5)
    m = stepped.backend.latest()
    assert m is not None
    assert m.theta == pytest.approx(0.02, abs=TAU / 10000)  # the emulator holds it at θ0
    assert stepped.backend.state == DISARMED
    kinds = Counter(parse_registers(bytes(f.data)).command.get(Register.MODE)
                    for f in stepped.to_drive)  # fmt: skip
    assert kinds == {None: len(stepped.to_drive)}, "disarmed: only queries go out"


def test_torque_is_position_mode_with_zero_gains_and_moteus_watchdog(
    stepped: SteppedDrives,
) -> None:
    stepped.enable()
    stepped.run(20, current=0.5)
    to_wheel = [f for f in stepped.to_drive if f.arbitration_id & 0x7F == 1]
    command = parse_registers(bytes(to_wheel[-1].data)).command
    assert command[Register.MODE] == Mode.POSITION
    assert command[Register.COMMAND_KP_SCALE] == 0.0 and command[Register.COMMAND_KD_SCALE] == 0.0
    assert command[Register.COMMAND_FEEDFORWARD_TORQUE] == pytest.approx(-0.5 * K, rel=1e-6)
    assert command[Register.COMMAND_TIMEOUT] == pytest.approx(0.05, rel=1e-6)
    assert command[Register.COMMAND_POSITION_MAX_TORQUE] == pytest.approx(5.0 * K, rel=1e-6)
    wheel = stepped.emulator.wheel
    assert wheel.mode == Mode.POSITION
    assert stepped.emulator.last_current == pytest.approx(0.5, rel=1e-6)  # twin direction
    assert stepped.backend.round_trip.count >= 15, "each reply reports the torque applied"
    frame = to_wheel[-1]
    assert frame.is_fd and frame.is_extended_id and frame.arbitration_id == 0x8001
    assert len(frame.data) == fd_length(len(frame.data))
    stepped.backend.disarm()
    stepped.step(1e-3)
    assert wheel.mode == Mode.STOPPED and stepped.emulator.motor_current() == 0.0
    assert bytes(stepped.to_drive[-1].data).rstrip(bytes([PADDING])) == b"\x01\x00\x00"


def test_moteus_watchdog_trips_when_the_twin_stalls_and_the_backend_says_so(
    stepped: SteppedDrives,
) -> None:
    stepped.enable()
    stepped.run(10, current=0.5)
    for _ in range(80):  # the loop stalls for 80 ms; the controller's 50 ms watchdog fires
        stepped.step(1e-3)
    assert stepped.emulator.wheel.mode == Mode.TIMEOUT
    assert stepped.emulator.stats.watchdog_trips == 1
    assert stepped.emulator.last_current == 0.0
    with pytest.raises(DriveFaultError, match=r"left closed loop: now TIMEOUT"):
        for _ in range(5):
            stepped.tick(0.5)


def test_an_injected_fault_is_a_drive_fault_named_by_its_code() -> None:
    stepped = SteppedDrives(virtual_rig("emulated-moteus"), error_after=0.02)
    stepped.enable()
    with pytest.raises(DriveFaultError, match=r"MOTOR_DRIVER_FAULT"):
        stepped.run(100, current=0.2)
    stepped.close()


def test_frozen_encoders_keep_answering_with_the_same_values() -> None:
    stepped = SteppedDrives(virtual_rig("emulated-moteus"), freeze_after=0.01)
    stepped.enable()
    readings = []
    for _ in range(40):
        stepped.tick(-1.0)
        m = stepped.backend.latest()
        readings.append((m.wheel_angle, m.wheel_speed))
    assert len(set(readings[-20:])) == 1, "the frozen controller repeats itself"
    assert stepped.emulator.plant.state[2] != 0.0, "while the real wheel spins"
    stepped.close()


def test_the_expected_reply_is_read_as_the_packages_parser_reads_it() -> None:
    protocol = MoteusProtocol((1, 2), K, 0.05, wheel=1, pendulum=2)
    emulator = MoteusEmulator(preset("rig"), MoteusEmulatorConfig(theta0=0.02), rng_seed=1)
    emulator.start(0.0)
    emulator.handle(protocol.current_frame(1, 0.3), 0.001)
    emulator.update(0.002)
    emulator.handle(protocol.cycle_frames(0.002)[0], 0.002)
    for reply in emulator.pop_due(0.002):
        data = bytes(reply.data)
        fast = protocol._expected.read(data)
        assert fast is not None, data.hex()
        assert fast == pytest.approx(parse_registers(data).response, rel=1e-12)
    assert protocol._expected.read(b"\x21\x00\x0a") is None, "another layout: the parser"
    command = bytes(protocol.current_frame(1, 0.3).data)
    assert repr(parse_bounded(command)) == repr(parse_registers(command)), "as the package reads"


def test_garbage_lands_in_the_counter_it_is_labelled_with() -> None:
    protocol = MoteusProtocol((1, 2), K, 0.05, wheel=1, pendulum=2)
    garbage = MoteusGarbage((1, 2), seed=3)
    seen = set()
    for _ in range(600):
        reason, frame = garbage.frame()
        seen.add(reason)
        with pytest.raises(MalformedFrame) as caught:
            protocol.decode(frame)
        assert caught.value.reason == reason, frame
    assert seen == {"not_fd", "bad_subframe", "missing_register", "non_finite", "unknown_node"}


def test_ten_thousand_malformed_frames_are_counted_and_the_rig_stays_enabled() -> None:
    stepped = SteppedDrives(virtual_rig("emulated-moteus"), garbage_rate=20_000.0,
                            garbage_count=10_000)  # fmt: skip
    stepped.enable()
    state = (stepped.emulator.wheel.mode, stepped.emulator.wheel.fault)
    stepped.run(600)
    assert sum(stepped.emulator.stats.garbage.values()) == 10_000
    frames = stepped.backend.pump.counters
    assert sum(frames.malformed.values()) == 10_000
    assert dict(frames.malformed) == dict(stepped.emulator.stats.garbage)
    assert stepped.backend.state == ENABLED
    assert (stepped.emulator.wheel.mode, stepped.emulator.wheel.fault) == state
    stepped.close()


def _rig_with(**changes: dict[str, object]) -> Rig:
    data = tomllib.loads(RIG_FILE.read_text(encoding="utf-8"))
    for section, values in changes.items():
        data.setdefault(section, {}).update(values)
    return rig_from_dict(data, RIG_FILE)


def test_moteus_rig_files_are_validated_with_one_line_naming_file_and_key() -> None:
    rig = load_rig("emulated-moteus")
    assert rig.protocol == "moteus" and rig.bus.options["fd"] is True
    with pytest.raises(CanConfigError, match=r"emulated-moteus.toml: \[wheel\] node: 127 is "
                                             r"outside \[1, 126\]"):  # fmt: skip
        _rig_with(wheel={"node": 127})
    with pytest.raises(CanConfigError, match=r"emulated-moteus.toml: \[bus\] interface: "
                                             r"'slcan' carries classic CAN only; protocol "
                                             r"'moteus' needs CAN-FD"):  # fmt: skip
        _rig_with(bus={"interface": "slcan", "channel": "/dev/ttyACM0", "options": {}})
    with pytest.raises(CanConfigError, match=r"\[bus\] options.fd: False, but protocol "
                                             r"'moteus' sends CAN-FD frames"):  # fmt: skip
        _rig_with(bus={"options": {"port": 43114, "fd": False}})
    with pytest.raises(CanConfigError, match=r"\[wheel\] model: only for protocol \"mit\""):
        _rig_with(wheel={"model": "AK80-9"})
    with pytest.raises(CanConfigError, match=r"\[wheel\] watchdog_timeout: must be positive"):
        _rig_with(wheel={"watchdog_timeout": 0.0})
    socketcan = _rig_with(bus={"interface": "socketcan", "channel": "can0", "options": {}})
    assert socketcan.bus.options == {"fd": True}, "socketcan opens in CAN-FD mode"
