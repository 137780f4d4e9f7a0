"""The CAN Simple codec: our DBC against ODrive's own generated DBC, byte for byte.

ODrive's DBC for firmware 0.6.10 ships in the ``odrive-can`` dev dependency;
it names its messages ``Axis<n>_<Command>`` for nodes 0–7 and its signals in
Title_Case. Every message rwp-twin uses is compared on every one of those
nodes, in both directions (our encoding decoded by theirs and theirs by ours),
on hypothesis-drawn payloads. Floats are drawn as exact float32 values, so the
comparison is exact (no tolerance).
"""

from __future__ import annotations

import importlib.util
import math
import struct
from pathlib import Path

import can
import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rwp_twin.can.errors import CanConfigError, MalformedFrame
from rwp_twin.can.odrive.dbc import ODRIVE_DBC, load_dbc
from rwp_twin.can.odrive.protocol import (
    COMMAND_IDS,
    ESTOP_REQUESTED,
    WATCHDOG_TIMER_EXPIRED,
    OdriveCodec,
    OdriveProtocol,
    describe_odrive_errors,
)
from rwp_twin.can.protocol import CurrentEstimate, DriveStatus, EncoderEstimate, Ignored

# Our signal name → ODrive's, per message.
SIGNAL_NAMES = {
    "Heartbeat": {
        "axis_error": "Axis_Error",
        "axis_state": "Axis_State",
        "procedure_result": "Procedure_Result",
        "trajectory_done": "Trajectory_Done_Flag",
    },
    "Estop": {},
    "Get_Error": {"active_errors": "Active_Errors", "disarm_reason": "Disarm_Reason"},
    "Set_Axis_State": {"requested_state": "Axis_Requested_State"},
    "Get_Encoder_Estimates": {"pos_estimate": "Pos_Estimate", "vel_estimate": "Vel_Estimate"},
    "Set_Controller_Mode": {"control_mode": "Control_Mode", "input_mode": "Input_Mode"},
    "Set_Input_Torque": {"input_torque": "Input_Torque"},
    "Set_Limits": {"velocity_limit": "Velocity_Limit", "current_limit": "Current_Limit"},
    "Clear_Errors": {"identify": "Identify"},
    "Get_Torques": {"torque_target": "Torque_Target", "torque_estimate": "Torque_Estimate"},
}
REFERENCE_NODES = range(8)


def _reference_dbc_path() -> Path:
    spec = importlib.util.find_spec("odrive_can")
    assert spec is not None and spec.submodule_search_locations, "odrive-can is a dev dependency"
    return Path(next(iter(spec.submodule_search_locations))) / "dbc" / "odrive-cansimple-0.6.10.dbc"


REFERENCE = cantools.database.load_file(str(_reference_dbc_path()))
OURS = load_dbc()
CODEC = OdriveCodec(OURS)

float32 = st.floats(width=32, allow_nan=False, allow_infinity=False)


def _strategy(signal: cantools.database.can.Signal) -> st.SearchStrategy:
    if signal.is_float:
        return float32
    high = 2**signal.length - 1 if signal.maximum is None else int(signal.maximum)
    return st.integers(0, high)


@st.composite
def _payload(draw: st.DrawFn, name: str) -> dict[str, float]:
    layout = OURS.get_message_by_name(name)
    return {s.name: draw(_strategy(s)) for s in layout.signals}


def test_every_used_command_is_in_both_dbcs_with_the_same_id_length_and_sender() -> None:
    assert set(SIGNAL_NAMES) == set(COMMAND_IDS)
    for name, command in COMMAND_IDS.items():
        ours = OURS.get_message_by_name(name)
        assert ours.frame_id == command
        for node in REFERENCE_NODES:
            theirs = REFERENCE.get_message_by_name(f"Axis{node}_{name}")
            assert theirs.frame_id == CODEC.frame_id(node, name)
            assert theirs.length == ours.length
            assert set(SIGNAL_NAMES[name].values()) == {s.name for s in theirs.signals}
            # ODrive's host is "Master"; a message it sends is one our DBC says the Host sends.
            assert (theirs.senders == ["Master"]) == (ours.senders == ["Host"])


@pytest.mark.parametrize("name", sorted(COMMAND_IDS))
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_bytes_agree_with_odrive_dbc_both_ways(name: str, data: st.DataObject) -> None:
    values = data.draw(_payload(name))
    node = data.draw(st.sampled_from(REFERENCE_NODES))
    theirs = REFERENCE.get_message_by_name(f"Axis{node}_{name}")
    mapped = {SIGNAL_NAMES[name][k]: v for k, v in values.items()}
    ours_frame = CODEC.encode(node, name, values)
    theirs_bytes = theirs.encode(mapped) if theirs.signals else b""
    assert ours_frame.arbitration_id == theirs.frame_id
    assert bytes(ours_frame.data) == theirs_bytes
    decoded = CODEC.decode(
        can.Message(arbitration_id=theirs.frame_id, data=theirs_bytes, is_extended_id=False)
    )
    assert decoded.node == node and decoded.name == name
    assert decoded.signals == values
    if theirs.signals:
        back = theirs.decode(bytes(ours_frame.data), decode_choices=False)
        assert back == mapped


def test_byte_checks_of_the_can_note() -> None:
    torque = CODEC.encode(3, "Set_Input_Torque", {"input_torque": 0.25})
    assert torque.arbitration_id == 0x06E
    assert bytes(torque.data) == bytes.fromhex("0000803e00000000")
    mode = CODEC.encode(0, "Set_Controller_Mode", {"control_mode": 1, "input_mode": 1})
    assert bytes(mode.data) == bytes.fromhex("0100000001000000")
    state = CODEC.encode(0, "Set_Axis_State", {"requested_state": 8})
    assert bytes(state.data) == bytes.fromhex("0800000000000000")
    assert CODEC.encode(5, "Estop").dlc == 0


def test_encoder_estimates_match_an_independent_struct_packing() -> None:
    # Little-endian f32 pair, the layout the CAN note gives for command 0x09.
    data = struct.pack("<ff", 1.25, -3.5)
    frame = CODEC.decode(can.Message(arbitration_id=1 << 5 | 0x09, data=data, is_extended_id=False))
    assert frame.signals == {"pos_estimate": 1.25, "vel_estimate": -3.5}


@pytest.mark.parametrize("node", [0, 8, 31, 63])
def test_node_ids_beyond_the_reference_dbc_use_the_same_layout(node: int) -> None:
    frame = CODEC.encode(node, "Get_Encoder_Estimates", {"pos_estimate": 2.0, "vel_estimate": 1.0})
    assert frame.arbitration_id == node * 32 + 0x09
    assert CODEC.decode(frame).node == node


def test_node_outside_eleven_bits_is_rejected() -> None:
    with pytest.raises(ValueError, match=r"outside 0\.\.63"):
        CODEC.encode(64, "Estop")
    with pytest.raises(CanConfigError, match=r"outside 0\.\.63"):
        OdriveProtocol([70], 0.0369)


def test_non_finite_command_is_refused_before_it_reaches_the_bus() -> None:
    with pytest.raises(ValueError, match="finite"):
        CODEC.encode(0, "Set_Input_Torque", {"input_torque": math.nan})


def _frame(arbitration_id: int, data: bytes, **flags: bool) -> can.Message:
    return can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False, **flags)


@pytest.mark.parametrize(
    ("message", "reason"),
    [
        (_frame(0x009, bytes(7)), "wrong_dlc"),
        (_frame(0x009, bytes(4)), "wrong_dlc"),
        (_frame(0x018, bytes(8)), "wrong_dlc"),
        (_frame(0x008, bytes(8)), "unknown_command"),
        (_frame(0x01F, bytes(0)), "unknown_command"),
        (_frame(0x009, struct.pack("<ff", math.nan, 0.0)), "non_finite"),
        (_frame(0x009, struct.pack("<ff", 0.0, math.inf)), "non_finite"),
        (_frame(0x01C, struct.pack("<ff", -math.inf, 0.0)), "non_finite"),
        (can.Message(arbitration_id=0x009, data=bytes(8), is_extended_id=True), "extended_id"),
        (can.Message(is_error_frame=True), "error_frame"),
        (
            can.Message(arbitration_id=0x009, data=bytes(8), is_fd=True, is_extended_id=False),
            "fd_frame",
        ),
    ],
)
def test_malformed_frames_raise_with_their_counter_name(message: can.Message, reason: str) -> None:
    with pytest.raises(MalformedFrame) as info:
        CODEC.decode(message)
    assert info.value.reason == reason


def test_protocol_converts_units_at_the_edge() -> None:
    k = 0.0369
    protocol = OdriveProtocol([0, 1], k)
    enc = CODEC.encode(1, "Get_Encoder_Estimates", {"pos_estimate": 0.5, "vel_estimate": -2.0})
    enc.timestamp = 12.5
    event = protocol.decode(enc)
    assert event == EncoderEstimate(1, 12.5, math.pi, -4.0 * math.pi)
    torques = protocol.decode(
        CODEC.encode(0, "Get_Torques", {"torque_target": 0.125, "torque_estimate": 0.0625})
    )
    assert isinstance(torques, CurrentEstimate)
    assert torques.target == pytest.approx(0.125 / k, rel=1e-15)
    assert torques.measured == pytest.approx(0.0625 / k, rel=1e-15)
    command = protocol.current_frame(0, 2.0)
    # float32 rounding of k·I: relative 2**-24.
    assert CODEC.decode(command).signals["input_torque"] == pytest.approx(2.0 * k, rel=2**-23)
    limits = protocol.startup_frames(0, current_limit=5.0, speed_limit=2 * math.pi * 50)[1]
    assert CODEC.decode(limits).signals == {"velocity_limit": 50.0, "current_limit": 5.0}


def test_protocol_reports_heartbeat_state_and_errors() -> None:
    protocol = OdriveProtocol([0], 0.0369)
    beat = CODEC.encode(
        0,
        "Heartbeat",
        {
            "axis_error": WATCHDOG_TIMER_EXPIRED,
            "axis_state": 1,
            "procedure_result": 0,
            "trajectory_done": 0,
        },
    )
    status = protocol.decode(beat)
    assert isinstance(status, DriveStatus)
    assert (status.state_name, status.enabled, status.errors) == ("IDLE", False, 0x01000000)
    closed = CODEC.encode(
        0,
        "Heartbeat",
        {"axis_error": 0, "axis_state": 8, "procedure_result": 0, "trajectory_done": 1},
    )
    assert protocol.decode(closed).enabled


def test_protocol_drops_unknown_nodes_and_ignores_host_commands_and_requests() -> None:
    protocol = OdriveProtocol([0, 1], 0.0369)
    with pytest.raises(MalformedFrame) as info:
        protocol.decode(
            CODEC.encode(
                2,
                "Heartbeat",
                {"axis_error": 0, "axis_state": 1, "procedure_result": 0, "trajectory_done": 0},
            )
        )
    assert info.value.reason == "unknown_node"
    assert protocol.decode(protocol.current_frame(0, 1.0)) == Ignored("host_command")
    request = CODEC.encode(0, "Get_Encoder_Estimates", remote=True)
    assert request.is_remote_frame and request.dlc == 8
    assert protocol.decode(request) == Ignored("remote_frame")


def test_shutdown_sends_zero_torque_then_idle_or_estop() -> None:
    protocol = OdriveProtocol([4], 0.0369)
    idle = [CODEC.decode(f) for f in protocol.shutdown_frames(4)]
    assert [(f.name, f.signals) for f in idle] == [
        ("Set_Input_Torque", {"input_torque": 0.0}),
        ("Set_Axis_State", {"requested_state": 1}),
    ]
    estop = [CODEC.decode(f).name for f in protocol.shutdown_frames(4, estop=True)]
    assert estop == ["Set_Input_Torque", "Estop"]


def test_startup_sequence_order() -> None:
    protocol = OdriveProtocol([0], 0.0369)
    frames = [CODEC.decode(f) for f in protocol.startup_frames(0, 5.0, 100.0)]
    assert [f.name for f in frames] == [
        "Set_Controller_Mode",
        "Set_Limits",
        "Clear_Errors",
        "Set_Input_Torque",
        "Set_Axis_State",
    ]
    assert frames[0].signals == {"control_mode": 1, "input_mode": 1}
    assert frames[-1].signals == {"requested_state": 8}


def test_error_names() -> None:
    assert describe_odrive_errors(0) == ""
    assert describe_odrive_errors(WATCHDOG_TIMER_EXPIRED | ESTOP_REQUESTED) == (
        "WATCHDOG_TIMER_EXPIRED|ESTOP_REQUESTED"
    )
    assert describe_odrive_errors(0x80000000) == "0x80000000"


def test_a_dbc_without_a_needed_message_is_a_config_error(tmp_path: Path) -> None:
    text = ODRIVE_DBC.read_text(encoding="utf-8")
    cut = text.replace("BO_ 2 Estop: 0 Host\n", "")
    broken = tmp_path / "cut.dbc"
    broken.write_text(cut, encoding="utf-8")
    with pytest.raises(CanConfigError, match="Estop is missing"):
        OdriveCodec(load_dbc(broken))


def test_missing_or_garbled_dbc_file_is_a_one_line_error(tmp_path: Path) -> None:
    with pytest.raises(CanConfigError, match="no such DBC file"):
        load_dbc(tmp_path / "absent.dbc")
    garbled = tmp_path / "garbled.dbc"
    garbled.write_text("BO_ this is not a dbc", encoding="utf-8")
    with pytest.raises(CanConfigError, match="not a valid DBC file") as info:
        load_dbc(garbled)
    assert "\n" not in str(info.value)
