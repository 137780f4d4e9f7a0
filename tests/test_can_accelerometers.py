"""The pendulum's accelerometer boards on the CAN bus (issue 18, item 2: the CAN emulators
report accelerometer readings where the rig file says so, and the loop balances on them).

Frames, rig-file checks and the emulator are checked without a bus; one test runs the loop
on an emulated rig in this process (python-can's virtual bus), armed, on the boards alone.
"""

from __future__ import annotations

import json
import math
import threading
from collections.abc import Iterator
from pathlib import Path

import can
import numpy as np
import pytest

from rwp_twin.can.accelerometers import FULL_SCALE, AccelerometerCodec
from rwp_twin.can.emulator_core import FaultPlan, run_emulator
from rwp_twin.can.errors import CanConfigError, MalformedFrame
from rwp_twin.can.feedback import FeedbackIntake
from rwp_twin.can.inventory import RATE_TOLERANCE, check_rig
from rwp_twin.can.odrive.emulator import EmulatorConfig, OdriveEmulator
from rwp_twin.can.protocol import AccelerometerReading, EncoderEstimate
from rwp_twin.can.rig import load_rig
from rwp_twin.can.transport import ReceivePump
from rwp_twin.cli import main
from rwp_twin.estimators.accel_observer import two_sensor_tilt
from rwp_twin.params import Accelerometers, rig
from rwp_twin.plant.accelerometers import accel_params_of
from rwp_twin.runtime.backend import SimBackend
from rwp_twin.runtime.config import LoopConfig
from rwp_twin.runtime.engine import LoopEngine
from rwp_twin.runtime.tunables import Tunables, prepare
from tests.rig_files import with_slack
from tests.runtime_helpers import unique_name, wait_for

HARDWARE = Path(__file__).resolve().parents[1] / "hardware"
RIG = HARDWARE / "emulated-accelerometers.toml"
ODRIVE = HARDWARE / "emulated-odrive.toml"


# --- the frame ------------------------------------------------------------------------


def test_a_sample_goes_through_its_frame_to_within_half_a_milli_g():
    codec = AccelerometerCodec(0x3F0)
    readings = (0.0078, -0.99216, 1.5, -2.0)
    frame = codec.encode(readings)
    assert frame.arbitration_id == 0x3F0 and not frame.is_extended_id and len(frame.data) == 8
    decoded = codec.decode(frame)
    assert isinstance(decoded, AccelerometerReading)
    # milli-g steps: a rounding of at most 0.0005 g per axis (plus float noise).
    np.testing.assert_allclose(decoded.readings, readings, rtol=0, atol=0.0005 + 1e-12)


def test_a_reading_past_the_frames_scale_is_sent_clipped_and_nan_as_zero():
    codec = AccelerometerCodec(0x1234, extended=True)
    frame = codec.encode((40.0, -40.0, math.nan, 0.25))
    assert frame.is_extended_id
    assert codec.decode(frame).readings == pytest.approx((FULL_SCALE, -FULL_SCALE, 0.0, 0.25))


def test_a_short_or_remote_frame_is_malformed_and_other_frames_go_to_the_drives():
    codec = AccelerometerCodec(0x3F0)
    with pytest.raises(MalformedFrame) as short:
        codec.decode(can.Message(arbitration_id=0x3F0, is_extended_id=False, data=b"\x00" * 6))
    assert short.value.reason == "accelerometer_bad_length"
    with pytest.raises(MalformedFrame) as remote:
        codec.decode(can.Message(arbitration_id=0x3F0, is_extended_id=False,
                                 is_remote_frame=True, dlc=8))
    assert remote.value.reason == "accelerometer_remote_frame"
    seen = []
    decode = codec.decoder(lambda message: seen.append(message.arbitration_id) or ())
    decode(can.Message(arbitration_id=0x009, is_extended_id=False, data=bytes(8)))
    decode(codec.encode((0.0, 1.0, 0.0, 1.0)))
    # The same id as an extended frame is not the boards' (their id is 11-bit).
    decode(can.Message(arbitration_id=0x3F0, is_extended_id=True, data=bytes(8)))
    assert seen == [0x009, 0x3F0]


# --- the rig file -----------------------------------------------------------------------


def _rig_text(section: str, source: Path = ODRIVE) -> str:
    return source.read_text(encoding="utf-8") + "\n[accelerometers]\n" + section


@pytest.mark.parametrize(("section", "message"), [
    ("extended = false\n", r"\[accelerometers\] frame_id: missing key"),
    ("frame_id = 0x800\n", r"\[accelerometers\] frame_id: .*0x7ff|2047"),
    ("frame_id = 0x029\n", r"frame_id: 0x29 is CAN Simple frame of node 1"),
    ("frame_id = 0x3F0\nextended = 1\n", r"\[accelerometers\] extended: expected true or false"),
    ("frame_id = 0x3F0\nrate = 500\n", r"\[accelerometers\] rate: unknown key"),
])  # fmt: skip
def test_a_bad_accelerometer_section_is_refused_in_one_line(tmp_path, section, message):
    path = tmp_path / "rig.toml"
    path.write_text(_rig_text(section), encoding="utf-8")
    with pytest.raises(CanConfigError, match=message) as refused:
        load_rig(path)
    assert str(refused.value).startswith(str(path)) and "\n" not in str(refused.value)


def test_a_canopen_rigs_boards_may_not_take_a_nodes_frame(tmp_path):
    path = tmp_path / "rig.toml"
    path.write_text(_rig_text("frame_id = 0x181\n", HARDWARE / "emulated-epos4.toml"),
                    encoding="utf-8")
    with pytest.raises(CanConfigError, match=r"0x181 is a CANopen frame of node 1"):
        load_rig(path)
    path.write_text(_rig_text("frame_id = 0x3F0\n", HARDWARE / "emulated-epos4.toml"),
                    encoding="utf-8")
    assert load_rig(path).accelerometers is not None


def test_the_shipped_rig_names_its_boards_frame():
    loaded = load_rig("emulated-accelerometers")
    assert loaded.accelerometers is not None and loaded.accelerometers.frame_id == 0x3F0
    assert load_rig("emulated-odrive").accelerometers is None


# --- the emulator -----------------------------------------------------------------------


def _frames(emulator: OdriveEmulator, until: float, step: float = 5e-4) -> list[can.Message]:
    frames, now = [], 0.0
    emulator.start(now)
    while now < until:
        now += step
        emulator.update(now)
        frames.extend(emulator.pop_due(now))
    return frames


def test_the_emulated_boards_send_each_sample_at_their_rate_and_read_the_held_tilt():
    loaded = load_rig(RIG)
    emulator = OdriveEmulator.for_rig(loaded, rng_seed=3)
    frames = _frames(emulator, 1.0)
    codec = AccelerometerCodec(0x3F0)
    boards = [codec.decode(f) for f in frames if codec.matches(f)]
    # The default boards sample at 500 Hz: 500 frames in 1 s (one more at the start).
    assert len(boards) in (500, 501), f"{len(boards)} samples in 1 s at 500 Hz"
    assert emulator.stats.sent["Pendulum_Accelerometers"] == len(boards)
    # Held still at theta0, the two-sensor tilt is the tilt: the tangential terms cancel
    # (μ = r_A/r_B), and what is left is the boards' 0.0078 g step and the frame's
    # 0.0005 g rounding, ≤ 0.0083·(1 + μ)/(μ − 1) ≈ 0.024 rad at most, ~0.005 typically.
    tilts = [two_sensor_tilt(accel_params_of(loaded.params), np.array(b.readings))
             for b in boards]
    assert np.max(np.abs(np.array(tilts) - emulator.theta0)) < 0.024
    assert abs(np.mean(tilts) - emulator.theta0) < 0.01


def test_an_emulator_without_boards_sends_none_and_the_silence_fault_stops_them():
    plain = OdriveEmulator.for_rig(load_rig(ODRIVE), rng_seed=3)
    assert not any(f.arbitration_id == 0x3F0 for f in _frames(plain, 0.2))
    # Silence counts from the drive's first enable: before it, the boards send.
    quiet = OdriveEmulator.for_rig(load_rig(RIG), FaultPlan(silent_after=0.0), rng_seed=3)
    assert any(f.arbitration_id == 0x3F0 for f in _frames(quiet, 0.1))


# --- the host ---------------------------------------------------------------------------


def test_the_intake_carries_the_newest_sample_into_every_measurement():
    loaded = load_rig(RIG)
    intake = FeedbackIntake(loaded, lambda bits: "")
    intake.take(EncoderEstimate(0, 1.0, 0.0, 0.0))
    intake.take(EncoderEstimate(1, 1.0, 0.5, 0.0))
    assert intake.silent() == ["accelerometers frame 0x3F0"]
    assert intake.measurement(0.0).accelerometers is None
    intake.take(AccelerometerReading(0x3F0, 0.998, (0.01, 0.99, 0.02, 0.98)))
    m = intake.measurement(0.0)
    assert intake.silent() == []
    np.testing.assert_array_equal(m.accelerometers, (0.01, 0.99, 0.02, 0.98))
    assert m.accelerometers_at == 0.998 and m.timestamp == 1.0


def test_the_pump_counts_a_short_board_frame_as_malformed():
    channel = unique_name("acc-pump")
    bus = can.Bus(interface="virtual", channel=channel)
    sender = can.Bus(interface="virtual", channel=channel)
    try:
        codec = AccelerometerCodec(0x3F0)
        pump = ReceivePump(bus, codec.decoder(lambda m: ()))
        sender.send(can.Message(arbitration_id=0x3F0, is_extended_id=False, data=bytes(4)))
        sender.send(codec.encode((0.0, 1.0, 0.0, 1.0)))
        events: list = []
        for _ in range(100):  # the virtual bus delivers in another thread's time
            events += pump.drain()
            if events and pump.counters.malformed:
                break
            threading.Event().wait(0.01)
        assert pump.counters.malformed["accelerometer_bad_length"] == 1
        assert [type(e) for e in events] == [AccelerometerReading]
    finally:
        sender.shutdown()
        bus.shutdown()


# --- the loop ---------------------------------------------------------------------------


def test_an_armed_loop_trips_when_the_boards_go_quiet():
    params = rig()
    backend = SimBackend(params, theta0=0.03, fixed_step=1e-3, rng_seed=1, accelerometers=True)
    prepared = prepare(Tunables.defaults(params, pendulum_sensor="accelerometers"), params, 1e-3)
    engine = LoopEngine(params, backend, prepared, LoopConfig(rate=1000.0))
    for _ in range(300):
        engine.step_headless()
    assert engine.supervisor.armed, "the loop must balance on the boards before they stop"
    backend._sample_boards = lambda restart=False: None  # the boards fall silent
    stale = engine.supervisor.limits.stale_limit
    for _ in range(round(stale * 1000) + 5):
        engine.step_headless()
    trips = [e for e in engine.report.events if e["what"] == "stale accelerometers"]
    assert trips and not engine.supervisor.armed, engine.report.events[-3:]
    assert "older than the encoders'" in trips[0]["reason"]


@pytest.fixture
def virtual_boards_rig(tmp_path) -> Iterator[tuple[Path, OdriveEmulator]]:
    """hardware/emulated-accelerometers.toml on python-can's virtual bus, a loaded machine's
    time limits (tests/rig_files.py), and its emulator serving in a thread of this process."""
    channel = unique_name("rwp-acc")
    text = with_slack(RIG.read_text(encoding="utf-8"))
    for old, new in (('interface = "udp_multicast"', 'interface = "virtual"'),
                     ('channel = "239.74.163.2"', f'channel = "{channel}"'),
                     ("[bus.options]\nport = 43116\n", "")):  # fmt: skip
        assert old in text
        text = text.replace(old, new)
    path = tmp_path / "rig.toml"
    path.write_text(text, encoding="utf-8")
    loaded = load_rig(path)
    bus = can.Bus(interface="virtual", channel=channel)
    emulator = OdriveEmulator(loaded.params, EmulatorConfig.from_rig(loaded), FaultPlan(),
                              rng_seed=2)
    stop = threading.Event()
    thread = threading.Thread(target=run_emulator, args=(emulator, bus),
                              kwargs={"stop": stop}, daemon=True)
    thread.start()
    try:
        # Its first step loads the compiled plant: a 0.5 s listen must not start before it.
        wait_for(lambda: emulator.stats.sent["Pendulum_Accelerometers"] > 0,
                 what="the emulator's first accelerometer frame (its thread had not started)")
        yield path, emulator
    finally:
        stop.set()
        thread.join(2.0)
        bus.shutdown()


LISTEN = 0.5
"""The check's listening window in the boards' inventory test [s]."""


@pytest.mark.serial  # a listening window on a real-time emulator thread (docs/testing.md)
def test_can_check_lists_the_boards_beside_the_nodes(virtual_boards_rig):
    path, emulator = virtual_boards_rig
    loaded = load_rig(path)
    bus = can.Bus(interface="virtual", channel=loaded.bus.channel)
    sent = emulator.stats.sent
    before = {kind: sent[kind] for kind in ("Get_Encoder_Estimates", "Pendulum_Accelerometers")}
    try:
        inventory = check_rig(loaded, LISTEN, bus)
    finally:
        bus.shutdown()
    # The emulator is a thread of this process: beside a CPU hog it once sent 677 of its
    # 1000 encoder frames a second, and the check said so. A rate problem is the truth only
    # when the emulator itself sent too few frames for it, counted over the whole call (which
    # holds the listening window): per node fewer than (tolerance + 5 %) of a window's worth.
    wanted = {"encoder": 1.0 / loaded.messages.encoder,
              "samples": (loaded.params.accelerometers or Accelerometers()).rate}
    nodes = len({loaded.wheel.node, loaded.pendulum.node})  # the emulator counts both axes'
    frames = {"encoder": (sent["Get_Encoder_Estimates"] - before["Get_Encoder_Estimates"]) / nodes,
              "samples": sent["Pendulum_Accelerometers"] - before["Pendulum_Accelerometers"]}
    slow = {kind for kind in wanted
            if frames[kind] < (RATE_TOLERANCE + 0.05) * wanted[kind] * LISTEN}
    untrue = [p for p in inventory.problems
              if not any(f": {kind} at " in p for kind in slow)]
    assert untrue == [], (f"{untrue}; the emulator sent {frames} frames per node over the "
                          f"check, a {LISTEN:g} s window wants {wanted} Hz")
    boards = inventory.accelerometers
    assert boards is not None and boards.node == 0x3F0 and boards.counts["samples"] > 0
    assert set(inventory.nodes) == {0, 1}  # the boards are no drive node
    # Held upright-ish before arming: B's and A's y axes read about 1 g.
    assert boards.readings is not None and abs(boards.readings[1] - 1.0) < 0.05


@pytest.mark.serial  # a real-time loop and an emulator thread (docs/testing.md)
def test_the_loop_balances_an_emulated_rig_on_its_boards(virtual_boards_rig, tmp_path, capsys):
    path, emulator = virtual_boards_rig
    out = tmp_path / "run.json"
    status = main(["run", "--backend", "can", "--rig", str(path), "--duration", "4",
                   "--arm", "--pendulum-sensor", "accelerometers", "--rt-priority", "0",
                   "--no-status", "--name", unique_name("acc"), "--json", str(out)])
    captured = capsys.readouterr()
    assert status == 0, f"the 4 s run on the boards failed:\n{captured.out}\n{captured.err}"
    summary = json.loads(out.read_text(encoding="utf-8"))
    assert summary["backend"]["accelerometers"] is True
    assert summary["tunables"]["pendulum_sensor"] == "accelerometers"
    assert emulator.armed_at is not None
    tripped = [e for e in summary["safety_events"] if e["what"] != "zero current on exit"]
    assert tripped == [] and summary["stop_reason"] == "duration reached", (
        f"the run on the boards did not balance to the end: {summary['safety_events']}")
    # Balanced to the end (the run disarms as it stops): the pendulum encoder, the ground
    # truth beside the boards, last read upright within what the observer leaves (~0.01 rad).
    final = summary["final"]
    assert abs(final["measured"]["theta"]) < 0.05, final
    assert emulator.stats.sent["Pendulum_Accelerometers"] > 1500  # 500 Hz over ≥ 3 s


def test_a_rig_without_boards_refuses_the_accelerometers_in_one_line(capsys):
    status = main(["run", "--backend", "can", "--rig", str(ODRIVE), "--duration", "1",
                   "--pendulum-sensor", "accelerometers", "--no-status"])
    err = capsys.readouterr().err
    assert status != 0
    assert f"the rig file {ODRIVE} has no [accelerometers] section" in err
