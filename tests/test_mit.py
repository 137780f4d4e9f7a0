"""The MIT-mode family: the packed frames against hand-packed bytes, the host side through
the CAN backend, the CAN timeout and faults, the unwrapped position, garbage, rig files."""

from __future__ import annotations

import math
import tomllib
from collections.abc import Iterator

import can
import pytest

from rwp_twin.can.backend import ENABLED, DriveFaultError
from rwp_twin.can.errors import CanConfigError, MalformedFrame
from rwp_twin.can.mit.codec import (
    ENTER_MOTOR_MODE,
    EXIT_MOTOR_MODE,
    MODELS,
    MitCommand,
    MitReply,
    pack_command,
    pack_reply,
    unpack_command,
    unpack_reply,
)
from rwp_twin.can.mit.garbage import MitGarbage
from rwp_twin.can.mit.protocol import MitProtocol
from rwp_twin.can.protocol import EncoderEstimate
from rwp_twin.can.rig import Rig, load_rig, rig_from_dict
from tests.stepped_drives import HARDWARE, SteppedDrives, virtual_rig

TAU = 2 * math.pi
RIG_FILE = HARDWARE / "emulated-ak.toml"
AK80_9 = MODELS["AK80-9"]
K = 0.0369


@pytest.fixture
def stepped() -> Iterator[SteppedDrives]:
    rig = SteppedDrives(virtual_rig("emulated-ak"))
    yield rig
    rig.close()


def test_a_zero_command_packs_to_the_middle_of_every_range() -> None:
    # p: 12.5 of 25 rad → 32767.5 → 32768; v, t: half of 4095 → 2048; kp = kd = 0.
    data = pack_command(AK80_9, MitCommand(0.0, 0.0, 0.0, 0.0, 0.0))
    assert data == bytes([0x80, 0x00, 0x80, 0x00, 0x00, 0x00, 0x08, 0x00])


def test_commands_and_replies_unpack_to_within_one_step() -> None:
    command = MitCommand(-3.1, 12.0, 250.0, 1.25, -17.0)
    back = unpack_command(AK80_9, pack_command(AK80_9, command))
    steps = (25 / 65535, 100 / 4095, 500 / 4095, 5 / 4095, 36 / 4095)
    for got, want, step in zip(
        (back.position, back.velocity, back.kp, back.kd, back.torque),
        (command.position, command.velocity, command.kp, command.kd, command.torque),
        steps,
        strict=True,
    ):
        assert abs(got - want) <= step / 2 + 1e-12
    reply = unpack_reply(AK80_9, pack_reply(AK80_9, MitReply(3, 1.0, -2.0, 0.5, -5, 7)))
    assert (reply.node, reply.temperature, reply.error) == (3, -5, 7)
    assert reply.position == pytest.approx(1.0, abs=25 / 65535)
    assert reply.torque == pytest.approx(0.5, abs=36 / 4095)


def test_arming_enters_motor_mode_and_sends_torque_with_zero_gains(
    stepped: SteppedDrives,
) -> None:
    stepped.run(5)
    m = stepped.backend.latest()
    assert m is not None and m.theta == pytest.approx(0.02, abs=TAU / 10000)
    stepped.enable()
    assert ENTER_MOTOR_MODE in [bytes(f.data) for f in stepped.to_drive]
    stepped.run(20, current=1.0)
    wheel = stepped.emulator.wheel
    assert wheel.motor_mode
    c = wheel.command
    assert (c.kp, c.kd) == (0.0, 0.0)
    sent = stepped.backend.protocol.as_sent(-1.0)  # drive direction: the rig's sign is −1
    assert c.torque == pytest.approx(K * sent, abs=1e-12)
    assert abs(sent + 1.0) <= 36 / 4095 / K / 2, "within half a torque step of −1 A"
    assert stepped.backend.round_trip.count >= 15
    stepped.backend.disarm()
    stepped.step(1e-3)
    assert not wheel.motor_mode
    wheel_frames = [bytes(f.data) for f in stepped.to_drive if f.arbitration_id == 1]
    assert wheel_frames[-1] == EXIT_MOTOR_MODE


def test_a_stalled_twin_is_taken_out_of_motor_mode_by_the_can_timeout(
    stepped: SteppedDrives,
) -> None:
    stepped.enable()
    stepped.run(10, current=0.5)
    for _ in range(80):  # the loop stalls for 80 ms; the actuator's CAN timeout is 50 ms
        stepped.step(1e-3)
    assert not stepped.emulator.wheel.motor_mode
    assert stepped.emulator.stats.watchdog_trips == 1
    with pytest.raises(DriveFaultError, match=r"left closed loop: now TIMED_OUT"):
        for _ in range(5):
            stepped.tick(0.5)


def test_an_injected_error_is_a_drive_fault_named_by_its_code() -> None:
    stepped = SteppedDrives(virtual_rig("emulated-ak"), error_after=0.02)
    stepped.enable()
    with pytest.raises(DriveFaultError, match=r"OVER_CURRENT"):
        stepped.run(100, current=0.2)
    stepped.close()


def test_the_wheel_position_is_unwrapped_over_many_turns() -> None:
    protocol = MitProtocol({1: AK80_9}, K, 0.05, wheel=1)
    seen = []
    for step in range(80):  # 1 rad per reply, through the ±12.5 rad wrap three times
        wrapped = (step + 12.5) % 25.0 - 12.5
        data = pack_reply(AK80_9, MitReply(1, wrapped, 0.0, 0.0))
        events = protocol.decode(can.Message(arbitration_id=0, data=data, is_extended_id=False))
        seen += [e.position for e in events if isinstance(e, EncoderEstimate)]
    assert seen == pytest.approx([float(s) for s in range(80)], abs=25 / 65535)


def test_garbage_lands_in_the_counter_it_is_labelled_with() -> None:
    protocol = MitProtocol({1: AK80_9, 2: AK80_9}, K, 0.05, wheel=1, pendulum=2)
    garbage = MitGarbage({1: AK80_9, 2: AK80_9}, seed=3)
    seen = set()
    for _ in range(500):
        reason, frame = garbage.frame()
        seen.add(reason)
        with pytest.raises(MalformedFrame) as caught:
            protocol.decode(frame)
        assert caught.value.reason == reason, frame
    assert seen == {"wrong_dlc", "unknown_node", "extended_id", "fd_frame"}


def test_ten_thousand_malformed_frames_are_counted_and_the_rig_stays_enabled() -> None:
    stepped = SteppedDrives(virtual_rig("emulated-ak"), garbage_rate=20_000.0,
                            garbage_count=10_000)  # fmt: skip
    stepped.enable()
    stepped.run(600)
    assert sum(stepped.emulator.stats.garbage.values()) == 10_000
    frames = stepped.backend.pump.counters
    assert dict(frames.malformed) == dict(stepped.emulator.stats.garbage)
    assert sum(frames.malformed.values()) == 10_000
    assert stepped.backend.state == ENABLED and stepped.emulator.wheel.motor_mode
    stepped.close()


def _rig_with(**changes: dict[str, object]) -> Rig:
    data = tomllib.loads(RIG_FILE.read_text(encoding="utf-8"))
    for section, values in changes.items():
        data.setdefault(section, {}).update(values)
    return rig_from_dict(data, RIG_FILE)


def test_mit_rig_files_are_validated_with_one_line_naming_file_and_key() -> None:
    rig = load_rig("emulated-ak")
    assert (rig.protocol, rig.wheel.model, rig.pendulum.model) == ("mit", "AK80-9", "AK80-9")
    with pytest.raises(CanConfigError, match=r"emulated-ak.toml: \[wheel\] model: unknown "
                                             r"MIT-mode model 'AK99-1' \(known: AK10-9, "):
        _rig_with(wheel={"model": "AK99-1"})
    with pytest.raises(CanConfigError, match=r"emulated-ak.toml: \[pendulum\] model: missing"):
        data = tomllib.loads(RIG_FILE.read_text(encoding="utf-8"))
        del data["pendulum"]["model"]
        rig_from_dict(data, RIG_FILE)
    with pytest.raises(CanConfigError, match=r"\[wheel\] node: 0 is outside \[1, 127\]"):
        _rig_with(wheel={"node": 0})
    with pytest.raises(CanConfigError, match=r"\[wheel\] speed_limit: 60 rad/s is beyond the "
                                             r"AK80-9's velocity range ±50 rad/s"):
        _rig_with(wheel={"speed_limit": 60.0})
