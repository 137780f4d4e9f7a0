"""No orphans: SIGKILL of each kind of parent, then nothing outlives it beyond its rule.

The rule (docs/runtime.md, "Lifetime"): a loop started for a bench or a script ends as soon
as its parent dies; a loop a dashboard started outlives the dashboard while a client is
attached and for ``--loop-grace`` seconds after, then ends; with ``--keep-loop`` it stays.
What a SIGKILLed loop leaves (announcement, socket, segment) goes at the next loop's start.
Every wait polls ``/proc`` and ``/dev/shm`` with a deadline and says what it waited for.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from runtime_helpers import announced, children_of, process_gone, unique_name, wait_for

from rwp_twin.runtime.discovery import (
    PARTIAL_FILE_AGE,
    announcement_path,
    socket_path,
    sweep_stale_files,
)
from rwp_twin.runtime.lifetime import ParentWatch
from rwp_twin.runtime.process import LoopClient
from rwp_twin.runtime.shm import shm_directory

# Serial (docs/testing.md): real-time loop and dashboard processes, their signals and deaths.
pytestmark = pytest.mark.serial


STARTUP = 120.0
"""Deadline for a loop process to come up on a loaded machine (numba loads its cache) [s]."""
ENDING = 60.0
"""Deadline for a loop to end once its rule says so [s]: it stops at once, but exiting
the interpreter took up to 20 s at a load average of 28 on two cores."""


def _segments(name: str) -> list[Path]:
    return list(shm_directory().glob(f"rwp-twin-{name}-*"))


def _leftovers(name: str) -> list[str]:
    paths = [announcement_path(name), socket_path(name), *_segments(name)]
    return [str(p) for p in paths if p.exists()]


def _kill_quietly(pid: int) -> None:
    with contextlib.suppress(ProcessLookupError):
        os.kill(pid, signal.SIGKILL)


def _loop_pid(name: str) -> int:
    announcement = wait_for(lambda: announced(name), STARTUP, f"loop {name} to announce itself")
    return int(announcement["pid"])


_SCRIPT_PARENT = """
import sys, time
from rwp_twin.params import design_study
from rwp_twin.runtime.config import LoopConfig
from rwp_twin.runtime.process import LoopSpec, start_loop_process
from rwp_twin.runtime.tunables import Tunables
params = design_study()
spec = LoopSpec(params, Tunables.defaults(params), LoopConfig(rate=200.0, rt_priority=0),
                name=sys.argv[1])
loop = start_loop_process(spec)
print(loop.pid, flush=True)
time.sleep(600)
"""


def test_a_loop_started_by_a_script_ends_with_it():
    name = unique_name("life-script")
    parent = subprocess.Popen([sys.executable, "-c", _SCRIPT_PARENT, name],
                              stdout=subprocess.PIPE, text=True)
    loop_pid = _loop_pid(name)
    try:
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait(10)
        wait_for(lambda: process_gone(loop_pid), ENDING,
                 f"loop {loop_pid} to end after its parent was SIGKILLed (policy 'stop')")
        wait_for(lambda: not _leftovers(name), ENDING,
                 f"the loop's files to go: {_leftovers(name)}")
    finally:
        _kill_quietly(parent.pid)
        _kill_quietly(loop_pid)


def test_killing_bench_loop_leaves_no_process_and_no_file():
    """The probe's reproduction: SIGKILL of `bench loop` while a case runs."""
    bench = subprocess.Popen(
        [sys.executable, "-m", "rwp_twin", "bench", "loop", "--duration", "20", "--repeats", "1",
         "--cases", "with_reader", "--rate", "200", "--rt-priority", "0"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    name = f"bench-{bench.pid}-with_reader0"
    loop_pid = _loop_pid(name)
    try:
        wait_for(lambda: len(children_of(bench.pid)) >= 2, STARTUP,
                 "the bench's reader to start beside its loop")
        workers = [p for p in children_of(bench.pid) if p != loop_pid]
        os.kill(bench.pid, signal.SIGKILL)
        bench.wait(10)
        for pid in (loop_pid, *workers):
            wait_for(lambda pid=pid: process_gone(pid), ENDING,
                     f"bench child {pid} to end after the bench was SIGKILLed")
        wait_for(lambda: not _leftovers(name), ENDING,
                 f"the bench loop's files to go: {_leftovers(name)}")
    finally:
        _kill_quietly(bench.pid)
        _kill_quietly(loop_pid)


def test_what_a_killed_run_leaves_is_swept_at_the_next_start(tmp_path):
    name = unique_name("life-run")
    run = subprocess.Popen(
        [sys.executable, "-m", "rwp_twin", "run", "--name", name, "--rate", "200",
         "--rt-priority", "0", "--no-status", "--record", str(tmp_path / "rec")],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        assert _loop_pid(name) == run.pid
        wait_for(lambda: children_of(run.pid), STARTUP, "the run's recorder to start")
        recorder = children_of(run.pid)[0]
        os.kill(run.pid, signal.SIGKILL)
        run.wait(10)
        wait_for(lambda: process_gone(recorder), ENDING,
                 f"the recorder {recorder} to drain and end after the run was SIGKILLed")
        assert _leftovers(name), "a SIGKILLed run should have left its files (nothing to test)"
        nxt = subprocess.run(
            [sys.executable, "-m", "rwp_twin", "run", "--name", unique_name("life-next"),
             "--rate", "200", "--rt-priority", "0", "--no-status", "--duration", "0.2"],
            capture_output=True, text=True, timeout=STARTUP)
        assert nxt.returncode == 0, nxt.stderr
        assert not _leftovers(name), f"the next start left {_leftovers(name)}"
    finally:
        _kill_quietly(run.pid)


def _serve(name: str, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "rwp_twin", "serve", "--name", name, "--port", "0",
         "--rate", "200", *extra],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)


def test_a_loop_a_dashboard_started_outlives_it_for_the_grace_then_ends():
    name = unique_name("life-serve")
    grace = 3.0
    serve = _serve(name, "--loop-grace", str(grace))
    loop_pid = _loop_pid(name)
    try:
        os.kill(serve.pid, signal.SIGKILL)
        serve.wait(10)
        killed = time.monotonic()
        # A restarted dashboard re-attaches within the grace; while it is attached the
        # loop stays, however long that is.
        with LoopClient.attach(name, timeout=10.0) as client:
            time.sleep(grace + 1.0)
            assert not process_gone(loop_pid), "the loop ended while a client was attached"
            assert client.status()["mode"] == "armed"
        detached = time.monotonic()
        wait_for(lambda: process_gone(loop_pid), grace + ENDING,
                 f"loop {loop_pid} to end {grace:g} s after the last client left")
        assert time.monotonic() - detached >= grace - 0.5, "the loop ended before its grace"
        assert time.monotonic() - killed >= 2 * grace
        wait_for(lambda: not _leftovers(name), ENDING, f"files to go: {_leftovers(name)}")
    finally:
        _kill_quietly(serve.pid)
        _kill_quietly(loop_pid)


def test_keep_loop_leaves_the_loop_running_after_the_dashboard_dies():
    name = unique_name("life-keep")
    serve = _serve(name, "--keep-loop", "--loop-grace", "0")
    loop_pid = _loop_pid(name)
    try:
        os.kill(serve.pid, signal.SIGKILL)
        serve.wait(10)
        time.sleep(3.0)
        assert not process_gone(loop_pid), "--keep-loop: the loop ended with its dashboard"
    finally:
        _kill_quietly(serve.pid)
        with contextlib.suppress(Exception), LoopClient.attach(name, timeout=10.0) as client:
            client.shutdown()
        wait_for(lambda: process_gone(loop_pid), ENDING, "the kept loop to shut down")


class _Engine:
    """What ParentWatch uses of a loop (lifetime.WatchedLoop)."""

    def __init__(self, clients: int, simulated: bool) -> None:
        self.clients = clients
        self.simulated = simulated
        self.stopped: str | None = None
        self.disarmed: str | None = None
        self.events: list[str] = []

    def disarm(self, reason: str) -> None:
        self.disarmed = reason

    def request_stop(self, reason: str) -> None:
        self.stopped = reason

    def emit(self, kind: str, what: str, reason: str) -> None:
        self.events.append(what)


def _orphan(policy: str, grace: float = 2.0) -> ParentWatch:
    watch = ParentWatch(os.getppid() + 10_000_000, policy, grace)  # a parent that is not ours
    return watch


def test_the_rule_on_a_virtual_clock():
    engine = _Engine(clients=0, simulated=False)
    stop = _orphan("stop")
    stop.check(0.0, engine)
    assert engine.stopped and engine.events == ["parent gone"]

    engine = _Engine(clients=1, simulated=False)
    grace = _orphan("grace", 2.0)
    for t in (0.0, 1.0, 5.0):
        grace.check(t, engine)
    assert engine.stopped is None, "ended with a client attached"
    engine.clients = 0
    grace.check(6.0, engine)
    grace.check(7.9, engine)
    assert engine.stopped is None, "ended before the grace ran out"
    grace.check(8.0, engine)
    assert engine.disarmed and engine.stopped, "a rig is disarmed, then the loop ends"

    sim = _Engine(clients=0, simulated=True)
    watch = _orphan("grace", 0.0)
    watch.check(0.0, sim)
    assert sim.stopped and sim.disarmed is None

    kept = _Engine(clients=0, simulated=False)
    keep = _orphan("keep")
    keep.check(0.0, kept)
    keep.check(1e6, kept)
    assert kept.stopped is None and kept.events == ["parent gone"]

    alive = _Engine(clients=0, simulated=False)
    ours = ParentWatch(os.getppid(), "stop")
    ours.check(0.0, alive)
    assert alive.stopped is None and not alive.events


@pytest.mark.parametrize("policy, grace", [("later", 1.0), ("grace", -1.0),
                                           ("grace", float("nan"))])
def test_bad_policies_are_refused(policy, grace):
    with pytest.raises(ValueError):
        ParentWatch(1, policy, grace)


def _socket_file(path: Path) -> None:
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    listener.bind(str(path))
    listener.close()  # the file stays, nobody listens


def test_sweep_removes_dead_announcements_and_unclaimed_old_sockets():
    name, lone, young = (unique_name("life-stale") for _ in range(3))
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)
    announcement_path(name).write_text(f'{{"pid": {int(dead.stdout)}}}', encoding="utf-8")
    _socket_file(socket_path(name))
    _socket_file(socket_path(lone))
    old = time.time() - 2 * PARTIAL_FILE_AGE
    os.utime(socket_path(lone), (old, old))
    _socket_file(socket_path(young))  # maybe a loop that is starting: left alone
    removed = sweep_stale_files()
    assert {announcement_path(name), socket_path(name), socket_path(lone)} <= set(removed)
    assert not _leftovers(name) and not _leftovers(lone)
    assert socket_path(young).exists(), "a fresh socket without announcement was removed"
    socket_path(young).unlink()


@pytest.mark.parametrize("host", ["bogus.invalid", "999.1.1.1", "8.8.8.8"])
def test_serve_on_a_bad_host_says_so_in_one_line_before_starting_a_loop(host):
    name = unique_name("life-host")
    result = subprocess.run(
        [sys.executable, "-m", "rwp_twin", "serve", "--host", host, "--port", "0",
         "--name", name], capture_output=True, text=True, timeout=STARTUP)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and f"--host {host}" in lines[0], result.stderr
    assert announced(name) is None and not _leftovers(name), "a loop was started for nothing"


def test_sigterm_while_serve_starts_ends_it_and_its_loop():
    name = unique_name("life-term")
    serve = _serve(name, "--loop-grace", "1")
    loop_pid = _loop_pid(name)  # the loop is up; the dashboard may still be starting
    try:
        os.kill(serve.pid, signal.SIGTERM)
        serve.wait(ENDING)
        wait_for(lambda: process_gone(loop_pid), ENDING,
                 f"loop {loop_pid} to end after SIGTERM of the serve that started it")
        wait_for(lambda: not _leftovers(name), ENDING, f"files to go: {_leftovers(name)}")
    finally:
        _kill_quietly(serve.pid)
        _kill_quietly(loop_pid)
