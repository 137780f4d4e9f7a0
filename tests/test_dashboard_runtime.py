"""The dashboard against a real loop process: tunables and commands reach the loop, refusals
come back with the loop's reason, another client's change shows, and killing the dashboard
leaves the loop running for the next one to re-attach."""

from __future__ import annotations

import contextlib
import functools
import os
import select
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import viser

from rwp_twin.dashboard.launch import LoopRequest, connect, start, stop_owned
from rwp_twin.dashboard.panels import Panels
from rwp_twin.dashboard.session import Session
from rwp_twin.errors import UserError
from rwp_twin.params import design_study
from rwp_twin.runtime.discovery import read_announcement
from rwp_twin.runtime.process import LoopClient
from rwp_twin.runtime.supervisor import SafetyLimits
from rwp_twin.runtime.telemetry import COLUMN_INDEX
from tests.runtime_helpers import wait_for as shared_wait_for

# Serial (docs/testing.md): real-time loop processes, killed and restarted.
pytestmark = pytest.mark.serial


NAME = f"test-dashboard-{os.getpid()}"


# The shared poller, with this module's patience.
wait_for = functools.partial(shared_wait_for, timeout=5.0, what="condition")


@pytest.fixture(scope="module")
def link():
    link = start(LoopRequest(name=NAME, params=design_study()), "sim")
    yield link
    stop_owned(link)


@pytest.fixture
def server():
    srv = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield srv
    srv.stop()


def test_bias_slider_reaches_the_loop_and_the_wheel_answers(link, server):
    session = Session(link)
    panels = Panels(server.gui, session, lambda name: name)
    session.set_estimator("true")  # the note's ideal-velocity loop: θ̇r → −δ·k1/k3 exactly
    panels.inputs["bias"].value = 0.01
    applied = link.tunables
    assert applied.tunables.sensor_bias == 0.01
    wait_for(lambda: link.window(0.1).bias_injected[-1] == 0.01, what="δ in the telemetry")
    # The wheel settles at −δ·k1/k3 (seed §3.3); the loop's closed-loop time constant is
    # well under a second here, and the plant's current clamp is not reached.
    target = 0.01 * session.wheel_speed_per_bias
    settled = wait_for(lambda: abs(link.window(0.2).wheel_speed.mean() - target) < 0.02 * abs(
        target), timeout=15.0, what="the wheel to settle at −δ·k1/k3")
    assert settled
    panels.inputs["bias"].value = 0.0
    session.set_estimator("homd-bias")


def test_tunables_change_lands_at_the_next_ticks(link):
    """The loop swaps a snapshot in at its next tick: the telemetry's version follows."""
    link.apply(link.tunables.tunables.replace(noise_std=1e-4))
    version = link._version
    column = COLUMN_INDEX["tunables_version"]
    wait_for(lambda: link.client.telemetry.latest(1)[0][column] == version,
             what="the new tunables version in the telemetry")
    assert not link.changed_elsewhere()  # our own change is not someone else's
    link.apply(link.tunables.tunables.replace(noise_std=0.0))


def test_commands_and_the_loops_refusal(link):
    session = Session(link)
    assert session.command("estop") == "e-stop: acknowledged"
    wait_for(lambda: link.status().mode == "e-stop", what="e-stop in telemetry")
    status = link.status()
    assert status.fault and status.fault.startswith("e-stop")
    with pytest.raises(UserError, match="e-stop is latched"):
        session.command("arm")
    session.command("reset", 0.0)
    wait_for(lambda: link.status().mode == "disarmed", what="disarmed after reset")
    session.command("arm")
    wait_for(lambda: link.status().mode == "armed", what="armed")
    assert link.status().fault is None


def test_dashboard_value_checks_run_before_the_loop_sees_anything(link):
    session = Session(link)
    version = link._version
    with pytest.raises(UserError, match="kick impulse"):
        session.command("kick", 3.0)
    with pytest.raises(UserError, match="outside"):
        session.set_bias(1.0)
    assert link._version == version


def test_a_change_by_another_client_shows_in_the_dashboard(link, server):
    session = Session(link)
    panels = Panels(server.gui, session, lambda name: name)
    with LoopClient.attach(NAME) as other:
        other.set_tunables(sensor_bias=0.004)
    assert wait_for(link.changed_elsewhere, what="the change to be noticed")
    panels.sync()
    assert panels.inputs["bias"].value == 0.004
    panels.inputs["bias"].value = 0.0
    assert link.tunables.tunables.sensor_bias == 0.0


def test_reset_estimator_restarts_the_bias_estimate_in_the_loop(link):
    """Estimators folder → loop: acknowledged, d̂ drops back to its initial 0 and the loop
    stays armed; the command is in the loop's event log."""
    session = Session(link)
    session.set_estimator("homd-bias")
    session.set_bias(0.01)
    try:
        wait_for(lambda: link.window(0.05).bias_hat[-1] > 0.004, timeout=30.0,
                 what="d̂ on its way to δ = 0.01 rad")
        tick = int(link.window(0.01).tick[-1])
        assert session.command("reset_estimator") == "estimator reset: acknowledged"

        def restarted():
            window = link.window(1.0)
            after = window.bias_hat[window.tick > tick]
            after = after[np.isfinite(after)]
            return len(after) > 0 and abs(after[0]) < 1e-4

        # The tick after the reset holds (no estimate yet, NaN); the next starts at d̂ = 0.
        wait_for(restarted, what="d̂ back at 0 at the first ticks after the command")
        status = link.status()
        assert status.mode == "armed", link.client.status()["safety_events"]
        events, _, _ = link.client.telemetry.events_since(0)
        assert any(e.get("what") == "reset_estimator" and e.get("reason") == "accepted"
                   for e in events)
    finally:
        session.set_bias(0.0)


def test_the_supervisors_limits_come_from_the_loop(link, server):
    reported = link.client.limits()
    assert link.limits == reported == SafetyLimits.for_params(design_study())
    panels = Panels(server.gui, Session(link), lambda name: name)
    assert panels.inputs["current_limit"].max == reported.max_current
    assert panels.inputs["tilt_cutoff"].max == reported.tilt_limit
    panels.inputs["current_limit"].value = reported.max_current + 1.0
    assert "looser than the supervisor's" in panels.guards["controller"].status.text
    assert link.tunables.tunables.max_current == reported.max_current


def test_the_loop_announces_its_plant_options(link, server):
    """The link reads what the loop was started with from its announcement: a simulated
    plant that carries the accelerometer boards lets the Sensors folder switch to them (the
    announcement once held no plant options, and the dropdown stayed disabled)."""
    assert link.client.announcement["backend_options"]["accelerometers"] is True
    assert link.reports_accelerometers and link.rig_file is None
    panels = Panels(server.gui, Session(link), lambda name: name)
    assert not panels.inputs["pendulum_sensor"].disabled


def test_encoder_resolution_from_the_sensors_folder_reaches_the_plant(link, server):
    """Ideal encoders (0 counts/rev) with no noise read the true angles exactly; the
    design study's 10000/48-count encoders do not."""
    panels = Panels(server.gui, Session(link), lambda name: name)
    assert link.tunables.tunables.noise_std == 0.0
    rounded = link.client.snapshot(0.2)
    assert not np.array_equal(rounded["wheel_angle_measured"], rounded["wheel_angle"])
    panels.inputs["pendulum_cpr"].value = 0.0
    panels.inputs["wheel_cpr"].value = 0.0
    try:
        assert (link.tunables.tunables.pendulum_cpr, link.tunables.tunables.wheel_cpr) == (0, 0)
        version = link._version

        def exact():
            rows = link.client.snapshot(0.2)
            now = np.flatnonzero(rows["tunables_version"] == version)[1:]  # 1st: old reading
            bias = rows["bias_injected"][now]
            return len(now) > 50 and np.array_equal(
                rows["theta_measured"][now], rows["theta"][now] + bias) and np.array_equal(
                rows["wheel_angle_measured"][now], rows["wheel_angle"][now])

        wait_for(exact, what="readings equal to the true angles")
    finally:
        panels.inputs["pendulum_cpr"].value = 10000.0
        panels.inputs["wheel_cpr"].value = 48.0
    assert (link.tunables.tunables.pendulum_cpr, link.tunables.tunables.wheel_cpr) == (10000, 48)


def test_attach_refuses_a_different_backend(link):
    with pytest.raises(UserError, match="already runs the sim backend"):
        connect(LoopRequest(name=NAME, backend="can"))
    attached = connect(LoopRequest(name=NAME))
    assert attached.process is None and attached.backend == "sim"
    attached.close()
    assert link.status().connected


def _read_address(proc: subprocess.Popen, timeout: float) -> str:
    """The dashboard's address line from its stdout, without ever blocking past ``timeout``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        ready, _, _ = select.select([proc.stdout], [], [], 0.1)
        if ready:
            line = proc.stdout.readline()
            if not line:
                break
            if line.startswith("rwp-twin dashboard: http://127.0.0.1:"):
                return line
    raise AssertionError(f"no dashboard address within {timeout} s (exit {proc.poll()})")


def _stop_loop(name: str) -> None:
    with contextlib.suppress(UserError):
        os.kill(read_announcement(name)["pid"], signal.SIGTERM)


def test_killing_the_dashboard_leaves_the_loop_running():
    name = f"{NAME}-kill"
    serve = subprocess.Popen(
        [sys.executable, "-m", "rwp_twin", "serve", "--name", name, "--port", "0"],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, start_new_session=True,
    )
    try:
        _read_address(serve, timeout=60.0)
        loop_pid = read_announcement(name)["pid"]
        os.killpg(serve.pid, signal.SIGKILL)  # the loop runs in a session of its own
        serve.wait(10)
        with LoopClient.attach(name) as client:  # a restarted dashboard re-attaches
            head = client.telemetry.head
            wait_for(lambda: client.telemetry.head > head + 100, what="the loop to keep ticking")
            assert read_announcement(name)["pid"] == loop_pid
            # `rwp-twin serve` starts the authors' final estimator, so d̂ shows converging.
            assert client.tunables().estimator == "homd-bias"
            client.shutdown()
    finally:
        if serve.poll() is None:
            os.killpg(serve.pid, signal.SIGKILL)
            serve.wait(10)
        _stop_loop(name)
