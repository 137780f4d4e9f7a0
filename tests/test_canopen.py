"""The CANopen family: the CiA 402 state machine, the emulated nodes and the host protocol.

In-process on python-can's ``virtual`` bus, the emulator and the backend stepped
by hand on one fake clock (as tests/test_can_backend.py does for ODrive), so
every check is about the protocol and the safety logic, not this machine's
timing. Frames captured on the bus are decoded a second time, independently,
by the ``canopen`` package's own PDO maps read from the EDS.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from pathlib import Path

import can
import canopen
import pytest

from rwp_twin.can.backend import ENABLED, CanBackend, DriveFaultError
from rwp_twin.can.canopen.dictionary import Control, DriveState, drive_state, emcy_name
from rwp_twin.can.canopen.drive402 import Cia402Drive
from rwp_twin.can.canopen.emulator import CanopenEmulator, emulator_for_rig
from rwp_twin.can.canopen.garbage import CanopenGarbage
from rwp_twin.can.canopen.protocol import CanopenProtocol
from rwp_twin.can.emulator_core import FaultPlan
from rwp_twin.can.errors import CanConfigError, MalformedFrame
from rwp_twin.can.rig import Rig, load_rig
from rwp_twin.can.transport import BusConfig

HARDWARE = Path(__file__).resolve().parents[1] / "hardware"
EPOS4 = HARDWARE / "emulated-epos4.toml"
EDS = Path(__file__).resolve().parents[1] / "rwp_twin" / "can" / "canopen" / "eds"
_channels = itertools.count()
TICK = 1e-3


def _rig(path: Path = EPOS4, **safety: object) -> Rig:
    rig = load_rig(path)
    bus = BusConfig("virtual", f"rwp-test-canopen-{next(_channels)}")
    return dataclasses.replace(rig, bus=bus, safety=dataclasses.replace(rig.safety, **safety))


class Stepped:
    """Emulator and backend on one virtual channel and one fake clock; frames are recorded."""

    def __init__(self, rig: Rig, **faults: float) -> None:
        self.t = 0.0
        self.rig = rig
        self.drive_bus = can.Bus(
            interface="virtual", channel=rig.bus.channel, preserve_timestamps=True
        )
        self.host_bus = can.Bus(interface="virtual", channel=rig.bus.channel)
        self.emulator: CanopenEmulator = emulator_for_rig(rig, FaultPlan(**faults), 1)
        self.emulator.start(0.0)
        self.to_host: list[can.Message] = []
        self.to_drive: list[can.Message] = []
        self.backend = CanBackend(
            rig, bus=self.host_bus, clock=lambda: self.t, wall_clock=lambda: self.t, wait=False
        )
        self.host_alive = True

    def step(self) -> None:
        self.t += TICK
        while (message := self.drive_bus.recv(0)) is not None:
            self.to_drive.append(message)
            self.emulator.handle(message, self.t)
        self.emulator.update(self.t)
        for frame in self.emulator.pop_due(self.t):
            frame.timestamp = self.t
            self.to_host.append(frame)
            self.drive_bus.send(frame)

    def tick(self, current: float = 0.0) -> None:
        if self.host_alive:
            self.backend.poll(self.t)
            self.backend.apply_current(current if self.backend.state == ENABLED else 0.0)
        self.step()

    def run(self, ticks: int, current: float = 0.0) -> None:
        for _ in range(ticks):
            self.tick(current)

    def enable(self) -> None:
        self.run(100)
        assert self.backend.latest() is not None, self.backend.events
        self.backend.arm()
        for _ in range(200):
            self.tick()
            if self.backend.state == ENABLED:
                return
        raise AssertionError(f"never enabled: {self.backend.events}")

    def close(self) -> None:
        self.backend.close()
        self.step()
        self.step()
        self.drive_bus.shutdown()
        self.host_bus.shutdown()


@pytest.fixture
def stepped() -> Stepped:
    rig = Stepped(_rig())
    yield rig
    rig.close()


# --- the state machine alone ------------------------------------------------------


def test_the_power_state_machine_follows_cia_402() -> None:
    drive = Cia402Drive(frozenset({10}))
    assert drive_state(drive.statusword) == DriveState.SWITCH_ON_DISABLED
    drive.control(Control.SWITCH_ON)
    assert drive.state == DriveState.SWITCH_ON_DISABLED, "switch on needs ready to switch on"
    for command, state in (
        (Control.SHUTDOWN, DriveState.READY_TO_SWITCH_ON),
        (Control.SWITCH_ON, DriveState.SWITCHED_ON),
        (Control.ENABLE_OPERATION, DriveState.OPERATION_ENABLED),
        (Control.QUICK_STOP, DriveState.QUICK_STOP_ACTIVE),
        (Control.ENABLE_OPERATION, DriveState.OPERATION_ENABLED),
        (Control.SWITCH_ON, DriveState.SWITCHED_ON),
        (Control.DISABLE_VOLTAGE, DriveState.SWITCH_ON_DISABLED),
    ):
        drive.control(command)
        assert drive.state == state, command.name
        assert drive_state(drive.statusword) == state, f"statusword 0x{drive.statusword:04X}"
    assert drive.fault(0x8130) and not drive.fault(0x2310), "a second fault adds nothing"
    drive.control(Control.FAULT_RESET)
    assert drive.state == DriveState.SWITCH_ON_DISABLED and drive.error_code == 0
    drive.fault(0x8130)
    drive.control(Control.FAULT_RESET)
    assert drive.state == DriveState.FAULT, "a held reset bit is no rising edge"
    drive.control(0)
    drive.control(Control.FAULT_RESET)
    assert drive.state == DriveState.SWITCH_ON_DISABLED


def test_statusword_masks_are_the_profiles() -> None:
    assert drive_state(0x0637) == DriveState.OPERATION_ENABLED  # + voltage, remote, bits 9-10
    assert drive_state(0x0218) == DriveState.FAULT
    assert drive_state(0x0250) == DriveState.SWITCH_ON_DISABLED
    assert drive_state(0x0217) == DriveState.QUICK_STOP_ACTIVE
    assert emcy_name(0x8130).startswith("0x8130 heartbeat consumer timeout")
    assert emcy_name(0x4310) == "0x4310 Temperature", "unknown codes get the CiA 301 class"


# --- host and emulated nodes --------------------------------------------------------


def test_set_up_then_arming_walks_the_state_machine_to_operation_enabled(
    stepped: Stepped,
) -> None:
    stepped.enable()
    summary = stepped.emulator.summary()["axes"]
    assert summary["1"]["nmt"] == summary["2"]["nmt"] == "OPERATIONAL"
    assert summary["1"]["mode"] == 10
    assert summary["1"]["transitions"] == [
        "SWITCH_ON_DISABLED→READY_TO_SWITCH_ON",
        "READY_TO_SWITCH_ON→SWITCHED_ON",
        "SWITCHED_ON→OPERATION_ENABLED",
    ]
    controlwords = [
        int.from_bytes(m.data[4:6], "little")
        for m in stepped.to_drive
        if m.arbitration_id == 0x601 and m.data[0] & 0xE0 == 0x20 and m.data[1:3] == b"\x40\x60"
    ]
    assert controlwords == [0x00, 0x80, 0x06, 0x07, 0x0F], "fault reset edge, then 402 order"


def test_measurement_undoes_signs_offsets_and_counts(stepped: Stepped) -> None:
    stepped.run(100)
    m = stepped.backend.latest()
    assert m is not None
    # The emulator holds the pendulum at θ0 = 0.02 rad; one count is 2π/10000 rad.
    assert m.theta == pytest.approx(0.02, abs=2 * math.pi / 10000)
    assert m.wheel_angle == pytest.approx(0.0, abs=2 * math.pi / 4096)


def test_frames_on_the_bus_decode_with_the_canopen_packages_own_pdo_maps(
    stepped: Stepped,
) -> None:
    stepped.enable()
    stepped.run(50, current=1.0)
    network = canopen.Network()
    drive = network.add_node(1, str(EDS / "rwp-cia402-drive.eds"))
    encoder = network.add_node(2, str(EDS / "rwp-cia406-encoder.eds"))
    drive.tpdo.read(from_od=True)
    drive.rpdo.read(from_od=True)
    encoder.tpdo.read(from_od=True)
    for message in stepped.to_host + stepped.to_drive:
        network.notify(message.arbitration_id, bytearray(message.data), message.timestamp)
    status = drive.tpdo[2]["Statusword"].raw
    assert drive_state(status) == DriveState.OPERATION_ENABLED
    rated = 0.0369 * 5.0  # the emulator's 0x6076 [N·m]
    demand = drive.tpdo[2]["Torque demand"].raw * rated / 1000.0 / 0.0369
    commanded = drive.rpdo[1]["Target torque"].raw * rated / 1000.0 / 0.0369
    # Twin +1 A is drive −1 A (the rig's sign); ‰ of 0.1845 N·m quantises to 5 mA.
    assert commanded == pytest.approx(-1.0, abs=0.005)
    assert demand == pytest.approx(commanded, abs=1e-12)
    counts = encoder.tpdo[1]["Position value"].raw
    assert counts in range(0, 1 << 32)
    assert drive.tpdo[1]["Position actual value"].raw in range(-(1 << 31), 1 << 31)


def test_round_trip_matches_the_quantised_set_point(stepped: Stepped) -> None:
    stepped.enable()
    stepped.run(50, current=0.7)
    assert stepped.backend.round_trip.count >= 45, "every SYNC echoes the last set-point"


def test_a_refused_sdo_write_names_the_step_and_the_drives_answer(stepped: Stepped) -> None:
    stepped.emulator.drive.supported_modes = frozenset({4})  # no CST on this drive
    stepped.run(100)
    stepped.backend.arm()
    with pytest.raises(
        DriveFaultError,
        match=r"arming the wheel drive \(node 1\): step 'mode of operation: 0x6060:00 = 10': "
        r"abort 0x06090030 \(Value range of parameter exceeded\)",
    ):
        stepped.run(100)


def test_a_drive_that_stays_in_fault_times_out_naming_the_step() -> None:
    stepped = Stepped(_rig(startup_timeout=0.1))
    stepped.run(100)
    stepped.emulator.drive.fault(0x2310)
    stepped.emulator.drive.control = lambda word: None  # deaf to the fault reset
    stepped.backend.arm()
    with pytest.raises(DriveFaultError, match=r"did not leave FAULT within 0.1 s"):
        stepped.run(200)
    stepped.close()


def test_a_silent_twin_trips_the_drives_consumer_heartbeat(stepped: Stepped) -> None:
    stepped.enable()
    stepped.run(20, current=0.5)
    stepped.host_alive = False
    frozen_at = stepped.t
    for _ in range(200):
        stepped.step()
        if stepped.emulator.drive.state == DriveState.FAULT:
            break
    emulator = stepped.emulator
    assert emulator.stats.watchdog_trips == 1
    # The host's last heartbeat went out up to one heartbeat period (10 ms) before the
    # freeze; the drive must fault within its 50 ms consumer time of it, to a tick.
    assert stepped.t - frozen_at <= 0.050 + TICK
    assert emulator._drive_current() == 0.0
    emcy = [m for m in stepped.to_host if m.arbitration_id == 0x081]
    assert emcy and int.from_bytes(emcy[-1].data[:2], "little") == 0x8130
    stepped.host_alive = True
    with pytest.raises(DriveFaultError, match=r"emergency: 0x8130 heartbeat consumer timeout"):
        stepped.run(5)


def test_the_drive_limits_torque_to_its_current_limit() -> None:
    rig = _rig()
    rig = dataclasses.replace(rig, wheel=dataclasses.replace(rig.wheel, current_limit=2.0))
    stepped = Stepped(rig)
    stepped.enable()
    protocol = stepped.backend.protocol
    assert isinstance(protocol, CanopenProtocol)
    # Past the backend's own clamp: the set-point frame itself asks for 4 A.
    stepped.host_bus.send(protocol.current_frame(1, 4.0))
    stepped.host_bus.send(can.Message(arbitration_id=0x80, data=b"", is_extended_id=False))
    stepped.step()
    assert abs(stepped.emulator._drive_current()) == pytest.approx(2.0, rel=1e-3)
    stepped.close()


def test_close_sends_zero_torque_then_quick_stop(stepped: Stepped) -> None:
    stepped.enable()
    stepped.run(20, current=1.0)
    stepped.backend.close()
    stepped.step()
    stepped.step()
    assert stepped.emulator.drive.state == DriveState.QUICK_STOP_ACTIVE
    assert stepped.emulator._drive_current() == 0.0
    last = [m for m in stepped.to_drive if m.arbitration_id in (0x201, 0x601)][-3:]
    assert last[0].arbitration_id == 0x201 and bytes(last[0].data) == b"\0\0", "zero first"
    assert last[1].data[4] == 0x02, "then quick stop"
    assert last[2].data[1:3] == b"\x16\x10" and bytes(last[2].data[4:8]) == bytes(4), (
        "then the consumer heartbeat off"
    )


def test_injected_error_is_an_emergency_fault_with_its_name() -> None:
    stepped = Stepped(_rig(), error_after=0.02)
    stepped.enable()
    with pytest.raises(DriveFaultError, match=r"wheel node 1 sent an emergency: 0xFF01"):
        stepped.run(100)
    stepped.close()


def test_garbage_lands_in_the_counter_it_is_labelled_with() -> None:
    rig = _rig()
    protocol = CanopenProtocol(rig)
    garbage = CanopenGarbage(emulator_for_rig(rig).config, seed=3)
    seen = set()
    for _ in range(500):
        reason, frame = garbage.frame()
        seen.add(reason)
        with pytest.raises(MalformedFrame) as caught:
            protocol.decode(frame)
        assert caught.value.reason == reason, frame
    assert len(seen) == 5


def test_canopen_rig_files_are_validated() -> None:
    with pytest.raises(CanConfigError, match=r"\[safety\] shutdown: expected one of shutdown"):
        _rig_with(safety={"shutdown": "idle"})
    with pytest.raises(CanConfigError, match=r"\[wheel\] node: 0 is outside \[1, 127\]"):
        _rig_with(wheel={"node": 0})
    with pytest.raises(CanConfigError, match=r"\[canopen\] host_node: 1 is a drive's node id"):
        _rig_with(canopen={"host_node": 1})
    with pytest.raises(CanConfigError, match=r"\[pendulum\] node: 2 is not the wheel's node"):
        _rig_with(pendulum={"source": "auxiliary"})


def _rig_with(**changes: dict[str, object]) -> Rig:
    import tomllib

    from rwp_twin.can.rig import rig_from_dict

    data = tomllib.loads(EPOS4.read_text(encoding="utf-8"))
    for section, values in changes.items():
        data.setdefault(section, {}).update(values)
    return rig_from_dict(data, EPOS4)


EPOS2 = HARDWARE / "emulated-epos2.toml"


def test_epos2_current_mode_sets_milliamps_and_reads_the_auxiliary_encoder() -> None:
    stepped = Stepped(_rig(EPOS2))
    stepped.run(100)
    m = stepped.backend.latest()
    assert m is not None and m.theta == pytest.approx(0.02, abs=2 * math.pi / 10000)
    stepped.enable()
    assert stepped.emulator.drive.mode == -3
    stepped.run(30, current=0.25)
    rpdo = [m for m in stepped.to_drive if m.arbitration_id == 0x201][-1]
    # Twin +0.25 A is drive −250 mA; the RPDO is 4 bytes: set-point, then padding.
    assert bytes(rpdo.data) == (-250).to_bytes(2, "little", signed=True) + b"\0\0"
    assert stepped.emulator._drive_current() == pytest.approx(-0.25)
    assert not any(m.arbitration_id == 0x080 for m in stepped.to_drive), "no SYNC in this mode"
    assert stepped.backend.round_trip.count > 0
    stepped.close()


def test_the_authors_rig_file_describes_their_set_up() -> None:
    rig = load_rig(HARDWARE / "authors-rig-epos2.toml")
    assert (rig.protocol, rig.wheel.node, rig.wheel.counts_per_rev) == ("epos2-current", 1, 48)
    protocol = CanopenProtocol(rig)
    assert [p.cob_id(1) for p in protocol.drive_pdos[:2]] == [0x201, 0x181]
    assert protocol.drive_pdos[0].size == 4 and protocol.drive_pdos[1].size == 6
    assert protocol.cycle_frames(0.0) == [], "no SYNC, no heartbeat"


def test_can_check_lists_nmt_state_statusword_identity_and_emergencies() -> None:
    import threading

    from rwp_twin.can.emulator_core import run_emulator
    from rwp_twin.can.inventory import check_rig

    rig = _rig()
    emulator = emulator_for_rig(rig, None, 1)
    emulator._fault(0x2310, 0.0)  # an over-current latched before anyone listens
    drive_bus = can.Bus(interface="virtual", channel=rig.bus.channel)
    host_bus = can.Bus(interface="virtual", channel=rig.bus.channel)
    stop = threading.Event()
    thread = threading.Thread(
        target=run_emulator, args=(emulator, drive_bus), kwargs={"stop": stop}
    )
    try:
        thread.start()
        # Two heartbeat periods: the EMCY goes out at the emulator's start, before the
        # listener may have drained it; the statusword read says FAULT either way.
        inventory = check_rig(rig, 0.25, host_bus)
    finally:
        stop.set()
        thread.join(5)
        drive_bus.shutdown()
        host_bus.shutdown()
    wheel, encoder = inventory.nodes[1], inventory.nodes[2]
    assert wheel.nmt == encoder.nmt == "PRE-OPERATIONAL"
    assert wheel.identity == {
        "vendor_id": 0, "product_code": 0x402, "revision": 0x10000, "serial": 1,
    }  # fmt: skip
    assert encoder.identity is not None and encoder.identity["product_code"] == 0x406
    assert drive_state(wheel.answers["statusword"]) == DriveState.FAULT
    assert "statusword" not in encoder.answers, "an encoder has no statusword"
    assert not any("host commands" in p for p in inventory.problems), (
        "our own identity requests are not another controller"
    )


def test_the_drive_watches_the_node_the_twin_sends_its_heartbeat_from() -> None:
    """K1: the consumer entry the twin writes names its own heartbeat's node and the rig's
    time exactly (100 s with host node 2 once became "node 3, 34 464 ms")."""
    from rwp_twin.can.canopen.heartbeat import consumer_fields

    rig = dataclasses.replace(_rig(), canopen=dataclasses.replace(_rig().canopen, host_node=5))
    stepped = Stepped(rig)
    try:
        stepped.enable()
        stepped.run(30)
    finally:
        stepped.close()
    writes = [
        int.from_bytes(m.data[4:8], "little")
        for m in stepped.to_drive
        if m.arbitration_id == 0x600 + rig.wheel.node and bytes(m.data[1:4]) == b"\x16\x10\x01"
    ]
    armed = [w for w in writes if w]  # the set-up and the exit write 0 (consumer off)
    assert armed and {consumer_fields(w) for w in armed} == {(5, 50)}
    heartbeats = {m.arbitration_id for m in stepped.to_drive if m.arbitration_id >= 0x700}
    assert heartbeats == {0x705}


def test_the_emulated_drive_watches_the_node_its_consumer_entry_names() -> None:
    """As a real drive: a heartbeat from another node does not feed the consumer."""
    from rwp_twin.can.canopen.heartbeat import consumer_heartbeat

    emulator = emulator_for_rig(_rig(), FaultPlan(), 1)
    emulator.start(0.0)
    beat = can.Message(arbitration_id=0x77F, data=b"\x05", is_extended_id=False)
    emulator.drive_node.store(0x1016, 1, consumer_heartbeat(3, 0.05))
    emulator.handle(beat, 0.01)
    assert emulator._consumer_deadline() is None
    emulator.drive_node.store(0x1016, 1, consumer_heartbeat(127, 0.05))
    emulator.handle(beat, 0.02)
    assert emulator._consumer_deadline() == pytest.approx(0.07, abs=1e-12)


def test_arming_a_rig_with_no_drive_side_watchdog_is_in_the_backends_record() -> None:
    """K2: the summary's events say it too, not only the CLI's warning before the loop."""
    base = _rig(EPOS2)
    rig = dataclasses.replace(
        base,
        wheel=dataclasses.replace(base.wheel, watchdog_timeout=0.0),
        canopen=dataclasses.replace(base.canopen, host_heartbeat_period=0.0),
    )
    assert rig.drive_watchdog_off
    stepped = Stepped(rig)
    try:
        stepped.enable()
    finally:
        stepped.close()
    said = [what for _, what in stepped.backend.events if "no drive-side watchdog" in what]
    assert said == ["armed with no drive-side watchdog: a killed loop leaves the last current"]
    assert stepped.emulator.drive_node.get(0x1016, 1) == 0  # and the drive was told none
