"""Heavy dashboard work in a process of its own, so that nothing heavy runs beside E-STOP.

The compiled simulator an Identify fit calls holds the interpreter lock for as
long as each call lasts (seconds on a log with a gap in time): run in the
serve process, it made viser's handlers, E-STOP among them, wait 24 s (probe
part 2, D1), and SIGTERM wait 28–73 s (D2). A :class:`Worker` runs one job at
a time in a child process instead: the serve process only waits on a pipe, so
its threads (viser's event loop, the E-STOP line) keep the interpreter.

A job is cancelled by killing its process (a compiled call cannot be
interrupted otherwise): :meth:`Worker.cancel` (a newer request, the Cancel
button, the last page closing) or the job's time budget. The next job starts a
fresh process. Each process lives under a budget:

- address space (``RLIMIT_AS``): a job that needs more fails with MemoryError,
  reported as one line;
- CPU time (``RLIMIT_CPU``, reset before each job to the job's time budget plus
  a margin): a backstop the kernel enforces even if the dashboard is gone;
- nice 10, so that the loop and the serve process come first on a busy machine;
- it dies with the dashboard: the processes are forked from multiprocessing's
  fork server (started fresh, with no threads, so forking it is safe where
  forking the threaded serve process is not), which exits when the serve
  process does; a worker asks the kernel (``PR_SET_PDEATHSIG``) to be killed
  when that happens. Ctrl-C in the terminal is the dashboard's to handle: the
  workers ignore SIGINT.
"""

from __future__ import annotations

import contextlib
import ctypes
import math
import multiprocessing
import multiprocessing.connection
import os
import resource
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeVar

from rwp_twin.errors import UserError

T = TypeVar("T")

GIB = 1 << 30
PROCESS_NAME = b"rwp-worker"
"""What ``ps`` and ``top`` call a worker process (at most 15 bytes: the kernel's comm)."""
PRELOAD = ("rwp_twin.dashboard.identify_panel", "rwp_twin.dashboard.replay_estimator",
           "rwp_twin.dashboard.region_map", "rwp_twin.identify.fit", "rwp_twin.identify.offline",
           "rwp_twin.identify.validate", "rwp_twin.region.map",
           "rwp_twin.identify.uncertainty")
"""Modules the fork server imports once, so that a restarted worker starts in milliseconds
(imported only: calling a parallel compiled function there would start threads)."""
IDLE_EXIT_S = 2.0
"""How long :meth:`Worker.close` waits for an idle worker to end by itself [s] before it is
killed (it ends in milliseconds; seconds on a loaded machine)."""
CPU_MARGIN = 30.0
"""CPU seconds a job may use beyond its time budget before the kernel kills its process."""
POLL = 0.1
"""How often a waiting call looks at ``keep_going`` [s]."""
_PR_SET_PDEATHSIG, _PR_SET_NAME = 1, 15


@dataclass(frozen=True)
class Budget:
    """What one job may use."""

    seconds: float
    """Wall-clock time before the job is killed [s]."""
    memory: int
    """Address space of the worker process [bytes] (``RLIMIT_AS``)."""


class CancelledError(Exception):
    """The job was cancelled before it ended (a newer request, Cancel, or the page closed)."""


def _context() -> Any:
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload(list(PRELOAD))
    return context


def ensure_fork_server() -> None:
    """Start the fork server if it is not running; from the main thread, immune to Ctrl-C.

    The server ignores SIGINT only once its preload imports are done (seconds on
    a busy machine), and a Ctrl-C in the terminal reaches the whole process
    group: one pressed meanwhile killed the server (or printed a
    ``KeyboardInterrupt`` traceback from it). A blocked signal mask is not
    inherited by it (multiprocessing spawns it through ``_posixsubprocess``,
    which resets the mask), an ignored signal is: so SIGINT is ignored here for
    the few milliseconds of the spawn. Only the main thread may change a
    handler; :func:`rwp_twin.dashboard.app.serve` calls this first thing.
    """
    from multiprocessing import forkserver

    _context()
    if threading.current_thread() is not threading.main_thread():
        forkserver.ensure_running()
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        forkserver.ensure_running()
    finally:
        signal.signal(signal.SIGINT, previous)


def _become_worker(memory: int) -> None:
    """Process-wide settings of a fresh worker (runs first in the child)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    with contextlib.suppress(OSError):
        os.nice(10)
    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
        libc.prctl(_PR_SET_NAME, ctypes.c_char_p(PROCESS_NAME))
    if os.getppid() == 1:  # the fork server died before the death signal was set
        os._exit(1)
    _, hard = resource.getrlimit(resource.RLIMIT_AS)
    soft = memory if hard == resource.RLIM_INFINITY else min(memory, hard)
    resource.setrlimit(resource.RLIMIT_AS, (soft, hard))


def _limit_cpu(seconds: float) -> None:
    """Let the job use ``seconds`` of CPU from now on, plus :data:`CPU_MARGIN`."""
    usage = resource.getrusage(resource.RUSAGE_SELF)
    used = usage.ru_utime + usage.ru_stime
    _, hard = resource.getrlimit(resource.RLIMIT_CPU)
    soft = math.ceil(used + seconds + CPU_MARGIN)
    if hard != resource.RLIM_INFINITY:
        soft = min(soft, hard)
    resource.setrlimit(resource.RLIMIT_CPU, (soft, hard))


def _worker_main(connection: Any, memory: int) -> None:
    """The child: run each job received, send back its outcome; end when the pipe closes."""
    _become_worker(memory)
    while True:
        try:
            function, args, seconds = connection.recv()
        except (EOFError, OSError):
            return
        _limit_cpu(seconds)
        try:
            outcome: tuple[str, Any] = ("ok", function(*args))
        except UserError as exc:
            outcome = ("user", str(exc))
        except MemoryError:
            outcome = ("memory", "")
        except Exception as exc:  # a bug must come back as a line, not vanish
            outcome = ("error", f"{type(exc).__name__}: {exc}")
        try:
            connection.send(outcome)
        except MemoryError:
            connection.send(("memory", ""))
        except Exception as exc:  # e.g. a result that cannot be pickled
            connection.send(("error", f"sending the result: {type(exc).__name__}: {exc}"))


class Worker:
    """One job at a time in a child process (see the module docstring); thread-safe.

    ``name`` starts every message it reports (``identify: …``).
    """

    def __init__(self, name: str, budget: Budget) -> None:
        self.name = name
        self.budget = budget
        self._run_lock = threading.Lock()
        """Held by the one call running a job."""
        self._lock = threading.Lock()
        """Guards the process and the epoch (never held while waiting)."""
        self._process: Any = None
        self._connection: Any = None
        self._epoch = 0
        """Bumped by cancel(): a job submitted under an older epoch is cancelled."""
        self._closed = False
        self._warm = False
        """Whether the process up now has finished a job (its compiled code is loaded)."""
        self.jobs_started = 0
        """Jobs sent to a process so far."""

    @property
    def pid(self) -> int | None:
        """The worker process's id while one is up."""
        with self._lock:
            process = self._process
            return process.pid if process is not None and process.is_alive() else None

    @property
    def busy(self) -> bool:
        """Whether a job is running or waiting to run."""
        return self._run_lock.locked()

    def run(self, function: Callable[..., T], *args: Any,
            keep_going: Callable[[], bool] | None = None) -> T:
        """``function(*args)`` in the worker process; blocks the calling thread until it ends.

        Never call it from viser's callback threads. Raises :class:`CancelledError` when
        :meth:`cancel` was called after this call began, or when ``keep_going`` (asked every
        :data:`POLL` s, once the process finished a first job: see :meth:`supersede`)
        returns False; UserError with one line when the job raised one,
        ran out of its time or memory budget, failed, or its process died.
        ``function`` and ``args`` must pickle (a module-level function).
        """
        with self._lock:
            epoch = self._epoch
        with self._run_lock:
            connection, process = self._start(epoch)
            self.jobs_started += 1
            connection.send((function, args, self.budget.seconds))
            deadline = time.monotonic() + self.budget.seconds
            while True:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    self._kill(process)
                    raise UserError(f"{self.name}: stopped after {self.budget.seconds:g} s "
                                    "(the dashboard's time budget for it)")
                ready = multiprocessing.connection.wait([connection, process.sentinel],
                                                        min(remaining, POLL))
                if self._cancelled(epoch):
                    raise CancelledError(f"{self.name}: cancelled")
                if keep_going is not None and self._warm and not keep_going():
                    self.cancel()
                    raise CancelledError(f"{self.name}: cancelled")
                if connection in ready:
                    try:
                        kind, value = connection.recv()
                    except (EOFError, OSError):
                        ready = [process.sentinel]
                    else:
                        self._warm = True
                        return self._outcome(kind, value)
                if process.sentinel in ready:
                    process.join(1.0)
                    code = process.exitcode
                    self._kill(process)
                    if self._cancelled(epoch):
                        raise CancelledError(f"{self.name}: cancelled")
                    raise UserError(f"{self.name}: the worker process died "
                                    f"({_exit_reason(code)})")

    def _outcome(self, kind: str, value: Any) -> Any:
        if kind == "ok":
            return value
        if kind == "user":
            raise UserError(str(value))
        if kind == "memory":
            raise UserError(f"{self.name}: needs more than the {self.budget.memory / GIB:g} GiB "
                            "of memory the dashboard allows it")
        raise UserError(f"{self.name}: failed ({value})")

    def _cancelled(self, epoch: int) -> bool:
        with self._lock:
            return self._epoch != epoch or self._closed

    def _start(self, epoch: int) -> tuple[Any, Any]:
        """The process (started if there is none); CancelledError if cancelled meanwhile."""
        with self._lock:
            if self._epoch != epoch or self._closed:
                raise CancelledError(f"{self.name}: cancelled")
            if self._process is not None and self._process.is_alive():
                return self._connection, self._process
            context = _context()
            ensure_fork_server()
            ours, theirs = context.Pipe()
            process = context.Process(target=_worker_main, args=(theirs, self.budget.memory),
                                      name=f"rwp-twin {self.name}", daemon=True)
            process.start()
            theirs.close()
            self._process, self._connection = process, ours
            self._warm = False
            return ours, process

    def _kill(self, process: Any) -> None:
        """Kill ``process`` if it is still this worker's, and forget it."""
        with self._lock:
            if process is not self._process:
                return
            self._process, connection = None, self._connection
            self._connection = None
        with contextlib.suppress(Exception):
            process.kill()
        process.join(2.0)
        with contextlib.suppress(Exception):
            connection.close()

    def cancel(self) -> bool:
        """Cancel the running job and any submitted before this call (True if one ran)."""
        with self._lock:
            self._epoch += 1
            process = self._process
        running = self.busy
        if running and process is not None:
            self._kill(process)
        return running

    def supersede(self) -> bool:
        """A newer request makes the running job unwanted: :meth:`cancel` it, unless it is
        the first job of its process (True if cancelled).

        A first job may be compiling what the process's later jobs load from numba's
        cache (a minute on a loaded machine); killing it would make every restart compile
        again. It runs on to its end or its time budget and its outcome is dropped by the
        caller; the newer request waits behind it.
        """
        if not self._warm:
            return False
        return self.cancel()

    def close(self) -> None:
        """Cancel whatever runs and end the process; later calls to :meth:`run` are cancelled.

        An idle process is asked to end (its pipe closed) and waited for, up to
        :data:`IDLE_EXIT_S`, before it is killed: ending by itself, it runs its exit
        handlers, and numba's threading layer's lock (a multiprocessing semaphore a
        parallel function creates) is released. A killed one leaves that semaphore to
        multiprocessing's resource tracker, which said "There appear to be 1 leaked
        semaphore objects" at every ``serve`` exit after the region map had run."""
        with self._lock:
            self._closed = True
            self._epoch += 1
            process, connection = self._process, self._connection
        if process is None:
            return
        if not self.busy:
            with contextlib.suppress(Exception):
                connection.close()  # the worker's recv() ends: it returns and exits
            process.join(IDLE_EXIT_S)
        self._kill(process)


def _exit_reason(code: int | None) -> str:
    if code is None:
        return "no exit status"
    if code < 0:
        name = signal.Signals(-code).name if -code in signal.valid_signals() else str(-code)
        if -code == signal.SIGXCPU:
            return f"{name}: it used up its CPU-time budget"
        if -code == signal.SIGKILL:
            return f"{name}: killed, perhaps by the kernel for lack of memory"
        return name
    return f"exit status {code}"
