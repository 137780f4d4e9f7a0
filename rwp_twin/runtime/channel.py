"""The command channel between clients and the loop: JSON messages on a Unix socket.

The loop listens on an ``AF_UNIX`` ``SOCK_SEQPACKET`` socket: connection
oriented (the loop sees a client vanish, even after ``kill -9``) and message
oriented (one ``send`` is one command, no framing needed). The socket file is
created with mode 0600 inside a 0700 directory, so only the same user can
connect; that is the authentication. At most :data:`MAX_CLIENTS` clients are
connected at once; one more is sent a refusal with the reason and closed. The
loop waits with ``poll(2)``, not ``select()``, so a process with more than
1 024 open files cannot make it fault.

A request is ``{"id": n, "command": name, "args": {...}}``; every request gets
exactly one reply, ``{"id": n, "ok": true, "result": ...}`` or
``{"id": n, "ok": false, "error": reason}``. The loop side never blocks past
the time it is given: ``poll(2)`` counts whole milliseconds, so a wait is
rounded *down* to them (below 1 ms the server only looks, with timeout 0),
and a client that does not read its replies is dropped. ``selectors`` is not
used: it rounds up, and its epoll path rounds twice (asked for 9 ms, it waits
10), so a sub-millisecond budget became a whole millisecond and the tick woke
late.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import os
import select
import socket
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

from rwp_twin.errors import UserError

MAX_MESSAGE = 1 << 16
"""Largest message either side sends or accepts [bytes]."""
MAX_CLIENTS = 64
"""Clients connected at once; more are refused (each costs the loop a socket and a wake-up)."""

POLL_RESOLUTION = 1e-3
"""The step of ``poll(2)``'s timeout [s]: a wait shorter than this is a look (timeout 0)."""
_READABLE = select.POLLIN | select.POLLPRI
"""Events the server waits for (hang-ups and errors are always reported, and read as such)."""

Handler = Callable[[str, dict[str, Any]], Any]
"""``handler(command, args) -> result``; raises :class:`CommandRejectedError` to refuse."""


class Poller(Protocol):
    """What the server needs of ``select.poll()`` (a test passes a fake)."""

    def register(self, fd: int, eventmask: int, /) -> None: ...
    def unregister(self, fd: int, /) -> None: ...
    def poll(self, timeout: int, /) -> list[tuple[int, int]]: ...


def poll_milliseconds(timeout: float) -> int:
    """The ``poll(2)`` timeout [ms] that never ends after ``timeout`` [s]: rounded down, ≥ 0.

    An int, so that no float rounding of CPython's (which rounds a timeout up) can add to it.
    """
    if not timeout >= POLL_RESOLUTION:  # NaN too
        return 0
    return int(timeout / POLL_RESOLUTION)


class CommandRejectedError(UserError):
    """The loop refused a command; the message says why."""


class LoopUnavailableError(UserError):
    """No loop answers on the channel (not started, stopped, or not responding)."""


class CommandServer:
    """The loop's end: accepts clients and answers their commands without blocking."""

    def __init__(self, path: Path, *, poller: Callable[[], Poller] = select.poll) -> None:
        """Listen on ``path``; ``poller`` makes the ``poll(2)`` object waited on (tests: a fake)."""
        self.path = Path(path)
        if self.path.exists():
            if _answers(self.path):
                raise LoopUnavailableError(f"{self.path}: another loop is already listening here")
            self.path.unlink()
        self._listener = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        old_umask = os.umask(0o177)
        try:
            self._listener.bind(str(self.path))
        finally:
            os.umask(old_umask)
        self._listener.listen(16)
        self._listener.setblocking(False)
        self._poll = poller()
        self._poll.register(self._listener.fileno(), _READABLE)
        self._by_fd: dict[int, socket.socket] = {self._listener.fileno(): self._listener}
        self._clients: list[socket.socket] = []
        self.connections = 0
        """Clients that have connected since the start."""
        self.refused = 0
        """Connections refused because :data:`MAX_CLIENTS` were connected."""

    @property
    def clients(self) -> int:
        """Clients connected now."""
        return len(self._clients)

    def serve(self, handler: Handler, timeout: float) -> int:
        """Wait at most ``timeout`` [s] for traffic; accept and answer what arrived.

        The wait is ``timeout`` rounded down to whole milliseconds
        (:func:`poll_milliseconds`); below 1 ms it only looks. Answering what
        arrived takes as long as the handler does, on top. One message is read
        from every client with one waiting, then an ``estop`` among them is
        answered first: a flood from other clients delays it by no request.
        Returns the number of commands handled (0 on a plain timeout).
        """
        arrived: list[tuple[socket.socket, bytes]] = []
        # Sockets looked up before any is handled: a drop below frees its fd for an accept.
        ready = [self._by_fd.get(fd) for fd, _ in self._poll.poll(poll_milliseconds(timeout))]
        for sock in ready:
            if sock is None:
                continue
            if sock is self._listener:
                self._accept()
            elif sock.fileno() >= 0:  # not dropped earlier in this round
                data = self._receive(sock)
                if data is not None:
                    arrived.append((sock, data))
        arrived.sort(key=lambda item: not _is_estop(item[1]))  # stable: the rest keep order
        for sock, data in arrived:
            self._answer(sock, data, handler)
        return len(arrived)

    def close(self) -> None:
        """Disconnect every client and remove the socket file."""
        for sock in [*self._clients, self._listener]:
            sock.close()
        self._clients.clear()
        self._by_fd.clear()
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()

    def _accept(self) -> None:
        with contextlib.suppress(BlockingIOError, InterruptedError):
            sock, _ = self._listener.accept()
            sock.setblocking(False)
            if len(self._clients) >= MAX_CLIENTS:
                self._refuse(sock)
                return
            self._poll.register(sock.fileno(), _READABLE)
            self._by_fd[sock.fileno()] = sock
            self._clients.append(sock)
            self.connections += 1

    def _refuse(self, sock: socket.socket) -> None:
        self.refused += 1
        reply = {"id": None, "ok": False, "refused": True,
                 "error": f"too many clients: {MAX_CLIENTS} are connected, the most a loop "
                          "serves; close one and retry"}
        with contextlib.suppress(OSError):
            sock.send(json.dumps(reply).encode())
        sock.close()

    def _receive(self, sock: socket.socket) -> bytes | None:
        """One message from ``sock``; None when there was none (a client gone is dropped)."""
        try:
            # One byte more than allowed: a longer message arrives cut there (the rest of a
            # SOCK_SEQPACKET record is discarded), so it can be refused as too long.
            data = sock.recv(MAX_MESSAGE + 1)
        except (BlockingIOError, InterruptedError):
            return None
        except OSError:
            data = b""
        if not data:
            self._drop(sock)
            return None
        return data

    def _answer(self, sock: socket.socket, data: bytes, handler: Handler) -> None:
        reply = _handle(data, handler)
        try:
            encoded = json.dumps(reply, default=_plain).encode()
        except (TypeError, ValueError, RecursionError) as exc:
            error = f"the reply could not be encoded: {type(exc).__name__}: {exc}"
            encoded = json.dumps({"id": reply.get("id"), "ok": False, "error": error}).encode()
        if sock.fileno() < 0:
            return
        try:
            sock.send(encoded)
        except OSError:  # full buffer or gone: a client that does not read is dropped
            self._drop(sock)

    def _drop(self, sock: socket.socket) -> None:
        fd = sock.fileno()
        self._poll.unregister(fd)
        del self._by_fd[fd]
        self._clients.remove(sock)
        sock.close()


_ESTOP_SCAN = 512
"""An ``estop`` request is short; longer messages are not parsed twice to look for one [bytes]."""


def _is_estop(data: bytes) -> bool:
    """Whether ``data`` is an ``estop`` request (garbage is not)."""
    if len(data) > _ESTOP_SCAN or b"estop" not in data:
        return False
    try:
        request = json.loads(data)
    except (ValueError, RecursionError):
        return False
    return isinstance(request, dict) and request.get("command") == "estop"


def _handle(data: bytes, handler: Handler) -> dict[str, Any]:
    """Decode one request, run it, and build the reply; nothing a client sends escapes."""
    if len(data) > MAX_MESSAGE:
        return {"id": None, "ok": False, "error": f"request too long (over {MAX_MESSAGE} bytes)"}
    try:
        request = json.loads(data)
    except ValueError as exc:
        return {"id": None, "ok": False, "error": f"not a JSON request: {exc}"}
    except RecursionError:
        return {"id": None, "ok": False, "error": "not a JSON request: nested too deeply"}
    ident = request.get("id") if isinstance(request, dict) else None
    if not _plain_id(ident):
        ident = None
    command = request.get("command") if isinstance(request, dict) else None
    try:
        if not isinstance(command, str):
            raise CommandRejectedError("a request is an object with a string 'command'")
        args = request.get("args") or {}
        if not isinstance(args, dict):
            raise CommandRejectedError("'args' must be an object")
        return {"id": ident, "ok": True, "result": handler(command, args)}
    except CommandRejectedError as exc:
        return {"id": ident, "ok": False, "error": str(exc)}
    except Exception as exc:  # a failure handling one command must not reach the tick
        return {
            "id": ident,
            "ok": False,
            "error": f"failed while handling {command!r}: {type(exc).__name__}: {exc}",
        }


def _plain_id(ident: Any) -> bool:
    """Whether a request id can be echoed as it came (a number or a short string)."""
    if isinstance(ident, bool):
        return False
    return ident is None or isinstance(ident, int | float) or (
        isinstance(ident, str) and len(ident) <= 64
    )


def _plain(value: Any) -> Any:
    """JSON fallback for numpy scalars and arrays."""
    if hasattr(value, "tolist"):
        return value.tolist()
    return str(value)


def _answers(path: Path) -> bool:
    """Whether something accepts connections on ``path``."""
    probe = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    try:
        probe.connect(str(path))
    except OSError:
        return False
    finally:
        probe.close()
    return True


class CommandClient:
    """A client's end: one connection, one request at a time (thread-safe)."""

    def __init__(self, path: Path, timeout: float = 2.0) -> None:
        self.path = Path(path)
        self.timeout = timeout
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        try:
            self._sock.connect(str(self.path))
        except OSError as exc:
            self._sock.close()
            raise LoopUnavailableError(f"{self.path}: no loop listening ({exc.strerror})") from None
        self._ids = itertools.count(1)
        self._lock = threading.Lock()

    def request(self, command: str, **args: Any) -> Any:
        """Send ``command`` and wait for its reply; returns the result.

        Raises :class:`CommandRejectedError` with the loop's reason, or
        :class:`LoopUnavailableError` if no reply comes within ``timeout``.
        """
        with self._lock:
            ident = next(self._ids)
            message = {"id": ident, "command": command, "args": args}
            encoded = json.dumps(message, default=_plain).encode()
            if len(encoded) > MAX_MESSAGE:
                raise CommandRejectedError(
                    f"{command}: request too long ({len(encoded)} bytes, at most {MAX_MESSAGE})"
                )
            try:
                self._sock.send(encoded)
                reply = self._receive(ident)
            except OSError as exc:
                why = self._refusal() or f"connection lost ({exc})"
                raise LoopUnavailableError(f"{self.path}: {why}") from None
        if not reply.get("ok"):
            raise CommandRejectedError(f"{command}: {reply.get('error')}")
        return reply.get("result")

    def _receive(self, ident: int) -> dict[str, Any]:
        deadline = time.monotonic() + self.timeout
        while True:
            remaining = deadline - time.monotonic()
            # A socket timeout (poll underneath), not select(): the client's process may
            # have more than 1 024 files open.
            self._sock.settimeout(max(remaining, 1e-6))
            try:
                data = self._sock.recv(MAX_MESSAGE)
            except TimeoutError:
                raise LoopUnavailableError(
                    f"{self.path}: no reply within {self.timeout:g} s") from None
            if not data:
                raise LoopUnavailableError(f"{self.path}: the loop closed the connection")
            reply = json.loads(data)
            if reply.get("refused"):
                raise LoopUnavailableError(f"{self.path}: {reply.get('error')}")
            if reply.get("id") == ident:
                return reply

    def _refusal(self) -> str | None:
        """The loop's reason, if it refused this connection (its one message before closing)."""
        with contextlib.suppress(OSError, ValueError):
            self._sock.setblocking(False)
            reply = json.loads(self._sock.recv(MAX_MESSAGE))
            if isinstance(reply, dict) and reply.get("refused"):
                return str(reply.get("error"))
        return None

    def close(self) -> None:
        """Disconnect."""
        self._sock.close()
