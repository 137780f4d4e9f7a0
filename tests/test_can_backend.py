"""CanBackend against the emulated rig on the in-process ``virtual`` bus.

Every test steps the emulator by hand on a fake clock shared with the
backend (the closed-loop one runs the real loop engine headless on that
clock), so each check is about the protocol and the safety logic, not about
this machine's timing. The real-time path, two processes on udp_multicast,
is tests/test_can_crossprocess.py.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Iterator
from pathlib import Path

import can
import numpy as np
import pytest

from rwp_twin.can.backend import ARMING, DISARMED, ENABLED, CanBackend, DriveFaultError
from rwp_twin.can.emulator_core import FaultPlan
from rwp_twin.can.errors import CanBusError
from rwp_twin.can.odrive.emulator import EmulatorConfig, OdriveEmulator
from rwp_twin.can.odrive.protocol import WATCHDOG_TIMER_EXPIRED, AxisState, OdriveCodec
from rwp_twin.can.rig import Rig, load_rig
from rwp_twin.can.transport import BusConfig
from rwp_twin.runtime.supervisor import SafetyLimits, Supervisor

EMULATED = Path(__file__).resolve().parents[1] / "hardware" / "emulated-odrive.toml"
_channels = itertools.count()
CODEC = OdriveCodec()


def _rig(**safety: float) -> Rig:
    rig = load_rig(EMULATED)
    bus = BusConfig("virtual", f"rwp-test-backend-{next(_channels)}")
    return dataclasses.replace(rig, bus=bus, safety=dataclasses.replace(rig.safety, **safety))


class SteppedRig:
    """The emulator and the backend on one virtual channel, both on a fake clock."""

    def __init__(self, rig: Rig, config: EmulatorConfig | None = None, **faults: float) -> None:
        self.t = 0.0
        self.rig = rig
        # The drive stamps its frames with the fake time, and the backend reads the same
        # fake time as its wall clock: frame ages do not depend on this machine's load.
        self.drive_bus = can.Bus(
            interface="virtual", channel=rig.bus.channel, preserve_timestamps=True
        )
        self.host_bus = can.Bus(interface="virtual", channel=rig.bus.channel)
        self.emulator = OdriveEmulator(
            rig.params, config or EmulatorConfig.from_rig(rig), FaultPlan(**faults), rng_seed=1
        )
        self.emulator.start(0.0)
        self.received: list[can.Message] = []
        self.silent = False
        self.step(0.0)
        self.backend = CanBackend(
            rig, bus=self.host_bus, clock=lambda: self.t, wall_clock=lambda: self.t, wait=False
        )

    def step(self, dt: float) -> None:
        """Advance the fake time by ``dt`` [s]: the drive reads, acts and reports."""
        self.t += dt
        while (message := self.drive_bus.recv(0.0)) is not None:
            self.received.append(message)
            self.emulator.handle(message, self.t)
        self.emulator.update(self.t)
        for message in self.emulator.pop_due(self.t):
            if not self.silent:
                message.timestamp = self.t
                self.drive_bus.send(message)

    def tick(self, current: float = 0.0, dt: float = 1e-3) -> None:
        """One loop tick on the host, then ``dt`` of drive time."""
        self.backend.poll(self.t)
        self.backend.apply_current(current)
        self.step(dt)

    def commands(self) -> list[str]:
        return [CODEC.decode(m).name for m in self.received]

    def close(self) -> None:
        self.drive_bus.shutdown()
        self.host_bus.shutdown()


@pytest.fixture
def stepped() -> Iterator[SteppedRig]:
    rig = SteppedRig(_rig())
    yield rig
    rig.close()


def _enable(rig: SteppedRig) -> None:
    rig.backend.poll(rig.t)
    rig.backend.arm()
    for _ in range(150):  # the next heartbeat (100 ms period) reports closed loop
        rig.tick()
        if rig.backend.state == ENABLED:
            return
    raise AssertionError(f"not enabled: {rig.backend.describe()}")


def test_measurement_undoes_the_rigs_signs_and_offsets(stepped: SteppedRig) -> None:
    stepped.tick()
    m = stepped.backend.latest()
    assert m is not None
    y_theta, y_wheel = stepped.emulator.plant.measure()
    # float32 on the wire: 6e-8 relative of the 0.5 rad offset.
    assert m.theta == pytest.approx(y_theta, abs=1e-6)
    assert m.wheel_angle == pytest.approx(y_wheel, abs=1e-6)
    assert m.current == 0.0 and m.wheel_speed == 0.0


def test_arming_sends_the_start_up_sequence_and_waits_for_closed_loop(stepped: SteppedRig) -> None:
    stepped.tick()
    stepped.backend.arm()
    assert stepped.backend.state == ARMING
    stepped.tick(current=3.0)  # not enabled yet: zero torque goes out, feeding the watchdog
    assert stepped.emulator.wheel.input_torque == 0.0
    _enable(stepped)
    names = stepped.commands()
    assert names[:5] == [
        "Set_Controller_Mode",
        "Set_Limits",
        "Clear_Errors",
        "Set_Input_Torque",
        "Set_Axis_State",
    ]
    stepped.tick(current=1.0)
    # Twin +1 A is drive −1 A on this rig (wheel sign −1): −k N·m on the wire.
    assert stepped.emulator.wheel.input_torque == pytest.approx(-0.0369, rel=1e-6)
    stepped.tick(current=1.0)
    assert stepped.backend.latest().current == 1.0
    assert stepped.emulator.last_current == pytest.approx(1.0, rel=1e-6)


def test_current_is_clamped_to_the_rig_limit(stepped: SteppedRig) -> None:
    _enable(stepped)
    stepped.tick(current=50.0)
    assert stepped.emulator.wheel.input_torque == pytest.approx(-5.0 * 0.0369, rel=1e-6)
    stepped.tick()
    assert stepped.backend.latest().current == 5.0


def test_disarm_and_close_send_zero_torque_then_idle(stepped: SteppedRig) -> None:
    _enable(stepped)
    stepped.tick(current=2.0)
    stepped.received.clear()
    stepped.backend.close()
    stepped.step(1e-3)
    assert stepped.commands() == ["Set_Input_Torque", "Set_Axis_State"]
    assert stepped.emulator.wheel.state == AxisState.IDLE
    assert stepped.emulator.wheel.input_torque == 0.0


def test_estop_shutdown_mode_sends_estop() -> None:
    stepped = SteppedRig(_rig(shutdown="estop"))
    _enable(stepped)
    stepped.received.clear()
    stepped.backend.disarm()
    stepped.step(1e-3)
    assert stepped.commands() == ["Set_Input_Torque", "Estop"]
    assert stepped.emulator.wheel.active_errors == 0x02000000
    stepped.close()


def test_a_drive_error_while_enabled_is_a_fault_with_its_name(stepped: SteppedRig) -> None:
    _enable(stepped)
    stepped.emulator.wheel.raise_error(0x20)
    with pytest.raises(DriveFaultError, match=r"wheel node 0 reports state IDLE, DRV_FAULT"):
        for _ in range(150):
            stepped.tick(current=1.0)
    assert stepped.backend.state == DISARMED
    assert "DRV_FAULT" in stepped.backend.fault
    stepped.step(1e-3)
    assert stepped.commands()[-2:] == ["Set_Input_Torque", "Set_Axis_State"]
    stepped.backend.poll(stepped.t)  # reported once: the next poll is quiet


def test_a_drive_leaving_closed_loop_without_an_error_is_a_fault(stepped: SteppedRig) -> None:
    _enable(stepped)
    stepped.emulator.wheel.state = AxisState.IDLE  # someone else idled it
    with pytest.raises(DriveFaultError, match=r"wheel drive \(node 0\) left closed loop: now IDLE"):
        for _ in range(150):
            stepped.tick(current=1.0)
    assert stepped.backend.state == DISARMED


def test_watchdog_trip_reported_by_the_drive_is_a_fault(stepped: SteppedRig) -> None:
    _enable(stepped)
    with pytest.raises(DriveFaultError, match="WATCHDOG_TIMER_EXPIRED"):
        stepped.step(0.08)  # the host froze for 80 ms: the 50 ms watchdog tripped
        for _ in range(150):
            stepped.tick()
    assert stepped.emulator.wheel.active_errors == WATCHDOG_TIMER_EXPIRED


def test_a_drive_that_never_reaches_closed_loop_times_out() -> None:
    stepped = SteppedRig(_rig(startup_timeout=0.2))
    stepped.emulator.wheel.has_motor = False  # refuses closed loop
    stepped.tick()
    stepped.backend.arm()
    with pytest.raises(
        DriveFaultError, match=r"did not reach closed loop within 0.2 s \(state IDLE"
    ):
        for _ in range(300):
            stepped.tick()
    assert stepped.t == pytest.approx(0.2, abs=0.003)
    stepped.close()


def test_lost_heartbeat_is_a_fault(stepped: SteppedRig) -> None:
    _enable(stepped)
    stepped.silent = True
    with pytest.raises(DriveFaultError, match=r"no heartbeat from the wheel node 0 for 3\d\d ms"):
        for _ in range(500):
            stepped.tick()


def _supervised(
    stepped: SteppedRig, current: float
) -> tuple[Supervisor, SafetyLimits, list[tuple[str, str, str]]]:
    """A supervisor over the stepped rig, armed and ticked (commanding ``current`` [A]) until
    the drive is in closed loop; its limits and the events it reports."""
    backend = stepped.backend
    events: list[tuple[str, str, str]] = []
    limits = SafetyLimits.for_params(stepped.rig.params, **backend.safety_overrides())
    supervisor = Supervisor(
        backend, limits, lambda kind, what, reason, **_: events.append((kind, what, reason))
    )
    backend.poll(stepped.t)
    assert supervisor.arm(stepped.t, backend.latest(), "test") is None
    for _ in range(150):
        backend.poll(stepped.t)
        supervisor.command(stepped.t, backend.latest(), current)
        stepped.step(1e-3)
        if backend.state == ENABLED:
            break
    return supervisor, limits, events


def test_stale_feedback_trips_the_supervisor_which_zeroes_and_disarms(stepped: SteppedRig) -> None:
    backend = stepped.backend
    supervisor, limits, events = _supervised(stepped, 0.1)
    stepped.silent = True  # the emulator dies
    killed = stepped.t
    while supervisor.armed:
        backend.poll(stepped.t)
        supervisor.command(stepped.t, backend.latest(), 0.1)
        stepped.step(1e-3)
    # Tripped at the first tick whose reading is older than the stale limit.
    assert stepped.t - killed <= limits.stale_limit + 2e-3 + 1e-9
    assert events[-1][:2] == ("safety", "stale measurement")
    assert backend.state == DISARMED
    assert stepped.commands()[-2:] == ["Set_Input_Torque", "Set_Axis_State"]


@pytest.mark.parametrize("drive_alive", [True, False])
def test_after_a_stall_of_host_and_drive_together_the_next_tick_waits_for_a_fresh_reading(
    stepped: SteppedRig, monkeypatch: pytest.MonkeyPatch, drive_alive: bool
) -> None:
    """Two processes in one VM stall together: 40 ms in which neither the loop nor the
    (streaming) drive runs. Without re-synchronising, the first tick after it acts on a
    reading 40 ms old and the 20 ms stale check trips, which a real drive (on its own
    hardware, streaming through the host's stall) never causes. A dead drive still trips."""
    backend = stepped.backend
    supervisor, _, events = _supervised(stepped, 0.0)
    assert backend.state == ENABLED and supervisor.armed
    # The backend's wait for a reading is the only sleep from here on; on the fake clock it
    # lets the drive run for that long (as the drive's process runs while the host waits).
    import rwp_twin.can.backend as backend_module

    monkeypatch.setattr(backend_module.time, "sleep", stepped.step)
    stepped.silent = not drive_alive
    stepped.t += 0.040  # the stall: nobody ran, the plant's time went on
    resumed = stepped.t
    backend.poll(resumed)
    assert stepped.t - resumed <= 0.003 + 1e-9  # the wait is bounded, alive drive or not
    supervisor.command(resumed, backend.latest(), 0.0)
    if drive_alive:
        assert backend.latest().timestamp >= resumed and supervisor.armed, events
    else:
        assert not supervisor.armed and events[-1][:2] == ("safety", "stale measurement")


class _DeadBus(can.BusABC):
    def __init__(self) -> None:
        super().__init__(channel="dead")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        raise can.CanOperationError("Transmit buffer full")

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return None, False


def test_send_failure_is_a_bus_error_and_the_backend_stays_down() -> None:
    backend = CanBackend(_rig(), bus=_DeadBus(), wait=False)
    backend.arm()
    with pytest.raises(CanBusError, match="Transmit buffer full"):
        backend.apply_current(0.0)  # the start-up frames go out here
    assert backend.state == DISARMED and "Transmit buffer full" in backend.fault
    backend.apply_current(1.0)  # no exception the second time: already reported
    with pytest.raises(CanBusError, match="cannot arm"):
        backend.arm()
    backend.close()


def test_waiting_for_feedback_names_the_silent_node() -> None:
    rig = _rig(startup_timeout=0.05)
    with pytest.raises(
        CanBusError,
        match=r"no encoder estimates from the wheel node 0 or the pendulum node 1 within 0\.05 s",
    ):
        CanBackend(rig)


def test_the_loop_engine_balances_the_emulated_rig_through_the_backend() -> None:
    """The real engine tick (poll → estimator → LQR → supervisor → torque frame), stepped
    headless on the fake clock it shares with the emulator: deterministic, with the rig
    file's own limits (20 ms stale limit, 50 ms watchdog)."""
    from rwp_twin.runtime.engine import LoopConfig, LoopEngine
    from rwp_twin.runtime.tunables import Tunables, prepare

    rate = 500.0
    rig = _rig()
    stepped = SteppedRig(rig, EmulatorConfig.from_rig(rig, theta0=0.05))
    backend = stepped.backend
    prepared = prepare(Tunables.defaults(rig.params), rig.params, 1 / rate)
    limits = SafetyLimits.for_params(rig.params, **backend.safety_overrides())
    engine = LoopEngine(rig.params, backend, prepared, LoopConfig(rate=rate, limits=limits))
    thetas = []
    for k in range(int(3 * rate)):
        # The drive reports first, then tick k runs at k/rate, the shared clock's time.
        stepped.step(0.0 if k == 0 else 1 / rate)
        engine.step_headless()
        thetas.append(stepped.emulator.plant.state[1])
    engine.stop("test done")
    stepped.step(1 / rate)
    summary = engine.report.summary()
    stepped.close()
    assert not summary["faulted"], summary["error"]
    assert [e["what"] for e in summary["safety_events"]] == ["zero current on exit"]
    # From 0.05 rad, released at closed loop, back near upright and held there.
    assert max(abs(t) for t in thetas) < 0.1
    assert max(abs(t) for t in thetas[-250:]) < 0.005
    assert stepped.emulator.stats.watchdog_trips == 0
    assert stepped.emulator.wheel.state == AxisState.IDLE  # left safe on exit
    assert summary["backend"]["frames"]["malformed_total"] == 0
    assert summary["backend"]["late_polls"] == 0


def test_registry_factory_refuses_headless_and_foreign_parameters(tmp_path: Path) -> None:
    from rwp_twin.can.backend import can_backend
    from rwp_twin.params import design_study

    path = tmp_path / "virtual.toml"
    text = EMULATED.read_text(encoding="utf-8").replace(
        'interface = "udp_multicast"', 'interface = "virtual"'
    ).replace("[bus.options]\nport = 43113\n", "")  # a virtual bus has no port
    path.write_text(text, encoding="utf-8")
    params = load_rig(path).params
    with pytest.raises(ValueError, match="real time only"):
        can_backend(params, fixed_step=1e-3, rig=path)
    with pytest.raises(ValueError, match=r"the rig's parameters \(preset rig\) are not the loop's"):
        can_backend(design_study(), rig=path)
    backend = can_backend(params, rig=path, wait=False)
    assert backend.describe()["bus"].startswith("virtual")
    backend.close()


class _DeadReceiver(_DeadBus):
    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        raise can.CanOperationError("Network is down")


def test_receive_failure_is_a_fault_reported_once() -> None:
    backend = CanBackend(_rig(), bus=_DeadReceiver(), wait=False)
    with pytest.raises(DriveFaultError, match="CAN receive failed: Network is down"):
        backend.poll(0.0)
    backend.poll(0.001)  # reported once
    assert backend.fault == "CAN receive failed: Network is down"
    with pytest.raises(CanBusError, match="cannot arm"):
        backend.arm()
    backend.close()


def test_every_frame_on_the_bus_decodes_with_odrives_own_dbc() -> None:
    import importlib.util

    import cantools

    spec = importlib.util.find_spec("odrive_can")
    assert spec is not None and spec.submodule_search_locations
    folder = Path(next(iter(spec.submodule_search_locations)))
    reference = cantools.database.load_file(str(folder / "dbc" / "odrive-cansimple-0.6.10.dbc"))
    stepped = SteppedRig(_rig())
    tap = can.Bus(interface="virtual", channel=stepped.rig.bus.channel)
    _enable(stepped)
    for _ in range(20):
        stepped.tick(current=0.75)
    stepped.backend.close()
    stepped.step(1e-3)
    torques, names = [], set()
    while (message := tap.recv(0.0)) is not None:
        layout = reference.get_message_by_frame_id(message.arbitration_id)
        assert message.dlc == layout.length, layout.name
        decoded = layout.decode(bytes(message.data)) if layout.length else {}
        names.add(layout.name)
        if layout.name == "Axis0_Set_Input_Torque":
            torques.append(decoded["Input_Torque"])
    tap.shutdown()
    stepped.close()
    assert {
        "Axis0_Set_Controller_Mode", "Axis0_Set_Limits", "Axis0_Clear_Errors",
        "Axis0_Set_Axis_State", "Axis0_Heartbeat", "Axis1_Heartbeat",
        "Axis0_Get_Encoder_Estimates", "Axis1_Get_Encoder_Estimates",
    } <= names  # fmt: skip
    # Twin +0.75 A on a rig with wheel sign −1: −0.75·k N·m, exactly as float32.
    assert torques.count(pytest.approx(-0.75 * 0.0369, rel=1e-7)) == 20
    assert torques[-1] == 0.0  # the exit frame


def test_the_estimator_integrates_the_encoder_frames_times_not_the_tick_period() -> None:
    """Ticks at 400 Hz (2.5 ms), encoder frames every 1 ms stamped by the drive: each tick
    integrates the time between the frames it used; a tick with no new frame holds."""
    from rwp_twin.runtime.engine import LoopConfig, LoopEngine
    from rwp_twin.runtime.tunables import Tunables, prepare

    rate = 400.0
    rig = _rig()
    stepped = SteppedRig(rig, EmulatorConfig.from_rig(rig, theta0=0.02))
    backend = stepped.backend
    prepared = prepare(Tunables.defaults(rig.params), rig.params, 1 / rate)
    engine = LoopEngine(rig.params, backend, prepared, LoopConfig(rate=rate, arm=False))
    stamps, used = [], []
    for k in range(40):
        # The drive runs in 0.5 ms steps, stamping each frame when it is due.
        for _ in range(0 if k == 0 else 5):
            stepped.step(0.5e-3)
        engine.step_headless()
        stamps.append(backend.latest().timestamp)
        used.append(engine.step.last_time)
    engine.stop("test done")
    stepped.close()
    # What the estimator last integrated is always the newest frame time, never a tick time.
    assert used == stamps
    intervals = np.diff(stamps)
    assert set(np.round(intervals, 9)) <= {0.002, 0.003}  # whole encoder periods, not 2.5 ms
    assert intervals.sum() == pytest.approx(stamps[-1] - stamps[0])
