"""The dashboard on the moteus and MIT-mode rigs, as tests/test_dashboard_can.py does it on
the ODrive rig: the emulated rig (``rwp-twin emulate --rig``) over ``udp_multicast`` on a
port of this test's own, the dashboard's switch from the simulated plant to the CAN rig,
and the Arm command the browser's button sends, which balances it."""

from __future__ import annotations

import contextlib
import functools
import os
import random
import re
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rwp_twin.dashboard.launch import LoopRequest, loop_spec, start, stop_owned
from rwp_twin.dashboard.session import Session
from rwp_twin.params import preset
from rwp_twin.shipped import rig_names
from tests.rig_files import with_slack
from tests.runtime_helpers import wait_for as shared_wait_for

# Serial (docs/testing.md): an emulated rig and a loop in two processes on udp_multicast.
pytestmark = pytest.mark.serial

HARDWARE = Path(__file__).resolve().parents[1] / "hardware"
wait_for = functools.partial(shared_wait_for, timeout=10.0, what="condition")


@pytest.fixture(params=["emulated-moteus", "emulated-ak"])
def rig_file(request, tmp_path):
    """The shipped rig on a multicast port no other test run uses, and its emulator."""
    name = request.param
    port = random.Random(f"dashboard-{name}-{os.getpid()}").randrange(40_000, 60_000)
    text = (HARDWARE / f"{name}.toml").read_text(encoding="utf-8")
    text, count = re.subn(r"(?m)^port = \d+$", f"port = {port}", text)
    assert count == 1
    path = tmp_path / f"{name}.toml"
    path.write_text(with_slack(text), encoding="utf-8")
    emulator = subprocess.Popen(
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


def test_the_shipped_rigs_are_offered_by_name() -> None:
    assert {"emulated-moteus", "emulated-ak"} <= set(rig_names())


def test_the_switch_takes_the_rig_and_the_browsers_arm_balances_it(rig_file) -> None:
    name = f"test-dashboard-drives-{os.getpid()}-{rig_file.stem}"
    request = LoopRequest(name=name, backend="sim", params=preset("rig"), rig=rig_file)
    spec = loop_spec(request, "can")  # what the backend switch checks first
    assert spec.backend == "can" and spec.config.arm is False, "a rig starts disarmed"
    link = start(request, "can")
    try:
        status = wait_for(lambda: (s := link.status()).connected and s, what="the loop")
        assert status.backend == "can" and status.mode == "disarmed"
        session = Session(link)
        session.command("arm")
        wait_for(lambda: link.status().mode == "armed", what="armed")
        time.sleep(1.0)
        window = link.window(1.0)
        assert window.current_measured is not None
        assert abs(window.theta_measured).max() < 0.05  # the emulated pendulum stays up
        session.command("disarm")
        wait_for(lambda: link.status().mode == "disarmed", what="disarmed")
    finally:
        stop_owned(link)
