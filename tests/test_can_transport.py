"""Bus transport: opening adapters with one-line errors, and the receive pump's counting."""

from __future__ import annotations

import itertools
import time
from collections import Counter

import can
import pytest

from rwp_twin.can.errors import CanBusError
from rwp_twin.can.odrive.garbage import GARBAGE_KINDS, GarbageGenerator
from rwp_twin.can.odrive.protocol import OdriveCodec, OdriveProtocol
from rwp_twin.can.protocol import EncoderEstimate
from rwp_twin.can.transport import BusConfig, ReceivePump, close_bus, open_bus, send_frame

_channels = itertools.count()
CODEC = OdriveCodec()


def _channel() -> str:
    return f"rwp-test-transport-{next(_channels)}"


def _encoder(node: int, pos: float, vel: float = 0.0) -> can.Message:
    return CODEC.encode(node, "Get_Encoder_Estimates", {"pos_estimate": pos, "vel_estimate": vel})


def test_unknown_interface_names_the_known_ones() -> None:
    with pytest.raises(CanBusError, match="unknown CAN interface 'sockcan'") as info:
        open_bus(BusConfig("sockcan", "can0"))
    assert "socketcan" in str(info.value) and "\n" not in str(info.value)


@pytest.mark.parametrize(
    ("config", "needle"),
    [
        # This sandbox has no AF_CAN, so SocketCAN itself is the missing adapter.
        (BusConfig("socketcan", "can0", 1_000_000), "cannot open CAN bus socketcan can0"),
        (BusConfig("pcan", "PCAN_USBBUS1", 1_000_000), "cannot open CAN bus pcan PCAN_USBBUS1"),
        (BusConfig("slcan", "/dev/ttyACM97", 1_000_000), "cannot open CAN bus slcan"),
    ],
)
def test_a_missing_adapter_is_one_line_not_a_traceback(config: BusConfig, needle: str) -> None:
    try:
        bus = open_bus(config)
    except CanBusError as exc:
        assert needle in str(exc)
        assert "\n" not in str(exc)
    else:  # a machine that has this adapter: nothing to check here
        close_bus(bus)
        pytest.skip(f"{config.interface} adapter present")


def test_bitrate_is_not_passed_to_simulated_interfaces() -> None:
    bus = open_bus(BusConfig("virtual", _channel(), bitrate=1_000_000))
    close_bus(bus)
    assert "bit/s" not in BusConfig("virtual", "x", bitrate=1_000_000).describe()
    assert "1000000 bit/s" in BusConfig("socketcan", "can0", bitrate=1_000_000).describe()


class _BrokenBus(can.BusABC):
    """A bus whose every operation fails the way a bus-off adapter does."""

    def __init__(self) -> None:
        super().__init__(channel="broken")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        raise can.CanOperationError("Transmit buffer full [Error Code 105]")

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        raise can.CanOperationError("Network is down [Error Code 100]")


def test_send_failure_is_a_one_line_bus_error() -> None:
    bus = _BrokenBus()
    with pytest.raises(CanBusError, match=r"CAN send of 0x029 failed: Transmit buffer full"):
        send_frame(bus, _encoder(1, 0.0))
    bus.shutdown()


def test_receive_failure_is_recorded_not_raised() -> None:
    bus = _BrokenBus()
    pump = ReceivePump(bus, OdriveProtocol([0], 0.0369).decode)
    assert pump.drain() == []
    assert pump.bus_error == "CAN receive failed: Network is down [Error Code 100]"
    assert pump.drain() == []  # stays quiet once failed
    bus.shutdown()


def test_pump_decodes_counts_and_moves_timestamps_to_the_loop_clock() -> None:
    channel = _channel()
    tx, rx = (
        can.Bus(interface="virtual", channel=channel),
        can.Bus(interface="virtual", channel=channel),
    )
    protocol = OdriveProtocol([0, 1], 0.0369)
    # A loop clock 1000 s ahead of the monotonic clock: stamps must follow it.
    pump = ReceivePump(rx, protocol.decode, clock=lambda: time.monotonic() + 1000.0)
    sent_at = time.monotonic() + 1000.0
    tx.send(_encoder(1, 0.25, 1.0))
    tx.send(protocol.current_frame(0, 1.0))  # a host command: ignored, not feedback
    tx.send(can.Message(arbitration_id=0x029, data=bytes(3), is_extended_id=False))
    events = pump.drain()
    assert len(events) == 1 and isinstance(events[0], EncoderEstimate)
    assert events[0].position == pytest.approx(0.25 * 2 * 3.141592653589793)
    # virtual stamps at send time: within a few ms of the loop-clock send time
    assert abs(events[0].timestamp - sent_at) < 0.05
    assert pump.counters.decoded == 1
    assert pump.counters.ignored == Counter(host_command=1)
    assert pump.counters.malformed == Counter(wrong_dlc=1)
    assert pump.counters.total == 3
    close_bus(tx), close_bus(rx)


def test_frames_stamped_by_a_foreign_clock_are_dropped_unless_told() -> None:
    channel = _channel()
    tx = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    rx = can.Bus(interface="virtual", channel=channel)
    frame = _encoder(1, 0.5)
    frame.timestamp = 12.0  # an adapter counting from its own power-up
    tx.send(frame)
    protocol = OdriveProtocol([1], 0.0369)
    pump = ReceivePump(rx, protocol.decode)
    assert pump.drain() == []
    assert pump.counters.malformed == Counter(bad_timestamp=1)
    tx.send(frame)
    now = time.monotonic()
    receive_pump = ReceivePump(rx, protocol.decode, timestamps="receive")
    (event,) = receive_pump.drain()
    assert abs(event.timestamp - now) < 0.05
    close_bus(tx), close_bus(rx)


def test_ten_thousand_malformed_frames_are_each_counted_under_their_reason() -> None:
    channel = _channel()
    tx, rx = (
        can.Bus(interface="virtual", channel=channel),
        can.Bus(interface="virtual", channel=channel),
    )
    nodes = (0, 1)
    generator = GarbageGenerator(nodes, seed=5)
    expected: Counter[str] = Counter()
    # Receive-time stamps: the frames wait in the virtual bus's queue until the one drain below,
    # and on a loaded machine that can be more than the frame-stamp skew allowance; what this
    # test counts is the codec's reasons, not staleness.
    pump = ReceivePump(rx, OdriveProtocol(nodes, 0.0369).decode, timestamps="receive")
    good = 0
    for index in range(10_000):
        reason, frame = generator.frame()
        expected[reason] += 1
        tx.send(frame)
        if index % 100 == 0:  # real feedback interleaved with the garbage keeps flowing
            tx.send(_encoder(0, index / 1000.0))
            good += 1
    # The virtual bus has queued everything already: one drain takes it all.
    events = pump.drain()
    assert pump.counters.malformed == expected
    assert sum(expected.values()) == 10_000
    assert len(events) == good == pump.counters.decoded
    assert [e.position for e in events] == pytest.approx(
        [2 * 3.141592653589793 * i / 1000.0 for i in range(0, 10_000, 100)], rel=1e-6
    )
    # Every kind of garbage was exercised, and the reasons are the codec's own.
    assert set(expected) >= {"wrong_dlc", "unknown_command", "non_finite", "unknown_node"}
    assert "extended_id" in expected and len(GARBAGE_KINDS) == 6
    close_bus(tx), close_bus(rx)


def test_a_bus_that_fails_to_open_leaves_no_stray_shutdown_warning(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """K4: the half-built bus python-can's constructor left behind logged "UdpMulticastBus
    was not properly shut down" when it died, a second line after the one-line error."""
    import gc
    import logging

    def fail() -> str:
        try:
            open_bus(BusConfig("udp_multicast", "../../etc", options={"port": 43999}))
        except CanBusError as exc:
            return str(exc)
        raise AssertionError("the bus opened")

    with caplog.at_level(logging.WARNING, logger="can"):
        message = fail()
        gc.collect()
    assert message.startswith("cannot open CAN bus udp_multicast ../../etc") and "\n" not in message
    assert not [r for r in caplog.records if "not properly shut down" in r.getMessage()]
