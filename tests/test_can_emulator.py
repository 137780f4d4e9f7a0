"""The emulated ODrive rig: axis state machine, plant behind it, fault injection, on a bus.

Most tests step :class:`OdriveEmulator` on explicit times with no bus and no
threads, so every check is exact and independent of this machine's timing.
"""

from __future__ import annotations

import itertools
import math
import threading
import time
from collections import Counter

import can
import pytest

from rwp_twin.can.emulator_core import FaultPlan, run_emulator
from rwp_twin.can.errors import MalformedFrame
from rwp_twin.can.odrive.axis import OdriveAxis
from rwp_twin.can.odrive.emulator import EmulatorConfig, OdriveEmulator
from rwp_twin.can.odrive.protocol import (
    ESTOP_REQUESTED,
    TAU,
    WATCHDOG_TIMER_EXPIRED,
    AxisState,
    ControlMode,
    OdriveCodec,
    OdriveProtocol,
)
from rwp_twin.can.protocol import DriveStatus, EncoderEstimate
from rwp_twin.params import rig

CODEC = OdriveCodec()
HOST = OdriveProtocol([0, 1], 0.0369, CODEC)
K = 0.0369


def _frame(name: str, **signals: float) -> object:
    return CODEC.decode(CODEC.encode(0, name, signals or None))


def _closed_loop_axis(**options: float) -> OdriveAxis:
    axis = OdriveAxis(0, K, **options)
    for message in HOST.startup_frames(0, current_limit=4.0, speed_limit=TAU * 10):
        axis.receive(CODEC.decode(message), 0.0)
    return axis


# --- the axis state machine, no plant --------------------------------------------------


def test_start_up_sequence_enters_torque_control_with_the_limits_sent() -> None:
    axis = _closed_loop_axis()
    assert axis.state == AxisState.CLOSED_LOOP_CONTROL
    assert axis.control_mode == ControlMode.TORQUE_CONTROL
    assert (axis.current_limit, axis.velocity_limit) == (4.0, pytest.approx(10.0))
    axis.receive(_frame("Set_Input_Torque", input_torque=0.5 * K), 0.0)
    assert axis.motor_current(0.0) == pytest.approx(0.5, rel=1e-6)


def test_current_limit_and_velocity_limit_cut_the_torque() -> None:
    axis = _closed_loop_axis()
    axis.receive(_frame("Set_Input_Torque", input_torque=10 * K), 0.0)
    assert axis.motor_current(0.0) == pytest.approx(4.0)
    assert axis.motor_current(-10.0) == pytest.approx(4.0)  # braking at the limit is allowed
    assert axis.motor_current(10.0) == 0.0  # driving further past it is not


def test_other_control_modes_and_idle_give_zero_torque() -> None:
    axis = _closed_loop_axis()
    axis.receive(_frame("Set_Input_Torque", input_torque=K), 0.0)
    axis.receive(_frame("Set_Controller_Mode", control_mode=2, input_mode=1), 0.0)
    assert axis.motor_current(0.0) == 0.0
    axis.receive(_frame("Set_Controller_Mode", control_mode=1, input_mode=1), 0.0)
    axis.receive(_frame("Set_Axis_State", requested_state=AxisState.IDLE), 0.0)
    assert axis.state == AxisState.IDLE and axis.motor_current(0.0) == 0.0


def test_watchdog_trips_after_its_timeout_and_any_frame_feeds_it() -> None:
    axis = _closed_loop_axis(watchdog_timeout=0.05)
    axis.receive(_frame("Clear_Errors", identify=0), 0.04)  # not a torque frame, still feeds
    assert not axis.check_watchdog(0.09)
    assert axis.check_watchdog(0.0901)
    assert axis.state == AxisState.IDLE
    assert axis.active_errors == WATCHDOG_TIMER_EXPIRED
    assert axis.heartbeat_signals()["axis_error"] == WATCHDOG_TIMER_EXPIRED


def test_errors_block_closed_loop_until_cleared_and_estop_latches() -> None:
    axis = _closed_loop_axis()
    axis.receive(CODEC.decode(CODEC.encode(0, "Estop")), 0.0)
    assert axis.state == AxisState.IDLE and axis.active_errors == ESTOP_REQUESTED
    axis.receive(_frame("Set_Axis_State", requested_state=8), 0.0)
    assert axis.state == AxisState.IDLE
    axis.receive(_frame("Clear_Errors", identify=0), 0.0)
    assert axis.active_errors == axis.disarm_reason == 0
    axis.receive(_frame("Set_Axis_State", requested_state=8), 0.0)
    assert axis.state == AxisState.CLOSED_LOOP_CONTROL


def test_an_encoder_only_axis_refuses_closed_loop() -> None:
    axis = OdriveAxis(1, K, has_motor=False)
    axis.receive(_frame("Set_Axis_State", requested_state=8), 0.0)
    assert axis.state == AxisState.IDLE


# --- the emulator with its plant, explicit times ---------------------------------------


def _decoded(emulator: OdriveEmulator, now: float) -> list[object]:
    return [HOST.decode(m) for m in emulator.pop_due(now)]


def _armed(config: EmulatorConfig | None = None, faults: FaultPlan | None = None):
    emulator = OdriveEmulator(rig(), config, faults, rng_seed=1)
    emulator.start(0.0)
    for message in HOST.startup_frames(0, 5.0, 300.0):
        emulator.handle(message, 0.0)
    return emulator


def test_encoder_estimates_carry_the_rigs_signs_and_offsets() -> None:
    config = EmulatorConfig(theta0=0.05, torques_period=0.0)
    emulator = OdriveEmulator(rig(), config, rng_seed=1)
    emulator.start(0.0)
    emulator.update(0.0)
    events = {(type(e).__name__, e.node): e for e in _decoded(emulator, 0.0)}
    pendulum = events[("EncoderEstimate", 1)]
    y_theta, _ = emulator.plant.measure()
    # raw = sign·θ + offset with the defaults sign −1, offset 0.5 rad (float32 on the wire)
    assert pendulum.position == pytest.approx(-y_theta + 0.5, abs=1e-6)
    assert y_theta == pytest.approx(0.05, abs=TAU / 10000)
    assert events[("DriveStatus", 0)].state_name == "IDLE"
    assert set(events) == {
        ("EncoderEstimate", 0),
        ("EncoderEstimate", 1),
        ("DriveStatus", 0),
        ("DriveStatus", 1),
    }


def test_torque_command_spins_the_wheel_the_way_the_signs_say() -> None:
    emulator = _armed()
    # Twin current +1 A is drive current −1 A (wheel sign −1): send the drive's value.
    for step in range(1, 101):
        emulator.handle(HOST.current_frame(0, -1.0), step * 1e-3)
        emulator.update(step * 1e-3)
    x = emulator.plant.state
    assert emulator.last_current == pytest.approx(1.0, rel=1e-6)
    # Linear model near upright: θ̈_r ≈ b2·I, b2 = (J+J_r)k/(J J_r); θ barely moves in 0.1 s,
    # so after 0.1 s the wheel speed is b2·0.1 within a few percent.
    params = rig()
    b2 = params.b2
    assert x[2] == pytest.approx(b2 * 0.1, rel=0.05)
    wheel = [e for e in _decoded(emulator, 0.1) if isinstance(e, EncoderEstimate) and e.node == 0]
    assert -wheel[-1].velocity == pytest.approx(x[2], rel=1e-3)  # drive reports −θ̇_r


def test_frozen_host_trips_the_watchdog_and_the_wheel_coasts() -> None:
    emulator = _armed()
    for step in range(1, 51):
        emulator.handle(HOST.current_frame(0, -2.0), step * 1e-3)
        emulator.update(step * 1e-3)
    # The host freezes at t = 0.05 s: no more frames. The watchdog (0.05 s) must trip by 0.1 s.
    t = 0.05
    while emulator.stats.watchdog_trips == 0:
        t += 1e-3
        emulator.update(t)
    assert t <= 0.05 + 0.05 + 1e-3 + 1e-9
    assert emulator.wheel.state == AxisState.IDLE
    speed_at_trip = emulator.plant.state[2]
    for _ in range(100):
        t += 1e-3
        emulator.update(t)
    assert emulator.last_current == 0.0
    # Held pendulum, zero torque, no bearing friction in the preset: the wheel keeps its speed.
    assert emulator.plant.state[2] == pytest.approx(speed_at_trip, rel=1e-12)
    statuses = [e for e in _decoded(emulator, t) if isinstance(e, DriveStatus) and e.node == 0]
    assert statuses[-1].errors == WATCHDOG_TIMER_EXPIRED and not statuses[-1].enabled


def test_pendulum_is_held_until_closed_loop_then_falls_without_torque() -> None:
    emulator = OdriveEmulator(rig(), EmulatorConfig(theta0=0.02, watchdog_timeout=0.0))
    emulator.start(0.0)
    emulator.update(0.5)
    assert emulator.plant.state[1] == 0.02 and emulator.plant.state[3] == 0.0
    for message in HOST.startup_frames(0, 5.0, 300.0):
        emulator.handle(message, 0.5)
    emulator.update(0.8)
    # Free fall from rest near upright: θ = θ0·cosh(√a1·t) to first order.
    expected = 0.02 * math.cosh(math.sqrt(rig().a1) * 0.3)
    assert emulator.plant.state[1] == pytest.approx(expected, rel=0.01)


def test_drop_latency_and_silence() -> None:
    emulator = _armed(faults=FaultPlan(drop=0.5, latency=0.004, silent_after=1.0))
    sent = 0
    for step in range(1, 1001):
        t = step * 1e-3
        emulator.handle(HOST.current_frame(0, 0.0), t)
        emulator.update(t)
        frames = emulator.pop_due(t)
        sent += len(frames)
        if step == 2:
            assert frames == []  # nothing is due before the 4 ms latency has passed
    # 1000 ticks × 2 encoder frames and 10 × 2 heartbeats offered: half dropped (±5 σ).
    offered = sent + emulator.stats.dropped + len(emulator._outbox)
    assert abs(emulator.stats.dropped - offered / 2) < 5 * math.sqrt(offered / 4)
    queued_before_silence = sum(emulator.stats.sent.values())
    emulator.update(1.0005)
    emulator.update(1.2)
    late = emulator.pop_due(1.2)
    assert 0 < len(late) <= 12  # the last 4 ms of delayed frames still go out
    assert sum(emulator.stats.sent.values()) == queued_before_silence
    emulator.update(1.3)
    assert emulator.pop_due(1.3) == []


def test_frozen_feedback_keeps_flowing_with_the_same_values() -> None:
    emulator = _armed(faults=FaultPlan(freeze_after=0.01))
    for step in range(1, 40):
        emulator.handle(HOST.current_frame(0, -1.0), step * 1e-3)
        emulator.update(step * 1e-3)
    wheel = [e for e in _decoded(emulator, 0.04) if isinstance(e, EncoderEstimate) and e.node == 0]
    assert len(wheel) >= 35
    assert len({(e.position, e.velocity) for e in wheel[15:]}) == 1
    assert emulator.plant.state[2] > 0.5  # while the real wheel kept accelerating


def test_raised_error_bit_disarms_the_axis() -> None:
    emulator = _armed(faults=FaultPlan(error_after=0.01, error_bits=0x20))
    for step in range(1, 20):
        emulator.handle(HOST.current_frame(0, -1.0), step * 1e-3)
        emulator.update(step * 1e-3)
    assert emulator.wheel.state == AxisState.IDLE and emulator.wheel.active_errors == 0x20
    assert emulator.last_current == 0.0


def test_garbage_is_counted_by_reason_and_the_emulator_ignores_it() -> None:
    emulator = _armed(faults=FaultPlan(garbage_rate=2000.0, garbage_count=300))
    for step in range(1, 201):
        emulator.update(step * 1e-3)
    frames = emulator.pop_due(0.2)
    assert sum(emulator.stats.garbage.values()) == 300
    counted: Counter[str] = Counter()
    for message in frames:
        try:
            HOST.decode(message)
        except MalformedFrame as exc:
            counted[exc.reason] += 1
    assert counted == emulator.stats.garbage
    # Its own garbage coming back (udp_multicast echoes) changes nothing in the drive.
    state = (emulator.wheel.state, emulator.wheel.input_torque, emulator.wheel.active_errors)
    for message in frames:
        emulator.handle(message, 0.2)
    assert (
        emulator.wheel.state,
        emulator.wheel.input_torque,
        emulator.wheel.active_errors,
    ) == state
    assert sum(emulator.stats.received.malformed.values()) == 300


def test_remote_requests_are_answered() -> None:
    emulator = _armed(EmulatorConfig(heartbeat_period=0.0, encoder_period=0.0))
    emulator.handle(CODEC.encode(0, "Get_Error", remote=True), 0.001)
    (reply,) = _decoded(emulator, 0.001)
    assert (reply.node, reply.active_errors) == (0, 0)


# --- on a real (virtual) bus, in real time ------------------------------------------------


def test_emulator_serves_a_virtual_bus_until_stopped() -> None:
    channel = "rwp-test-emulator"
    served = can.Bus(interface="virtual", channel=channel)
    host = can.Bus(interface="virtual", channel=channel)
    emulator = OdriveEmulator(rig(), rng_seed=2)
    stop = threading.Event()
    result: dict[str, object] = {}
    thread = threading.Thread(
        target=lambda: result.update(run_emulator(emulator, served, stop=stop)), daemon=True
    )
    thread.start()
    seen: Counter[str] = Counter()
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline and seen["DriveStatus"] < 4:
        message = host.recv(0.1)
        if message is not None:
            seen[type(HOST.decode(message)).__name__] += 1
    for message in HOST.startup_frames(0, 5.0, 300.0):
        host.send(message)
    time.sleep(0.02)
    stop.set()
    thread.join(2.0)
    assert not thread.is_alive()
    assert seen["DriveStatus"] >= 4 and seen["EncoderEstimate"] >= 10
    assert result["axes"]["0"]["commands"]["Set_Axis_State"] == 1  # type: ignore[index]
    served.shutdown()
    host.shutdown()


def test_a_planned_kick_taps_the_pendulum_once_at_its_time_on_both_families() -> None:
    from rwp_twin.can.canopen.emulator import CanopenEmulator, CanopenEmulatorConfig

    params = rig()
    impulse = 0.004
    plan = FaultPlan(kick_after=0.05, kick_impulse=impulse)
    emulator = _armed(EmulatorConfig(theta0=0.0, watchdog_timeout=0.0), plan)
    speeds = []
    for step in range(1, 101):
        emulator.handle(HOST.current_frame(0, 0.0), step * 1e-3)
        emulator.update(step * 1e-3)
        speeds.append(emulator.plant.state[3])
    jumps = [b - a for a, b in itertools.pairwise(speeds)]
    # At rest upright with 0 A the pendulum only moves by the tap: Δθ̇ = impulse / J.
    tap = impulse / params.J
    # Over one 1 ms sample gravity adds far less than the tap (a1·θ·dt, θ tiny).
    assert max(jumps) == pytest.approx(tap, rel=0.01)
    assert sum(j > 0.5 * tap for j in jumps) == 1, "one tap, at one sample"
    assert emulator.summary()["kicked_after_s"] == pytest.approx(0.05, abs=1e-3)
    # The CANopen family shares the core: it taps too (never before the drive is enabled).
    canopen = CanopenEmulator(params, CanopenEmulatorConfig(theta0=0.0), plan)
    canopen.start(0.0)
    canopen.update(1.0)
    assert canopen.summary()["kicked_after_s"] is None and canopen.plant.state[3] == 0.0
