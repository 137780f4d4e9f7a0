"""Nothing heavy runs beside E-STOP (probe part 2, D1): the page's fits, estimator runs and
maps run in worker processes that can be cancelled and live under a time and a memory
budget, and E-STOP reaches the loop within 50 ms while a long fit runs."""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

import msgspec
import numpy as np
import pytest
import viser
from websockets.sync.client import connect

from rwp_twin.dashboard.app import Dashboard
from rwp_twin.dashboard.identify_panel import SHIPPED_LOGS
from rwp_twin.dashboard.launch import LoopRequest, start, stop_owned
from rwp_twin.dashboard.probe import _camera_message
from rwp_twin.dashboard.worker import GIB, Budget, CancelledError, Worker
from rwp_twin.errors import UserError
from rwp_twin.params import rig
from rwp_twin.runtime.telemetry import COLUMN_INDEX

# times the E-STOP beside a fit, and the workers' time budgets (docs/testing.md)
pytestmark = pytest.mark.serial

ESTOP_BOUND = 0.050
"""E-STOP's promise: from the click's arrival to the loop's latch [s]."""
RATE = 200.0
"""Rate of the test's loop [Hz]: the loop answers a command in the slack after a tick, so a
latch is logged with the time of the tick before it (see _latency)."""
CLICKS = 5
"""E-STOPs measured during one fit; their median is held to ESTOP_BOUND. A loaded 2-core
machine can stall any one process for tens of ms now and then (the worker runs at nice
10, so it is not the cause); three of five stalled would be the machine, not the page.
Today's tree holds each click behind a compiled call of seconds."""


def long_log(folder: Path, copies: int = 280, gap: float = 100.0,
             name: str = "chirp_long_gap.csv") -> Path:
    """chirp-a ``copies`` times over (times continuing) with its last row ``gap`` s late
    (probe: chirp_gapN). Since identify cuts a log at such a gap and sizes its sub-steps
    per interval, only the length makes the fit long: 16 copies fit in about 2.5 s of CPU,
    280 (60 MB, within the 64 MiB a log may have) in about 16 s (measured 2026-12-23)."""
    lines = (SHIPPED_LOGS / "chirp-a.csv").read_text().splitlines()
    header, rows = lines[0], [line.split(",") for line in lines[1:]]
    span = float(rows[-1][0]) + 0.002
    out = [header]
    for k in range(copies):
        out += [",".join([f"{float(r[0]) + k * span:.5f}", *r[1:]]) for r in rows]
    last = out[-1].split(",")
    out[-1] = ",".join([f"{float(last[0]) + gap:.5f}", *last[1:]])
    path = folder / name
    path.write_text("\n".join(out) + "\n")
    return path


@pytest.fixture(scope="module")
def link():
    link = start(LoopRequest(name=f"test-worker-{os.getpid()}", params=rig(), rate=RATE), "sim")
    yield link
    stop_owned(link)


def _wait(condition, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.02)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def _loop_origin(link) -> float:
    """The loop's time origin on this machine's monotonic clock [s]: a row's heartbeat is
    the tick's wake-up (monotonic), its ``t`` that wake-up minus the origin."""
    reader = link.client.telemetry
    for _ in range(1000):
        beat = reader.heartbeat
        row = reader.latest(1)
        if len(row) and reader.heartbeat == beat:  # no tick was written in between
            return beat - float(row[0][COLUMN_INDEX["t"]])
    raise AssertionError("the loop's telemetry never held still for one read")


def _latency(link, clicked: float, since: int, origin: float) -> float:
    """When the loop logged the E-STOP after ``clicked`` (monotonic), minus ``clicked`` [s].

    An event carries the time of the tick before the command was read, so one period is
    added: the figure is an upper bound of the true delay."""
    deadline = clicked + 10.0
    while time.monotonic() < deadline:
        events, _, _ = link.client.telemetry.events_since(since)
        for event in events:
            if event.get("what") == "e-stop":
                return float(event["t"]) + origin + 1.0 / RATE - clicked
        time.sleep(0.005)
    raise AssertionError("E-STOP did not reach the loop within 10 s of the click while the "
                         "fit ran (the fit held the serve process's interpreter lock)")


def test_estop_reaches_the_loop_within_50_ms_while_a_long_fit_runs(link, tmp_path):
    board = Dashboard(link, port=0)
    try:
        origin = _loop_origin(link)
        # Three of the longest logs a log may be: one (16 CPU s) ended before the five clicks
        # were done (measured: 5 CPU s in, 15 CPU s at the fifth), and Cancel ends it anyway.
        board.identify.paths.value = "; ".join(
            str(long_log(tmp_path, name=f"chirp_long_gap_{k}.csv")) for k in range(3))
        board.identify.start_fit()
        # Well inside the fit: run in the serve process, today's tree held the interpreter
        # lock for 1.4 s after about 15 s of the fit's CPU time, then for over a minute.
        _wait(lambda: _fit_cpu(board) >= FIT_CPU or not board.identify_state.running, 900.0,
              f"{FIT_CPU:g} s of the fit's CPU time")
        worker = board.identify_state.worker
        pid = worker.pid  # the fit runs in a process of its own
        assert pid not in (None, os.getpid())
        assert board.identify_state.running, ("the fit ended before the E-STOPs: lengthen it "
                                              f"({board.identify.guard.status.text})")
        delays = []
        with connect(board.websocket_url, subprotocols=[f"viser-v{viser.__version__}"],
                     max_size=None, open_timeout=10) as socket:
            socket.send(_camera_message())
            time.sleep(0.5)  # the server counts the client once the camera message is in
            button = board.panels.inputs["button_estop"]._impl.uuid
            for _ in range(CLICKS):
                link.command("reset")  # releases the latch of the click before
                since = link.client.telemetry.events_since(0)[1]
                clicked = time.monotonic()
                socket.send(msgspec.msgpack.encode({"type": "GuiUpdateMessage", "uuid": button,
                                                    "updates": {"value": True}}))
                delays.append(_latency(link, clicked, since, origin))
                time.sleep(0.3)
        still_fitting = board.identify_state.running
        median = statistics.median(delays)
        assert median < ESTOP_BOUND, (
            f"E-STOP took {', '.join(f'{d * 1e3:.0f}' for d in delays)} ms while the fit ran "
            f"(median {median * 1e3:.0f} ms, bound {ESTOP_BOUND * 1e3:.0f} ms)")
        assert still_fitting, ("the fit ended during the E-STOPs: the figures prove nothing "
                               f"({board.identify.guard.status.text})")
        # Cancel fit kills the fit's process at once.
        assert board.identify.cancel_fit() == "identify: fit cancelled"
        _wait(lambda: not _alive(pid), 5.0, "the fit's process to die after Cancel fit")
        assert not board.identify_state.running and board.identify.cancel_button.disabled
    finally:
        board.stop()


FIT_CPU = 5.0
"""CPU seconds of the fit before the E-STOPs: past its log reading and smoothing."""


def _cpu(stat: Path) -> float:
    fields = stat.read_text().rpartition(")")[2].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _fit_cpu(board) -> float:
    """CPU time [s] the fit has used, wherever it runs: its worker process, or (today's
    tree) the dashboard's identify-fit thread."""
    worker = getattr(board.identify_state, "worker", None)
    if worker is not None and worker.pid is not None:
        return _cpu(Path(f"/proc/{worker.pid}/stat"))
    for thread in threading.enumerate():
        if thread.name == "identify-fit" and thread.native_id is not None:
            return _cpu(Path(f"/proc/self/task/{thread.native_id}/stat"))
    return 0.0


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    stat = Path(f"/proc/{pid}/stat")
    return not (stat.exists() and stat.read_text().rpartition(")")[2].split()[0] == "Z")


def _spin(seconds: float) -> int:
    """Busy for ``seconds`` of wall-clock time; the worker's pid."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        pass
    return os.getpid()


def _allocate(gib: float) -> int:
    return int(np.ones(int(gib * GIB / 8)).size)


def _refuse(message: str) -> None:
    raise UserError(message)


def test_a_worker_runs_cancels_and_keeps_its_budgets():
    worker = Worker("job", Budget(seconds=3.0, memory=2 * GIB))
    try:
        pid = worker.run(_spin, 0.0)
        assert pid != os.getpid() and worker.run(_spin, 0.0) == pid  # one process, kept
        with pytest.raises(UserError, match=r"^job: needs more than the 2 GiB of memory"):
            worker.run(_allocate, 4.0)
        with pytest.raises(UserError, match=r"^no such thing$"):
            worker.run(_refuse, "no such thing")
        started = time.monotonic()
        with pytest.raises(UserError, match=r"^job: stopped after 3 s \(the dashboard's time"):
            worker.run(_spin, 60.0)
        assert time.monotonic() - started < 10.0
        # Cancel from another thread: the job's process is killed, the next job gets another.
        result: list[BaseException] = []

        def run() -> None:
            try:
                worker.run(_spin, 60.0)
            except BaseException as exc:
                result.append(exc)

        thread = threading.Thread(target=run)
        thread.start()
        _wait(lambda: worker.pid is not None and worker.busy, 30.0, "the job to start")
        running = worker.pid
        assert worker.cancel()
        thread.join(5.0)
        assert not thread.is_alive() and isinstance(result[0], CancelledError)
        assert not _alive(running) and worker.run(_spin, 0.0) != running
    finally:
        worker.close()


def test_a_worker_ignores_ctrl_c_and_runs_at_a_lower_priority():
    worker = Worker("job", Budget(seconds=30.0, memory=2 * GIB))
    try:
        pid = worker.run(_spin, 0.0)
        os.kill(pid, 2)  # SIGINT, as Ctrl-C sends it to the terminal's whole process group
        assert worker.run(_spin, 0.0) == pid
        assert os.getpriority(os.PRIO_PROCESS, pid) >= os.getpriority(os.PRIO_PROCESS, 0) + 10 \
            or os.getpriority(os.PRIO_PROCESS, pid) == 19
        assert Path(f"/proc/{pid}/comm").read_text().strip() == "rwp-worker"
    finally:
        worker.close()


_FRESH_FORK_SERVER = """
import os, signal, sys
from multiprocessing import forkserver
from rwp_twin.dashboard.worker import GIB, Budget, Worker, ensure_fork_server
ensure_fork_server()
server = forkserver._forkserver._forkserver_pid
os.kill(server, signal.SIGINT)  # as Ctrl-C does, while the server still imports PRELOAD
worker = Worker("job", Budget(seconds=60.0, memory=2 * GIB))
worker.run(os.getpid)
print(forkserver._forkserver._forkserver_pid == server)
worker.close()
"""


def test_ctrl_c_while_the_fork_server_imports_prints_no_traceback_and_keeps_it():
    # A fresh interpreter, so that the fork server is started here and not by an earlier test.
    # The SIGINT is sent right after the server is spawned, while its preload imports (seconds)
    # run: before the fix the server died of it (or, once past interpreter start-up, printed a
    # KeyboardInterrupt traceback: seen on `timeout -s INT 20 rwp-twin serve` in the probe
    # re-run) and the job then ran in a new server.
    done = subprocess.run([sys.executable, "-c", _FRESH_FORK_SERVER], capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "KeyboardInterrupt" not in done.stderr, done.stderr
    assert done.stdout.strip() == "True", "the job did not run in the fork server that got SIGINT"


_IDLE_CLOSE = """
import sys
sys.path.insert(0, {tests!r})
from rwp_twin.dashboard.worker import GIB, Budget, Worker
from runtime_helpers import keep_a_semaphore
worker = Worker("job", Budget(seconds=60.0, memory=2 * GIB))
worker.run(keep_a_semaphore)
worker.close()
"""


def test_closing_an_idle_worker_lets_it_end_and_release_its_semaphores():
    # numba's parallel code makes a multiprocessing lock in the worker that keeps it; a
    # killed worker left it to the resource tracker, which warned of a leaked semaphore at
    # every `serve` exit after the region map had run. Closed while idle, the worker ends by
    # itself and releases it.
    tests = str(Path(__file__).resolve().parent)
    done = subprocess.run([sys.executable, "-c", _IDLE_CLOSE.format(tests=tests)],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "leaked semaphore" not in done.stderr, done.stderr
