"""Validated GUI inputs: a rejected value is reverted and the reason shown.

viser accepts whatever a browser sends (an unclamped number, a dropdown value
outside its options). Each input is bound through a :class:`Guard` to an
``accept`` function that checks and applies the value and returns what to
report, or raises :class:`~rwp_twin.errors.UserError`. On a rejection the input
goes back to its last accepted value (so every browser shows what is in force),
the folder's status line says why, and the browser that sent it gets a toast.
A report that is a :class:`Warned` was applied, but with a consequence the user
must hear of before it happens (a bias that may topple the pendulum): the
status line and a yellow toast say so.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Any

import viser

from rwp_twin.errors import UserError, Warned

_log = logging.getLogger(__name__)

Accept = Callable[[Any], str]
"""Check and apply one value; return a short report or raise UserError."""


class StatusLine:
    """A one-line markdown under a folder's inputs: the last accepted or rejected change."""

    def __init__(self, gui: viser.GuiApi, order: float | None = None) -> None:
        self._markdown = gui.add_markdown("", order=order)
        self._text = ""
        self._rejected = False
        self._warning = ""

    @property
    def text(self) -> str:
        """The plain message shown ('' at start)."""
        return self._text

    @property
    def rejected(self) -> bool:
        """Whether the last message was a rejection."""
        return self._rejected

    @property
    def warning(self) -> str:
        """The warning the last accepted change came with ('' if none)."""
        return self._warning

    def accepted(self, message: str) -> None:
        """Show an accepted change (with its warning if ``message`` is :class:`Warned`)."""
        warning = message.warning if isinstance(message, Warned) else ""
        self._text, self._rejected, self._warning = str(message), False, warning
        self._markdown.content = (f"**⚠ applied, but:** {warning}  \n{message}" if warning
                                  else f"✓ {message}")

    def clear(self) -> None:
        """Forget the last message (it no longer describes what is in force)."""
        if self._text or self._markdown.content:
            self._text, self._rejected, self._warning = "", False, ""
            self._markdown.content = ""

    def reject(self, message: str) -> None:
        """Show a rejected change and its reason."""
        self._text, self._rejected, self._warning = message, True, ""
        self._markdown.content = f"**✗ rejected:** {message}"


class Guard:
    """Binds inputs of one folder to accept functions, one change at a time.

    Browser edits arrive on viser's thread pool, so a lock keeps two browsers
    (or a browser and a revert) from interleaving; it is re-entrant because a
    revert assigned from inside a callback runs the callback again at once.
    Guards of one dashboard share one lock: a change in one folder may redraw
    inputs of another.
    """

    def __init__(self, status: StatusLine, lock: threading.RLock | None = None) -> None:
        self.status = status
        self._lock = lock or threading.RLock()
        self._accepted: dict[str, Any] = {}

    def bind(self, handle: Any, accept: Accept) -> None:
        """Route ``handle``'s updates through ``accept``; its current value counts as accepted."""
        self._accepted[id(handle)] = handle.value

        @handle.on_update
        def _(event: viser.GuiEvent) -> None:
            self._changed(handle, accept, event.client)

    def bind_button(self, handle: viser.GuiButtonHandle, action: Callable[[], str]) -> None:
        """Run ``action`` on a click; a UserError from it is shown as a rejection."""

        @handle.on_click
        def _(event: viser.GuiEvent) -> None:
            with self._lock:
                try:
                    self._report(event.client, action())
                except UserError as exc:
                    self._tell(event.client, str(exc))
                except Exception as exc:  # a bug in an action must not kill viser's callback
                    _log.warning("button %r: %s: %s", getattr(handle, "label", "?"),
                                 type(exc).__name__, exc)
                    self._tell(event.client, f"failed (internal error: {type(exc).__name__}: "
                                             f"{exc})")

    def accepted_value(self, handle: Any) -> Any:
        """The value last accepted for ``handle``."""
        return self._accepted[id(handle)]

    def set(self, handle: Any, value: Any) -> None:
        """Show ``value`` as accepted without running ``accept`` (state read back from the loop)."""
        with self._lock:
            self._accepted[id(handle)] = value
            handle.value = value

    def _changed(self, handle: Any, accept: Accept, client: viser.ClientHandle | None) -> None:
        with self._lock:
            value = handle.value
            if value == self._accepted[id(handle)]:
                return
            try:
                report = accept(value)
            except UserError as exc:
                handle.value = self._accepted[id(handle)]
                self._tell(client, str(exc))
                return
            except Exception as exc:  # a bug must not leave a browser showing an unapplied value
                handle.value = self._accepted[id(handle)]
                _log.warning("input %r: %s: %s", getattr(handle, "label", "?"),
                             type(exc).__name__, exc)
                self._tell(client, f"not applied (internal error: {type(exc).__name__}: {exc})")
                return
            self._accepted[id(handle)] = value
            self._report(client, report)

    def _report(self, client: viser.ClientHandle | None, report: str) -> None:
        self.status.accepted(report)
        if isinstance(report, Warned) and client is not None:
            client.add_notification(title="Applied, with a warning", body=report.warning,
                                    color="yellow", auto_close_seconds=10.0)

    def _tell(self, client: viser.ClientHandle | None, reason: str) -> None:
        self.status.reject(reason)
        if client is not None:
            client.add_notification(
                title="Rejected", body=reason, color="red", auto_close_seconds=6.0
            )
