"""The dashboard on the CAN rig: the emulated ODrive rig (``rwp-twin emulate``) over
``udp_multicast`` on a port of this test's own, a loop process on the CAN backend, and the
dashboard's link, panels and charts on it."""

from __future__ import annotations

import contextlib
import functools
import os
import random
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import viser

from rwp_twin.dashboard.launch import LoopRequest, connect, start, stop_owned
from rwp_twin.dashboard.panels import Panels
from rwp_twin.dashboard.plots import LivePlots
from rwp_twin.dashboard.session import Session
from rwp_twin.errors import UserError
from tests.rig_files import with_slack
from tests.runtime_helpers import wait_for as shared_wait_for

# Serial (docs/testing.md): an emulated rig and a loop in two processes on udp_multicast.
pytestmark = pytest.mark.serial


EMULATED = Path(__file__).resolve().parents[1] / "hardware" / "emulated-odrive.toml"
NAME = f"test-dashboard-can-{os.getpid()}"


# The shared poller, with this module's patience.
wait_for = functools.partial(shared_wait_for, timeout=10.0, what="condition")


@pytest.fixture(scope="module")
def rig_file(tmp_path_factory):
    """The emulated rig on a multicast port no other test run uses, and its emulator."""
    port = random.Random(f"dashboard-{os.getpid()}").randrange(40_000, 60_000)
    text = EMULATED.read_text(encoding="utf-8")
    assert "port = 43113" in text
    path = tmp_path_factory.mktemp("rig") / "rig.toml"
    # A loaded machine's time limits (tests/rig_files.py): a stall must not end the session.
    path.write_text(with_slack(text.replace("port = 43113", f"port = {port}")), encoding="utf-8")
    emulator = subprocess.Popen(  # -u: its "serving" line (stderr) must not wait in a buffer
        [sys.executable, "-u", "-m", "rwp_twin", "emulate", "--rig", str(path),
         "--duration", "300"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True,
    )
    try:
        ready, _, _ = select.select([emulator.stderr], [], [], 60.0)
        assert ready and emulator.stderr.readline().startswith("emulate:"), "no emulator"
        yield path
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(emulator.pid, signal.SIGTERM)
        emulator.wait(10)


@pytest.fixture(scope="module")
def link(rig_file):
    link = start(LoopRequest(name=NAME, backend="can", rig=rig_file), "can")
    yield link
    stop_owned(link)


@pytest.fixture
def server():
    srv = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield srv
    srv.stop()


def test_the_rig_starts_disarmed_and_simulation_settings_are_refused(link, server, rig_file):
    status = wait_for(lambda: (s := link.status()).connected and s, what="the loop")
    assert status.backend == "can" and status.mode == "disarmed"
    # The rig file the loop announced (the drive-watchdog warning and the rig picker read it).
    assert link.rig_file == str(rig_file)
    session = Session(link)
    panels = Panels(server.gui, session, lambda name: name)
    assert panels.inputs["bias"].disabled and panels.inputs["diameter"].disabled
    panels.inputs["bias"].value = 0.01
    assert "CAN rig's hardware is real" in panels.guards["sensors"].status.text
    with pytest.raises(UserError, match="CAN rig's hardware is real"):
        session.command("kick", 0.01)
    with pytest.raises(UserError, match="a rig cannot be moved"):
        session.command("reset", 0.05)  # the loop's own refusal


def test_armed_rig_balances_and_the_charts_use_the_finite_difference(link, server):
    session = Session(link)
    session.command("arm")
    wait_for(lambda: link.status().mode == "armed", what="armed")
    time.sleep(1.0)
    window = link.window(1.0)
    assert not window.has_truth and window.current_measured is not None
    assert abs(window.theta_measured).max() < 0.05  # the emulated pendulum stays up
    plots = LivePlots(server.gui)
    plots.update(window, session.wheel_speed_per_bias)
    titles = [c.title for c in plots._charts]
    assert "velocity-estimation error vs finite diff. [rad/s]" in titles
    assert [c.label for c in plots._charts[1].curves] == ["θ̇̂ − θ̇", "θ̇̂r − θ̇r"]
    session.command("disarm")


def test_a_rig_left_without_a_dashboard_is_disarmed(link):
    session = Session(link)
    session.command("arm")
    wait_for(lambda: link.status().mode == "armed", what="armed")
    link.close()  # the dashboard is gone: none of its connections (E-STOP too) is left
    time.sleep(3.0)  # the loop's client timeout is 2 s; then its policy for a rig disarms
    again = connect(LoopRequest(name=NAME))  # a new dashboard re-attaches
    link.client = again.client  # (for the fixture's teardown)
    assert again.process is None and again.backend == "can"
    assert wait_for(lambda: again.status().mode == "disarmed", what="the rig disarmed")
