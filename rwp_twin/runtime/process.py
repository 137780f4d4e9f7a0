"""The loop process and its clients.

:func:`open_loop` assembles a loop from a :class:`LoopSpec` (backend,
supervisor, control step, telemetry ring, command channel, recorder) and is
what both ``rwp-twin run`` (the loop in the CLI's own process) and
:func:`start_loop_process` (the loop in a child process, for the dashboard)
use. A running loop announces itself in the runtime directory as
``<name>.json`` next to its socket ``<name>.sock``; :meth:`LoopClient.attach`
finds it by name from any process, any number of times, and a client that
dies (even by ``kill -9``) only closes its connection.
"""

from __future__ import annotations

import contextlib
import json
import os
import selectors
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from rwp_twin.errors import UserError
from rwp_twin.params import Params, params_from_dict
from rwp_twin.runtime.backend import make_backend
from rwp_twin.runtime.channel import CommandClient, CommandServer, LoopUnavailableError
from rwp_twin.runtime.config import LoopConfig
from rwp_twin.runtime.discovery import (
    ensure_name_free,
    read_announcement,
    socket_path,
    sweep_stale_files,
    write_announcement,
)
from rwp_twin.runtime.engine import LoopEngine
from rwp_twin.runtime.faults import FaultInjector
from rwp_twin.runtime.lifetime import (
    PARENT_GRACE,
    ParentWatch,
    bind_to_parent,
    child_environment,
    expected_parent,
)
from rwp_twin.runtime.recorder import check_new_recording, recording_meta, start_recorder
from rwp_twin.runtime.shm import check_name
from rwp_twin.runtime.supervisor import SafetyLimits
from rwp_twin.runtime.telemetry import TelemetryReader, TelemetryWriter
from rwp_twin.runtime.tunables import PreparedTunables, Tunables, prepare

RECORDER_GRACE = 5.0
"""How long a stopping loop waits for its recorder to drain the ring [s]."""


def params_to_plain(params: Params) -> dict[str, Any]:
    """``params`` as parameter-file data (None entries dropped), for JSON."""
    data = params.to_dict()
    return {
        k: ({kk: vv for kk, vv in v.items() if vv is not None} if isinstance(v, dict) else v)
        for k, v in data.items()
    }


@dataclass(frozen=True)
class LoopSpec:
    """Everything that defines a loop, as values that survive a trip through JSON."""

    params: Params
    tunables: Tunables
    config: LoopConfig = field(default_factory=LoopConfig)
    name: str = "default"
    """Name clients attach by (letters, digits, ``_.-``)."""
    backend: str = "sim"
    backend_options: dict[str, Any] = field(default_factory=dict)
    """Options of the backend factory (sim: theta0, rng_seed, current_lag, delay_samples, …)."""
    record: str | None = None
    """Directory to record the run into; None: no recording."""
    inject: tuple[tuple[str, float], ...] = ()
    """Faults to inject, (fault, loop time [s]); see :mod:`rwp_twin.runtime.faults`."""
    on_parent_exit: str = "stop"
    """When the process that started the loop dies: stop, grace or keep
    (:mod:`rwp_twin.runtime.lifetime`)."""
    parent_grace: float = PARENT_GRACE
    """``grace``: time with no client attached, once the parent is gone, before the end [s]."""

    def __post_init__(self) -> None:
        check_name(self.name)
        ParentWatch(0, self.on_parent_exit, self.parent_grace)  # validates both

    def to_json(self) -> str:
        """The spec as JSON text."""
        return json.dumps(
            {
                "params": params_to_plain(self.params),
                "tunables": self.tunables.to_dict(),
                "config": self.config.to_dict(),
                "name": self.name,
                "backend": self.backend,
                "backend_options": self.backend_options,
                "record": self.record,
                "inject": [list(item) for item in self.inject],
                "on_parent_exit": self.on_parent_exit,
                "parent_grace": self.parent_grace,
            }
        )

    @classmethod
    def from_json(cls, text: str) -> LoopSpec:
        """A spec from :meth:`to_json` text."""
        data = json.loads(text)
        return cls(
            params=params_from_dict(data["params"], "<loop spec>"),
            tunables=Tunables.from_dict(data["tunables"]),
            config=LoopConfig.from_dict(data["config"]),
            name=data["name"],
            backend=data["backend"],
            backend_options=data["backend_options"],
            record=data["record"],
            inject=tuple((str(f), float(t)) for f, t in data.get("inject", [])),
            on_parent_exit=data.get("on_parent_exit", "stop"),
            parent_grace=float(data.get("parent_grace", PARENT_GRACE)),
        )


def _announce(spec: LoopSpec, telemetry: TelemetryWriter, socket: Path) -> Path:
    assert telemetry.segment is not None
    return write_announcement(
        spec.name,
        {
            "name": spec.name,
            "pid": os.getpid(),
            "socket": str(socket),
            "segment": telemetry.segment.name,
            "rate": spec.config.rate,
            "backend": spec.backend,
            # What a client reads of the plant: the rig file a CAN loop runs (the drive's
            # watchdog warning, the rig picker), whether a simulated one carries the boards.
            "backend_options": spec.backend_options,
            "params": params_to_plain(spec.params),
            "started": time.time(),
        },
    )


@contextlib.contextmanager
def open_loop(
    spec: LoopSpec, *, realtime: bool = True, status_stream: TextIO | None = None
) -> Iterator[LoopEngine]:
    """A ready loop engine for ``spec``; everything it opened is closed on exit.

    Real time: a shared telemetry ring, the command channel and the
    announcement (so clients can attach), and the recorder process if asked.
    Headless: process-private telemetry, no channel, the plant stepped by
    exactly one period per tick.
    """
    config = spec.config
    if realtime:
        sweep_stale_files()  # what loops killed by SIGKILL left (segments: at create)
        ensure_name_free(spec.name)
    prepared = prepare(spec.tunables, spec.params, config.period)
    if spec.record is not None:
        check_new_recording(spec.record)
    fixed_step = None if realtime else config.period
    backend = make_backend(spec.backend, spec.params, fixed_step=fixed_step, **spec.backend_options)
    if spec.inject:
        backend = FaultInjector(backend, list(spec.inject))
    with contextlib.ExitStack() as stack:
        stack.callback(backend.close)
        telemetry, server = None, None
        if realtime:
            telemetry = TelemetryWriter.create_shared(
                spec.name, rate=config.rate, seconds=config.ring_seconds
            )
            stack.callback(telemetry.close)
            server = CommandServer(socket_path(spec.name))
            stack.callback(server.close)
        else:
            telemetry = TelemetryWriter.private(rate=config.rate, seconds=config.ring_seconds)
        engine = LoopEngine(
            spec.params, backend, prepared, config,
            telemetry=telemetry, server=server, status_stream=status_stream,
        )
        if server is not None:
            # Compiled code first (seconds on a cold numba cache, during which the channel
            # is not served): a client that finds the announcement must get its answers.
            engine.warm_up()
            announcement = _announce(spec, telemetry, server.path)
            stack.callback(announcement.unlink, missing_ok=True)
        if spec.record is not None:
            recorder = _start_recording(spec, engine, telemetry)
            stack.callback(_finish_recording, recorder)
        # Runs first on the way out, whatever happened: zero current, final row, stopped state.
        stack.callback(engine.stop, "loop closed")
        yield engine


def _start_recording(
    spec: LoopSpec, engine: LoopEngine, telemetry: TelemetryWriter
) -> subprocess.Popen:
    if telemetry.segment is None:
        raise ValueError("recording needs the shared telemetry of a real-time loop")
    meta = recording_meta(
        name=spec.name,
        params=params_to_plain(spec.params),
        tunables=spec.tunables.to_dict(),
        config=spec.config.to_dict(),
        limits=asdict(engine.supervisor.limits),
        backend=engine.backend.describe(),
        command=sys.argv,
    )
    assert spec.record is not None
    return start_recorder(Path(spec.record), telemetry.segment.name, meta)


def _finish_recording(recorder: subprocess.Popen) -> None:
    """Let the recorder drain the ring (it stops on the loop's stopped state)."""
    try:
        recorder.wait(RECORDER_GRACE)
    except subprocess.TimeoutExpired:
        recorder.terminate()
        recorder.wait(RECORDER_GRACE)


# --- the loop as a child process ------------------------------------------------


class LoopProcess:
    """A loop running in a child process of its own (own session: a terminal's Ctrl-C
    does not reach it). Stop it with :meth:`stop`, or use it as a context manager; if
    this process dies first, the spec's ``on_parent_exit`` says what the loop does."""

    def __init__(self, popen: subprocess.Popen, announcement: dict[str, Any]) -> None:
        self.popen = popen
        self.announcement = announcement
        self.name: str = announcement["name"]
        self.pid: int = popen.pid

    @property
    def alive(self) -> bool:
        """Whether the loop process is still running."""
        return self.popen.poll() is None

    def client(self, timeout: float = 2.0) -> LoopClient:
        """A new client attached to this loop."""
        return LoopClient.attach(self.name, timeout=timeout)

    def stop(self, timeout: float = 5.0) -> int:
        """Ask the loop to shut down; SIGTERM, then SIGKILL if it does not. Its exit status."""
        if self.alive:
            with contextlib.suppress(LoopUnavailableError), self.client(timeout) as client:
                client.shutdown()
        for action in (None, signal.SIGTERM, signal.SIGKILL):
            if action is not None and self.alive:
                self.popen.send_signal(action)
            try:
                return self.popen.wait(timeout)
            except subprocess.TimeoutExpired:
                continue
        return self.popen.wait()

    def __enter__(self) -> LoopProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def start_loop_process(spec: LoopSpec, timeout: float = 60.0) -> LoopProcess:
    """Start ``spec`` in a new process; returns once it listens and its telemetry exists.

    Raises the loop's own one-line error (a UserError) if it cannot start.
    """
    popen = subprocess.Popen(
        [sys.executable, "-m", "rwp_twin.runtime.process"],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        start_new_session=True,
        # The kernel's death signal only for "stop": the other policies outlive us.
        env=child_environment(use_death_signal=spec.on_parent_exit == "stop"),
    )
    assert popen.stdin is not None and popen.stdout is not None
    popen.stdin.write(spec.to_json())
    popen.stdin.close()
    with selectors.DefaultSelector() as selector:  # not select(): fds may be above 1 024
        selector.register(popen.stdout, selectors.EVENT_READ)
        ready = selector.select(timeout)
    line = popen.stdout.readline() if ready else ""
    popen.stdout.close()
    reply = json.loads(line) if line else {"error": "the loop process exited before it was ready"}
    if "error" in reply:
        with contextlib.suppress(subprocess.TimeoutExpired):
            popen.wait(timeout)
        raise LoopUnavailableError(f"loop {spec.name!r}: {reply['error']}")
    return LoopProcess(popen, reply)


def _child_main() -> int:
    """Entry of the loop process: spec on stdin, one ready line on stdout, then run."""
    if not bind_to_parent():
        print(json.dumps({"error": "the process that started the loop has exited"}), flush=True)
        return 2
    unwind = True

    def on_terminate(signum: int, frame: Any) -> None:
        # Outside the run's own handler (which stops at the next tick): unwind open_loop so
        # that zero current is sent and the announcement, socket and segment go. Once the
        # run is over, the loop is closing anyway: do not interrupt that.
        if unwind:
            raise SystemExit(128 + signum)

    signal.signal(signal.SIGTERM, on_terminate)
    spec = LoopSpec.from_json(sys.stdin.read())
    try:
        with open_loop(spec, realtime=True) as engine:
            parent = expected_parent()
            if parent is not None:
                engine.idle.parent_watch = ParentWatch(
                    parent, spec.on_parent_exit, spec.parent_grace
                )
            announcement = read_announcement(spec.name)
            print(json.dumps(announcement), flush=True)
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())  # nobody reads our stdout any more
            try:
                summary = engine.run_realtime()
            finally:
                unwind = False
    except (UserError, ValueError, OSError) as exc:
        with contextlib.suppress(OSError, ValueError):
            print(json.dumps({"error": str(exc)}), flush=True)
        return 2
    if summary["faulted"]:
        print(f"rwp-twin loop {spec.name}: {summary['stop_reason']}", file=sys.stderr)
        return 1
    return 0


# --- clients ------------------------------------------------------------------


class LoopClient:
    """A connection to a running loop: commands over the channel, telemetry from the ring."""

    def __init__(self, announcement: dict[str, Any], timeout: float = 2.0) -> None:
        self.announcement = announcement
        self.name: str = announcement["name"]
        self.rate: float = float(announcement["rate"])
        self.params = params_from_dict(announcement["params"], f"<loop {self.name}>")
        """The loop's base parameters (tunables may override the flywheel)."""
        self._commands = CommandClient(Path(announcement["socket"]), timeout)
        try:
            self.telemetry = TelemetryReader.attach(announcement["segment"])
        except FileNotFoundError:
            self._commands.close()
            raise LoopUnavailableError(f"loop {self.name!r}: its telemetry is gone") from None

    @classmethod
    def attach(cls, name: str = "default", timeout: float = 2.0) -> LoopClient:
        """Attach to the running loop called ``name``."""
        return cls(read_announcement(name), timeout)

    def request(self, command: str, **args: Any) -> Any:
        """Send one command; its result, or CommandRejectedError with the loop's reason."""
        return self._commands.request(command, **args)

    def status(self) -> dict[str, Any]:
        """Mode, time, estimate, tunables, recent safety events."""
        return self.request("status")

    def arm(self) -> None:
        """Let current flow (refused with a reason when unsafe)."""
        self.request("arm")

    def disarm(self) -> None:
        """Zero current."""
        self.request("disarm")

    def estop(self) -> None:
        """Zero current and latch until :meth:`reset`."""
        self.request("estop")

    def reset(self, theta0: float = 0.0) -> None:
        """Disarm, release an e-stop, restart the estimators (and a simulated plant at θ0 [rad])."""
        self.request("reset", theta0=theta0)

    def reset_estimator(self) -> None:
        """Restart the estimator from the next reading (plant and supervisor untouched)."""
        self.request("reset_estimator")

    def kick(self, impulse: float) -> None:
        """Angular impulse [N·m·s] on a simulated pendulum."""
        self.request("kick", impulse=impulse)

    def controller_mode(self, mode: str) -> str:
        """Switch the controller to ``mode`` (idle, swing-up, catch, balance); the mode now."""
        reply: str = self.request("controller_mode", mode=mode)["controller_mode"]
        return reply

    def shutdown(self) -> None:
        """Ask the loop to stop (zero current, then exit)."""
        self.request("shutdown")

    def limits(self) -> SafetyLimits:
        """The supervisor's limits, fixed for the loop's life (the rig's may tighten them)."""
        return SafetyLimits(**self.status()["limits"])

    def tunables(self) -> Tunables:
        """The snapshot in force."""
        return Tunables.from_dict(self.status()["tunables"])

    def set_tunables(self, **changes: Any) -> PreparedTunables:
        """Change some tunables: validated and prepared here, applied by the loop at its next
        tick. Raises TunablesError (invalid) or CommandRejectedError (refused by the loop)."""
        new = self.tunables().replace(**changes)
        prepared = prepare(new, self.params, 1.0 / self.rate)
        self.request("set_tunables", **prepared.to_wire())
        return prepared

    def snapshot(self, seconds: float) -> dict[str, np.ndarray]:
        """The last ``seconds`` of telemetry, column name → array (see TELEMETRY_COLUMNS)."""
        return self.telemetry.snapshot(seconds)

    def close(self) -> None:
        """Disconnect (the loop carries on)."""
        self._commands.close()
        self.telemetry.close()

    def __enter__(self) -> LoopClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


if __name__ == "__main__":
    sys.exit(_child_main())
