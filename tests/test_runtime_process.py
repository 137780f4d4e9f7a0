"""The loop in a process of its own: clients attach, change tunables, die, come back."""

from __future__ import annotations

import signal
import subprocess
import sys

import pytest

from rwp_twin.params import rig
from rwp_twin.runtime.channel import CommandRejectedError, LoopUnavailableError
from rwp_twin.runtime.config import LoopConfig
from rwp_twin.runtime.process import LoopClient, LoopSpec, start_loop_process
from rwp_twin.runtime.telemetry import COLUMN_INDEX
from rwp_twin.runtime.tunables import Tunables, TunablesError
from tests.runtime_helpers import announced, attach_telemetry, unique_name, wait_for

# The smallest client there is: the command channel only (starts fast: no control imports).
# Serial (docs/testing.md): a real-time loop process.
pytestmark = pytest.mark.serial


CLIENT = """
import sys, time
from pathlib import Path
from rwp_twin.runtime.channel import CommandClient
from rwp_twin.runtime.discovery import read_announcement
client = CommandClient(Path(read_announcement(sys.argv[1])["socket"]))
client.request("status")
print("attached", flush=True)
time.sleep(60)
"""


def spec(name: str, **config) -> LoopSpec:
    params = rig()
    return LoopSpec(
        params,
        Tunables.defaults(params),
        LoopConfig(rate=200.0, rt_priority=0, **config),
        name=name,
        backend_options={"theta0": 0.05, "rng_seed": 1},
    )


def client_process(name: str) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-c", CLIENT, name], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "attached"
    return proc


@pytest.fixture(scope="module")
def loop():
    with start_loop_process(spec(unique_name("proc"))) as process:
        yield process
    assert not process.alive and announced(process.name) is None


def test_a_client_changes_tunables_and_the_loop_applies_them(loop):
    with loop.client() as client:
        before = client.status()["tunables_version"]
        prepared = client.set_tunables(estimator="homd", Q=[1.2, 0.5, 0.5])
        status = wait_for(lambda: (s := client.status())["tunables_version"] > before and s)
        assert status["tunables"]["estimator"] == "homd"
        rows = client.telemetry.latest(5)
        assert rows[-1, COLUMN_INDEX["tunables_version"]] == before + 1
        assert client.tunables() == prepared.tunables


def test_invalid_tunables_are_refused_before_and_by_the_loop(loop):
    with loop.client() as client:
        with pytest.raises(TunablesError, match="noise_std"):
            client.set_tunables(noise_std=-1.0)
        wire = client.tunables().replace(R=2.0)
        bad = {"tunables": wire.to_dict(), "estimator_kind": 99, "estimator_params": [],
               "K": [0, 0, 0]}
        with pytest.raises(CommandRejectedError, match="estimator kind 99"):
            client.request("set_tunables", **bad)


def test_kill_9_of_a_client_leaves_the_loop_running_and_armed(loop):
    doomed = client_process(loop.name)
    with loop.client() as client:
        assert wait_for(lambda: client.status()["clients"] == 2)
        tick = client.status()["tick"]
        doomed.send_signal(signal.SIGKILL)
        doomed.wait(10)
        status = wait_for(lambda: (s := client.status())["clients"] == 1 and s)
        # Polled on the loop's own tick count, not a sleep: 60 more ticks at 200 Hz.
        later = wait_for(lambda: (s := client.status())["tick"] > status["tick"] + 60 and s,
                         what="the loop to tick on")
        assert later["mode"] == "armed" and later["tick"] > tick, later["safety_events"]
        assert later["safety_events"] == status["safety_events"]
    with loop.client() as again:  # and anyone can attach afresh
        assert again.status()["mode"] == "armed"


def test_the_same_name_cannot_be_started_twice(loop):
    with pytest.raises(LoopUnavailableError, match="already running"):
        start_loop_process(spec(loop.name))


def test_a_loop_that_cannot_start_says_why():
    bad = spec(unique_name("bad"))
    bad = LoopSpec(bad.params, bad.tunables.replace(max_current=50.0), bad.config, name=bad.name)
    with pytest.raises(LoopUnavailableError, match="exceeds the motor's 5 A"):
        start_loop_process(bad)


def test_with_the_disarm_policy_the_loop_disarms_when_its_clients_are_gone():
    name = unique_name("alone")
    with start_loop_process(spec(name, on_clients_gone="disarm", client_timeout=0.3)) as loop:
        reader = attach_telemetry(name)  # shared memory only: not a client
        only_client = client_process(name)
        only_client.send_signal(signal.SIGKILL)
        only_client.wait(10)

        def disarmed():
            events, _, _ = reader.events_since(0)
            return [e for e in events if e["what"] == "disarmed"]

        (event,) = wait_for(disarmed, 10, "the loop to disarm")
        assert event["reason"] == "no client connected for 0.3 s"
        assert loop.alive
        with LoopClient.attach(name) as client:  # a new client takes over
            assert client.status()["mode"] == "disarmed"
            client.arm()
            assert client.status()["mode"] == "armed"
        reader.close()
