"""The twin and ``rwp-twin emulate --rig`` on the moteus and MIT-mode rigs, two processes
over udp_multicast (CAN-FD frames for moteus).

Per rig: a short balancing run, then a run during which the emulator is killed with
SIGKILL (a stale trip, not an exception), as tests/test_can_crossprocess.py does for the
ODrive rig, with its generous limits (0.5 s stale limit and watchdog) so that a busy
machine cannot fail them; the 60 s, 1 kHz figures come from ``rwp-twin bench loop
--backend can --rig emulated-moteus`` (and ``emulated-ak``), docs/can.md.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import random
import select
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from rwp_twin.can.backend import DISARMED, CanBackend
from rwp_twin.can.rig import Rig, load_rig
from rwp_twin.runtime.engine import LoopConfig, LoopEngine
from rwp_twin.runtime.supervisor import SafetyLimits
from rwp_twin.runtime.tunables import Tunables, prepare
from tests.rig_files import rig_with_slack

# Serial (docs/testing.md): the emulator and the loop in two processes on udp_multicast.
pytestmark = pytest.mark.serial

HARDWARE = Path(__file__).resolve().parents[1] / "hardware"
RATE = 500.0
START_TIMEOUT = 120.0
"""Longest wait for ``rwp-twin emulate`` to open its bus [s] (a cold numba cache compiles)."""


@contextlib.contextmanager
def _scheduling_restored() -> Iterator[None]:
    policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        yield
    finally:
        os.sched_setscheduler(0, policy, param)


@pytest.fixture(scope="module", params=["emulated-moteus", "emulated-ak"])
def rig_and_emulator(request: pytest.FixtureRequest) -> Iterator[tuple[Rig, subprocess.Popen]]:
    name = request.param
    port = random.Random(f"{os.getpid()}{name}").randrange(40_000, 60_000)
    path = HARDWARE / f"{name}.toml"
    rig = load_rig(path)
    options = {**rig.bus.options, "port": port}
    rig = rig_with_slack(dataclasses.replace(rig, bus=dataclasses.replace(rig.bus,
                                                                         options=options)))
    command = [
        sys.executable, "-m", "rwp_twin", "emulate", "--rig", str(path), "--port", str(port),
        "--watchdog", "0.5", "--theta0", "0.05", "--seed", "1", "--duration", "120",
    ]  # fmt: skip
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _wait_until_serving(process)
        yield rig, process
    finally:
        if process.poll() is None:
            process.kill()
        process.communicate(timeout=10)


def _wait_until_serving(process: subprocess.Popen) -> None:
    """Its first stderr line comes once its bus is open."""
    assert process.stderr is not None
    deadline = time.monotonic() + START_TIMEOUT
    while time.monotonic() < deadline:
        ready, _, _ = select.select([process.stderr], [], [], 0.5)
        if ready:
            line = process.stderr.readline()
            assert line, f"rwp-twin emulate exited: {process.communicate(timeout=10)}"
            if line.startswith("emulate:"):
                return
    raise AssertionError(f"rwp-twin emulate did not open its bus within {START_TIMEOUT:g} s")


def _run(rig: Rig, duration: float, during: threading.Thread | None = None) -> dict:
    backend = CanBackend(rig, wait=False)
    backend.wait_for_feedback(20.0)
    prepared = prepare(Tunables.defaults(rig.params), rig.params, 1 / RATE)
    limits = SafetyLimits.for_params(rig.params, **backend.safety_overrides())
    config = LoopConfig(rate=RATE, duration=duration, limits=limits, rt_priority=50)
    engine = LoopEngine(rig.params, backend, prepared, config)
    if during is not None:
        during.start()
    with _scheduling_restored():
        return engine.run_realtime()


def test_balances_across_processes(rig_and_emulator: tuple[Rig, subprocess.Popen]) -> None:
    rig, process = rig_and_emulator
    summary = _run(rig, 3.0)
    assert process.poll() is None, process.stderr.read() if process.stderr else ""
    assert not summary["faulted"], summary["error"]
    assert [e["what"] for e in summary["safety_events"]] == ["zero current on exit"]
    # The MIT rig's torque field steps 0.24 A (see its rig file): a limit cycle of a few mrad.
    assert abs(summary["final"]["measured"]["theta"]) < 0.02, "balanced from 0.05 rad"
    backend = summary["backend"]
    assert backend["state"] == DISARMED and backend["fault"] is None
    assert backend["round_trip_us"]["samples"] > 100, "torques echoed back"


def test_killing_the_emulator_trips_stale_and_disarms(
    rig_and_emulator: tuple[Rig, subprocess.Popen],
) -> None:
    rig, process = rig_and_emulator
    killer = threading.Timer(1.0, lambda: os.kill(process.pid, signal.SIGKILL))
    summary = _run(rig, 2.0, during=killer)
    killer.join()
    events = summary["safety_events"]
    stale = [e for e in events if e["what"] == "stale measurement"]
    assert stale, json.dumps(events)
    assert "old (limit 500.0 ms)" in stale[0]["reason"]
    assert summary["final"]["mode"] == "disarmed"
    assert summary["backend"]["state"] == DISARMED
    assert not summary["faulted"]  # a trip, not an exception
