"""The dashboard's E-STOP path, apart from every other input.

Every other input goes through the Panels' shared Guard lock, the Session's
lock and the link's one command connection, any of which a slow
``set_tunables`` (up to the channel's timeout) can hold. E-STOP takes none of
them: :class:`EstopLine` is a command connection of its own to the loop, opened
when the link attaches and re-opened once when a send fails, and
:class:`EstopButton` answers the click on viser's event loop (not its worker
pool, which other callbacks can fill) by sending from a fresh thread. A send
that fails is said loudly: under the Plant folder, to every browser, and in
serve's log.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import viser

from rwp_twin.dashboard.inputs import StatusLine
from rwp_twin.errors import UserError
from rwp_twin.runtime.channel import CommandClient, LoopUnavailableError

_log = logging.getLogger(__name__)

ESTOP_TIMEOUT = 1.0
"""How long one E-STOP send waits for the loop's reply [s]; the loop answers between ticks."""

Notify = Callable[[str, str], None]
"""``notify(title, body)``: a red notification to every browser."""


class EstopLine:
    """A command connection that carries nothing but ``estop`` (thread-safe).

    Its lock is held only by E-STOP sends, so no other request can be in flight
    ahead of one on this connection.
    """

    def __init__(self, path: Path, timeout: float = ESTOP_TIMEOUT) -> None:
        self.path = Path(path)
        self.timeout = timeout
        self._lock = threading.Lock()
        self._client: CommandClient | None = None
        self.reconnects = 0
        """Times the connection was re-opened after a failure."""
        self._client = self._open()

    def _open(self) -> CommandClient:
        return CommandClient(self.path, self.timeout)

    def send(self) -> str:
        """Latch the loop's E-STOP; its acknowledgement, or UserError saying it was not sent."""
        with self._lock:
            try:
                return self._send_once()
            except LoopUnavailableError as first:
                # A loop restarted, or this connection was dropped: one fresh connection.
                self._reset()
                try:
                    self._client = self._open()
                    self.reconnects += 1
                    return self._send_once()
                except LoopUnavailableError as second:
                    self._reset()
                    raise UserError(f"E-STOP NOT SENT: {second} (before re-connecting: "
                                    f"{first})") from None

    def _send_once(self) -> str:
        if self._client is None:
            raise LoopUnavailableError(f"{self.path}: no E-STOP connection")
        result: Any = self._client.request("estop")
        mode = result.get("mode") if isinstance(result, dict) else None
        return f"e-stop: acknowledged, supervisor {mode}" if mode else "e-stop: acknowledged"

    def _reset(self) -> None:
        if self._client is not None:
            self._client.close()
            self._client = None

    def close(self) -> None:
        """Disconnect."""
        with self._lock:
            self._reset()


class EstopButton:
    """Binds an E-STOP button to ``send`` with no shared lock and no worker-pool slot."""

    def __init__(self, handle: viser.GuiButtonHandle, send: Callable[[], str],
                 status: StatusLine, notify: Notify | None = None) -> None:
        self._send = send
        self._status = status
        self._notify = notify

        # An async callback runs on viser's event loop at once; it only starts the thread
        # that sends, so the event loop never waits for the loop's reply.
        @handle.on_click
        async def _(event: viser.GuiEvent) -> None:
            self.click(event.client)

    def click(self, client: viser.ClientHandle | None = None) -> threading.Thread:
        """Send an E-STOP from a new thread (returned, for a caller that waits on it)."""
        thread = threading.Thread(target=self._run, args=(client,), name="rwp-estop",
                                  daemon=True)
        thread.start()
        return thread

    def _run(self, client: viser.ClientHandle | None) -> None:
        try:
            self._status.accepted(self._send())
            return
        except UserError as exc:
            reason = str(exc)
        except Exception as exc:  # a bug here must still be said, not lost in a thread
            reason = f"E-STOP NOT SENT (internal error: {type(exc).__name__}: {exc})"
        if not reason.startswith("E-STOP"):
            reason = f"E-STOP NOT SENT: {reason}"
        _log.error("%s", reason)
        self._status.reject(reason)
        body = f"{reason}. Stop the rig by other means (its power switch)."
        if self._notify is not None:
            self._notify("E-STOP FAILED", body)
        elif client is not None:
            client.add_notification(title="E-STOP FAILED", body=body, color="red",
                                    auto_close_seconds=None)
