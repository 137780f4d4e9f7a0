"""What a loop process does when the process that started it dies (docs/runtime.md, "Lifetime").

Three policies, chosen by whoever starts the loop (:class:`LoopSpec.on_parent_exit`):

- ``stop`` (benches, tests, scripts; the default): the loop ends as soon as its
  parent is gone. On Linux the kernel tells it at once (``PR_SET_PDEATHSIG``
  → SIGTERM → a clean stop with zero current); everywhere, the loop's idle work
  also compares ``getppid()`` with the parent's pid every
  :data:`PARENT_CHECK_INTERVAL`.
- ``grace`` (a loop a dashboard started): the loop carries on under its
  ``on_clients_gone`` policy (a simulated plant keeps balancing, a rig is
  disarmed once no client is attached), so a restarted dashboard re-attaches
  and a balancing rig is never dropped by a crash of its viewer. Once the
  parent is gone *and* no client has been attached for ``grace`` seconds, the
  loop ends; a rig is disarmed first.
- ``keep`` (``rwp-twin serve --keep-loop``): the loop outlives its parent until
  it is told to stop.

This module imports nothing heavy: the bench's worker processes use
:func:`die_with_parent` too.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
from dataclasses import dataclass
from typing import Protocol

PARENT_EXIT_POLICIES = ("stop", "grace", "keep")
"""See the module docstring."""
PARENT_GRACE = 30.0
"""Default grace of a dashboard-started loop after its dashboard died, with no client [s]."""
PARENT_CHECK_INTERVAL = 0.2
"""How often the loop's idle work looks at its parent pid [s]."""
PARENT_ENV = "RWP_TWIN_PARENT_PID"
"""Environment variable that tells a child which pid it belongs to."""
DEATH_SIGNAL_ENV = "RWP_TWIN_DEATH_SIGNAL"
"""Set (to "1") when the child should ask the kernel for a signal on its parent's death."""
_PR_SET_PDEATHSIG = 1


def die_with_parent(signum: int = signal.SIGTERM) -> bool:
    """Ask the kernel to send ``signum`` when the parent dies (Linux); whether it took.

    The kernel means the parent *thread*: a child started from a thread that
    later ends would be signalled early, so :func:`child_environment` asks for
    it only when started from the main thread.
    """
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(_PR_SET_PDEATHSIG, signum, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def child_environment(use_death_signal: bool = True) -> dict[str, str]:
    """The environment of a child that should know its parent (this process)."""
    env = dict(os.environ)
    env[PARENT_ENV] = str(os.getpid())
    main = threading.current_thread() is threading.main_thread()
    if use_death_signal and main:
        env[DEATH_SIGNAL_ENV] = "1"
    else:
        env.pop(DEATH_SIGNAL_ENV, None)
    return env


def expected_parent() -> int | None:
    """The parent pid this process was started for (None: not started that way)."""
    text = os.environ.get(PARENT_ENV, "")
    return int(text) if text.isdigit() else None


def bind_to_parent() -> bool:
    """In a child: take the death signal if asked, and say whether the parent is still there.

    Called first thing; False means the parent died before the signal was set
    up (the kernel would never send it), so the child should not start.
    """
    parent = expected_parent()
    if os.environ.get(DEATH_SIGNAL_ENV) == "1":
        die_with_parent()
    return parent is None or os.getppid() == parent


class WatchedLoop(Protocol):
    """What the parent watch needs of the loop (its idle work is one)."""

    @property
    def clients(self) -> int:
        """Clients connected now."""
    @property
    def simulated(self) -> bool:
        """Whether the plant is simulated (a rig is disarmed before the loop ends)."""
    def emit(self, kind: str, what: str, reason: str) -> None: ...
    def disarm(self, reason: str) -> None: ...
    def request_stop(self, reason: str) -> None: ...


@dataclass
class ParentWatch:
    """Applies the ``on_parent_exit`` policy from the loop's idle work (cheap: one
    ``getppid()`` every :data:`PARENT_CHECK_INTERVAL`)."""

    parent_pid: int
    policy: str = "stop"
    grace: float = PARENT_GRACE
    """``grace`` policy: time with no client, once the parent is gone, before the end [s]."""
    gone_since: float | None = None
    """Loop clock when the parent was first seen gone [s]."""
    alone_since: float | None = None
    _next_check: float = 0.0

    def __post_init__(self) -> None:
        if self.policy not in PARENT_EXIT_POLICIES:
            raise ValueError(f"on_parent_exit must be one of {', '.join(PARENT_EXIT_POLICIES)}, "
                             f"got {self.policy!r}")
        if not self.grace >= 0.0:
            raise ValueError(f"parent grace must be ≥ 0 s, got {self.grace!r}")

    def parent_alive(self) -> bool:
        """Whether the parent is still this process's parent (an orphan is re-parented)."""
        return os.getppid() == self.parent_pid

    def check(self, now: float, loop: WatchedLoop) -> None:
        """Look at the parent (at most every PARENT_CHECK_INTERVAL) and act on the policy."""
        if self.gone_since is None:
            if now < self._next_check:
                return
            self._next_check = now + PARENT_CHECK_INTERVAL
            if self.parent_alive():
                return
            self.gone_since = now
            loop.emit("status", "parent gone",
                        f"process {self.parent_pid} that started this loop exited; "
                        f"policy {self.policy}")
        reason = f"the process that started this loop ({self.parent_pid}) exited"
        if self.policy == "stop":
            loop.request_stop(reason)
        elif self.policy == "grace":
            self._after_grace(now, loop, reason)

    def _after_grace(self, now: float, loop: WatchedLoop, reason: str) -> None:
        if loop.clients > 0:
            self.alone_since = None
            return
        if self.alone_since is None:
            self.alone_since = now
        if now - self.alone_since < self.grace:
            return
        why = f"{reason} and no client attached for {self.grace:g} s"
        if not loop.simulated:
            loop.disarm(why)
        loop.request_stop(why)
