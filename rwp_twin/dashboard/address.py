"""Whether the dashboard can listen on ``--host``, decided quickly and before anything starts.

viser, given a host it cannot bind, tries the next port a thousand times, each
with its own name lookup: ``--host bogus.invalid`` hung for ever. The address is
resolved here with a deadline and a socket bound to it once, so a bad host is
one line and exit 2 before a loop is started.
"""

from __future__ import annotations

import socket
import threading

from rwp_twin.errors import UserError

LOOKUP_TIMEOUT = 5.0
"""Longest wait for the host's name lookup [s] (getaddrinfo itself has no timeout)."""


def _resolve(host: str, timeout: float) -> list[tuple[int, tuple]]:
    """(family, sockaddr) of each address of ``host``; UserError if none within ``timeout``."""
    outcome: dict[str, object] = {}

    def lookup() -> None:
        try:
            outcome["found"] = socket.getaddrinfo(host, 0, type=socket.SOCK_STREAM,
                                                  flags=socket.AI_PASSIVE)
        except (OSError, UnicodeError) as exc:
            outcome["error"] = exc

    worker = threading.Thread(target=lookup, daemon=True, name="host-lookup")
    worker.start()
    worker.join(timeout)
    if worker.is_alive():
        raise UserError(f"--host {host}: the name lookup did not answer within {timeout:g} s")
    if "error" in outcome:
        error = outcome["error"]
        reason = getattr(error, "strerror", None) or str(error)
        raise UserError(f"--host {host}: not an address or a name this machine can resolve "
                        f"({reason})")
    found = outcome["found"]
    assert isinstance(found, list)
    return [(family, address) for family, _, _, _, address in found]


def check_listen_host(host: str, timeout: float = LOOKUP_TIMEOUT) -> None:
    """UserError (one line) unless a TCP socket can be bound to ``host`` on some port."""
    if not host or len(host) > 253:
        raise UserError(f"--host: must be an address or a host name of this machine, got {host!r}")
    last: OSError | None = None
    for family, address in _resolve(host, timeout):
        probe = socket.socket(family, socket.SOCK_STREAM)
        try:
            probe.bind((address[0], 0, *address[2:]))
            return
        except OSError as exc:
            last = exc
        finally:
            probe.close()
    reason = last.strerror if last is not None else "no address"
    raise UserError(f"--host {host}: cannot listen there ({reason}); give an address of this "
                    "machine, e.g. 127.0.0.1")
