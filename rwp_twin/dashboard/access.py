"""Who may drive the rig through the dashboard: a per-launch secret in the dashboard's address.

The loop's own socket and shared memory refuse other accounts (file modes), but
a TCP port on 127.0.0.1 is open to every local user. So each dashboard makes a
random token at launch and prints it in its address; a websocket connection
without it is closed before viser sends it anything or reads any message from it.

Where the token travels: viser's browser client derives the websocket address
from the page address *minus its query*, so a plain ``?token=`` on the page
would never reach the websocket. The one query parameter the client does pass
through is ``websocket=<address>``; the printed address is therefore
``http://HOST:PORT/?websocket=ws://HOST:PORT/?token=TOKEN`` and the client
opens ``ws://HOST:PORT/?token=TOKEN``. Scripted clients connect to
:attr:`DashboardAccess.websocket_url`.

Where it is checked: viser 1.1.1 has no authentication hook and its HTTP
handler (``process_request``) is a closure inside the server thread. What it
does offer is the websocket server's connect callbacks, run after the
handshake and before viser sends or dispatches anything for that connection;
the guard puts itself first in that list, looks at the handshake request, and
either admits the connection or closes it. Dispatch of incoming messages is
wrapped so that only admitted connections reach any handler (websockets keeps
frames that arrived before a close readable, so closing alone is not enough).
That uses private attributes of viser's websocket server
(``_client_connect_cb``, ``_live_connections``, ``_handle_incoming_message``);
viser is pinned to 1.1.1 and tests/test_dashboard_access.py fails if any moves.
"""

from __future__ import annotations

import hmac
import secrets
import sys
import time
import urllib.parse
from dataclasses import dataclass
from typing import Any

import viser

CLOSE_POLICY_VIOLATION = 1008
"""Websocket close code for a refused connection (RFC 6455: policy violation)."""
REFUSAL_REPORT_INTERVAL = 10.0
"""At most one refusal line on stderr this often [s], so a flood cannot fill the log."""


def new_token() -> str:
    """A fresh secret: 32 random bytes, URL-safe text (no ``&``, ``?`` or ``=``)."""
    return secrets.token_urlsafe(32)


def token_from_path(path: str) -> str | None:
    """The ``token`` query parameter of a request path (``/?token=...``), if any."""
    query = urllib.parse.urlsplit(path).query
    values = urllib.parse.parse_qs(query).get("token")
    return values[0] if values else None


WILDCARD_HOSTS = {"0.0.0.0": "127.0.0.1", "::": "::1", "": "127.0.0.1"}
"""Hosts that mean every interface, and the loopback address this machine reaches them by."""


def url_host(host: str) -> str:
    """``host`` as it stands in a URL: an IPv6 literal in brackets (RFC 3986)."""
    return f"[{host}]" if ":" in host and not host.startswith("[") else host


@dataclass
class DashboardAccess:
    """The dashboard's token and the addresses that carry it."""

    token: str
    host: str
    port: int
    refused: int = 0
    """Websocket connections refused so far."""
    _last_report: float = -float("inf")

    def websocket_url_for(self, host: str) -> str:
        """Where a scripted client reaching this machine as ``host`` connects."""
        return f"ws://{url_host(host)}:{self.port}/?token={self.token}"

    def url_for(self, host: str) -> str:
        """What a browser reaching this machine as ``host`` opens."""
        return f"http://{url_host(host)}:{self.port}/?websocket={self.websocket_url_for(host)}"

    @property
    def websocket_url(self) -> str:
        """Where a scripted client on this machine connects (the token in the query)."""
        return self.websocket_url_for(self.host)

    @property
    def url(self) -> str:
        """What a browser on this machine opens (see the module docstring for the shape)."""
        return self.url_for(self.host)

    def allows(self, path: str) -> bool:
        """Whether a websocket handshake for ``path`` carries this dashboard's token."""
        offered = token_from_path(path)
        return offered is not None and hmac.compare_digest(offered.encode(), self.token.encode())

    def _report_refusal(self, reason: str) -> None:
        self.refused += 1
        now = time.monotonic()
        if now - self._last_report >= REFUSAL_REPORT_INTERVAL:
            self._last_report = now
            print(f"rwp-twin serve: refused a websocket connection: {reason} "
                  f"({self.refused} refused so far)", file=sys.stderr, flush=True)


def guard(server: viser.ViserServer, token: str, host: str) -> DashboardAccess:
    """Refuse every websocket connection to ``server`` that lacks ``token``; the access.

    Default deny: a message is handled only if it came from a connection admitted
    with the token; a refused connection is closed, and whatever it managed to send
    before the close (websockets keeps reading until the close handshake ends) is
    dropped. Connections that arrived before the guard was in place are closed
    (browsers reconnect, through the guard).
    """
    shown = WILDCARD_HOSTS.get(host, host)
    access = DashboardAccess(token=token, host=shown, port=server.get_port())
    websock = server._websock_server
    admitted: set[int] = set()
    handle_for_all = websock._handle_incoming_message

    async def handle_if_admitted(client_id: Any, message: Any) -> None:
        if client_id in admitted:
            await handle_for_all(client_id, message)

    async def drop(client_id: Any, message: Any) -> None:
        return None

    async def check(connection: Any) -> None:
        raw = websock._live_connections.get(connection.client_id)
        request = None if raw is None else raw.request
        path = request.path if request is not None else ""
        if access.allows(path):
            admitted.add(connection.client_id)
            return
        connection._handle_incoming_message = drop  # this client's own handlers (camera)
        reason = ("no token in the address" if token_from_path(path) is None
                  else "wrong token")
        access._report_refusal(reason)
        if raw is not None:
            await raw.close(CLOSE_POLICY_VIOLATION,
                            f"rwp-twin: {reason}; open the address `rwp-twin serve` printed")

    def forget(connection: Any) -> None:
        admitted.discard(connection.client_id)

    websock._handle_incoming_message = handle_if_admitted
    websock._client_connect_cb.insert(0, check)
    websock.on_client_disconnect(forget)
    websock.disconnect_all_clients()
    return access
