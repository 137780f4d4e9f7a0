"""Only whoever holds the dashboard's printed address may drive the loop through it.

A websocket client without the token, or with a wrong one, is closed with a reason before
it receives anything, and what it sends never reaches the loop (an E-STOP from it leaves
the supervisor armed); the address the dashboard prints carries the token and works.
"""

from __future__ import annotations

import io
import os
import time
import urllib.parse
from contextlib import redirect_stdout

import msgspec
import pytest
import viser
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from rwp_twin.dashboard.access import CLOSE_POLICY_VIOLATION, token_from_path
from rwp_twin.dashboard.app import Dashboard, announce
from rwp_twin.dashboard.launch import LoopRequest, start, stop_owned
from rwp_twin.dashboard.probe import Probe, _camera_message
from rwp_twin.params import design_study

# Serial (docs/testing.md): a real-time loop process behind the dashboard.
pytestmark = pytest.mark.serial


PROTOCOL = f"viser-v{viser.__version__}"
REFUSAL_WAIT = 10.0
"""How long a refused client waits for the close [s] (the server closes at once)."""


@pytest.fixture(scope="module")
def dashboard():
    link = start(LoopRequest(name=f"test-access-{os.getpid()}", params=design_study(),
                             rate=200.0), "sim")
    board = Dashboard(link, port=0)
    yield board
    board.stop()
    stop_owned(link)


def _estop_message(dashboard: Dashboard) -> bytes:
    """What a browser sends when E-STOP is clicked (viser's GUI update message)."""
    return msgspec.msgpack.encode({"type": "GuiUpdateMessage",
                                   "uuid": dashboard.panels.inputs["button_estop"]._impl.uuid,
                                   "updates": {"value": True}})


def _send_estop(socket, dashboard: Dashboard) -> None:
    """Become a viewer (viser runs GUI callbacks only after a camera message), click E-STOP."""
    socket.send(_camera_message())
    socket.send(_estop_message(dashboard))


def _refused(url: str, dashboard: Dashboard) -> tuple[int | None, int]:
    """Connect to ``url``, press E-STOP; (close code, frames received before the close)."""
    frames = 0
    with connect(url, subprotocols=[PROTOCOL], max_size=None, open_timeout=10) as socket:
        deadline = time.monotonic() + REFUSAL_WAIT
        try:
            _send_estop(socket, dashboard)
            while time.monotonic() < deadline:
                socket.recv(timeout=max(deadline - time.monotonic(), 0.01))
                frames += 1
        except (ConnectionClosed, TimeoutError):
            pass
        return socket.close_code, frames


@pytest.mark.parametrize("query", ["", "?token=", "?token=not-the-token"])
def test_a_client_without_the_token_is_closed_before_it_sees_or_changes_anything(
        dashboard, query):
    base = f"ws://127.0.0.1:{dashboard.port}/"
    before = dashboard.access.refused
    code, frames = _refused(base + query, dashboard)
    assert code == CLOSE_POLICY_VIOLATION, f"close code {code}: the connection was not refused"
    assert frames == 0, f"a refused client received {frames} frames of the dashboard's state"
    assert dashboard.access.refused == before + 1
    time.sleep(0.3)  # anything it sent would have been handled by now
    assert dashboard.link.status().mode == "armed", "a refused client's E-STOP reached the loop"


def test_the_token_lets_a_client_in(dashboard):
    with Probe(dashboard.websocket_url) as probe:
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline and not probe.gui_values:
            time.sleep(0.05)
        assert probe.gui_values, "a client with the token received no GUI state in 20 s"


def test_the_printed_address_carries_the_token_to_the_websocket(dashboard):
    out = io.StringIO()
    with redirect_stdout(out):
        announce(dashboard, "127.0.0.1", dashboard.port)
    address = out.getvalue().split()[2]
    assert address == dashboard.url
    page = urllib.parse.urlsplit(address)
    assert (page.hostname, page.port) == ("127.0.0.1", dashboard.port)
    # viser's client connects to the `websocket` parameter when present.
    websocket = urllib.parse.parse_qs(page.query)["websocket"][0]
    assert websocket == dashboard.websocket_url
    assert token_from_path(urllib.parse.urlsplit(websocket).path + "?"
                           + urllib.parse.urlsplit(websocket).query) == dashboard.access.token
    assert dashboard.access.allows("/?token=" + dashboard.access.token)
    assert not dashboard.access.allows("/?token=" + dashboard.access.token[:-1])


def test_every_launch_makes_a_new_token(dashboard):
    other = Dashboard(dashboard.link, port=0)
    try:
        assert other.access.token != dashboard.access.token
        assert len(other.access.token) >= 40
    finally:
        other.stop()


def test_the_same_estop_with_the_token_reaches_the_loop(dashboard):
    """The control for the refusal test: the very same messages, with the token, do act."""
    with connect(dashboard.websocket_url, subprotocols=[PROTOCOL], max_size=None,
                 open_timeout=10) as socket:
        _send_estop(socket, dashboard)
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline and dashboard.link.status().mode != "e-stop":
            time.sleep(0.05)
    mode = dashboard.link.status().mode
    dashboard.link.command("reset")
    assert mode == "e-stop", f"E-STOP with the token did not reach the loop in 20 s ({mode})"


class _Access:
    """What announce reads of a dashboard, for hosts this machine may not have."""

    def __init__(self, dashboard, host: str) -> None:
        from rwp_twin.dashboard.access import WILDCARD_HOSTS, DashboardAccess

        self.access = DashboardAccess(dashboard.access.token, WILDCARD_HOSTS.get(host, host),
                                      dashboard.port)
        self.port, self.link = dashboard.port, dashboard.link
        self.url = self.access.url


def _announced(dashboard, host: str) -> tuple[str, str]:
    from contextlib import redirect_stderr

    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        announce(_Access(dashboard, host), host, dashboard.port)
    return out.getvalue(), err.getvalue()


def test_an_ipv6_address_is_printed_in_brackets(dashboard):
    """Probe part 2, D5: ``http://::1:8194/`` cannot be opened; ``http://[::1]:8194/`` can."""
    out, _ = _announced(dashboard, "::1")
    address = out.split()[2]
    assert address.startswith(f"http://[::1]:{dashboard.port}/?websocket=ws://[::1]:")
    page = urllib.parse.urlsplit(address)
    assert (page.hostname, page.port) == ("::1", dashboard.port)
    websocket = urllib.parse.urlsplit(urllib.parse.parse_qs(page.query)["websocket"][0])
    assert (websocket.hostname, websocket.port) == ("::1", dashboard.port)


def test_every_interface_prints_the_address_another_machine_uses(dashboard):
    """Probe part 2, D6: on 0.0.0.0 the printed address said 127.0.0.1, useless from the
    remote host the warning is about."""
    import socket

    machine = socket.getfqdn() or socket.gethostname()
    out, err = _announced(dashboard, "0.0.0.0")
    first, second = out.splitlines()
    page = urllib.parse.urlsplit(first.split()[2])
    assert page.hostname == machine.lower() and page.port == dashboard.port
    assert second == f"rwp-twin dashboard: on this machine: {dashboard.url}"
    assert f"listening on all interfaces (0.0.0.0) of {machine} (not loopback)" in err
    out, _ = _announced(dashboard, "::")
    assert "on this machine: http://[::1]:" in out
