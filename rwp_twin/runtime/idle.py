"""The loop's work between ticks, in the slack before the next deadline.

:class:`IdleWork` is the scheduler's ``idle``: it collects garbage when a pass
is due, prints the live status line, applies ``on_clients_gone`` and the
parent watch, and answers commands, each only while enough slack remains. How
it waits (whole milliseconds on ``poll(2)``, then the scheduler's fine sleep)
is in docs/runtime.md, "Waiting between ticks".
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TextIO

from rwp_twin.runtime.channel import POLL_RESOLUTION, CommandServer, Handler
from rwp_twin.runtime.config import LoopConfig
from rwp_twin.runtime.lifetime import ParentWatch
from rwp_twin.runtime.scheduler import Clock, IdleCollector
from rwp_twin.runtime.supervisor import EventSink

IDLE_WORK_BUDGET = 300e-6
"""Slack that must remain before any idle work is done (a command, gc, status) [s]."""


class IdleWork:
    """Between ticks: one piece of idle work, or a wait for commands.

    It acts on the loop only through the callables it is given (``emit``,
    ``request_stop``, ``disarm``), and is itself what the parent watch sees of
    the loop (:class:`~rwp_twin.runtime.lifetime.WatchedLoop`).
    """

    def __init__(
        self,
        clock: Clock,
        config: LoopConfig,
        server: CommandServer | None,
        handle: Handler,
        *,
        emit: EventSink,
        request_stop: Callable[[str], None],
        disarm: Callable[[str], None],
        simulated: bool,
        status_line: Callable[[], str],
        status_stream: TextIO | None = None,
    ) -> None:
        """``clock``: the scheduler's; ``status_line()`` is written to ``status_stream``
        (None: no status line) every ``config.status_interval`` seconds."""
        self.clock = clock
        self.config = config
        self.server = server
        self.handle = handle
        self.emit = emit
        self.request_stop = request_stop
        self.disarm = disarm
        self.simulated = simulated
        """Whether the plant is simulated (the parent watch disarms only a rig)."""
        self.parent_watch: ParentWatch | None = None
        """What to do when the process that started the loop dies (set by the launcher)."""
        self._status_line = status_line
        self._status_stream = status_stream
        self._next_status = 0.0
        self._collector: IdleCollector | None = None
        self._alone_since: float | None = None
        """Loop clock when the last client left, once one ever attached [s]."""
        self._clients_acted = False

    @property
    def clients(self) -> int:
        """Clients connected now."""
        return 0 if self.server is None else self.server.clients

    def start(self, origin: float) -> None:
        """A real-time run starts at ``origin`` [s]: garbage and status are due from then."""
        self._collector = IdleCollector(origin)
        self._next_status = origin
        self._alone_since = None

    def __call__(self, budget: float) -> bool:
        """Idle work within ``budget`` [s]; True to be called again, False to let the
        scheduler sleep the rest.

        Work is done only while more than :data:`IDLE_WORK_BUDGET` remains. The wait
        for commands is what is left beyond that, in whole milliseconds (``poll(2)``'s
        step, rounded down): with less than a millisecond to spare the channel is only
        looked at and the scheduler's fine sleep takes the rest, so no wait ends after
        the spin point, and the loop does not spin on an empty channel.
        """
        if budget <= IDLE_WORK_BUDGET:
            return False
        now = self.clock()
        if self._collector is not None and self._collector.maybe_collect(now, budget):
            return True
        if self._status_stream is not None and now >= self._next_status:
            self._print_status()
            self._next_status = now + (self.config.status_interval or 1.0)
            return True
        self._check_clients(now)
        if self.parent_watch is not None:
            self.parent_watch.check(now, self)
        if self.server is None:
            return False
        allowed = budget - IDLE_WORK_BUDGET
        handled = self.server.serve(self.handle, allowed)
        # After a wait of whole milliseconds, look again; after a mere look, sleep.
        return handled > 0 or allowed >= POLL_RESOLUTION

    def _check_clients(self, now: float) -> None:
        """Apply ``on_clients_gone`` once every client that ever attached has gone."""
        server = self.server
        if server is None or server.clients > 0 or server.connections == 0:
            self._alone_since, self._clients_acted = None, False
            return
        if self._alone_since is None:
            self._alone_since = now
        config = self.config
        if self._clients_acted or now - self._alone_since < config.client_timeout:
            return
        self._clients_acted = True
        reason = f"no client connected for {config.client_timeout:g} s"
        if config.on_clients_gone == "disarm":
            self.disarm(reason)
        elif config.on_clients_gone == "shutdown":
            self.request_stop(reason)

    def _print_status(self) -> None:
        stream = self._status_stream
        assert stream is not None
        try:
            stream.write(self._status_line())
            stream.flush()
        except OSError:  # a closed terminal or pipe: the loop carries on without status
            self._status_stream = None
