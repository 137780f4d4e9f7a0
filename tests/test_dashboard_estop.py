"""E-STOP never waits behind another input (probe item 3): not behind a set_tunables the loop
has not answered, not behind a broken main connection; a failed E-STOP is said loudly."""

from __future__ import annotations

import os
import threading
import time

import msgspec
import pytest
import viser
from websockets.sync.client import connect

from rwp_twin.dashboard.app import Dashboard
from rwp_twin.dashboard.estop import EstopLine
from rwp_twin.dashboard.launch import LoopRequest, start, stop_owned
from rwp_twin.dashboard.probe import _camera_message
from rwp_twin.errors import UserError
from rwp_twin.params import design_study
from rwp_twin.runtime.channel import CommandClient, CommandServer

# Serial (docs/testing.md): a real-time loop process behind the dashboard.
pytestmark = pytest.mark.serial


BOUND = 3.0
"""An E-STOP must reach the loop well before the 5 s a stalled set_tunables holds [s]; the
margin is for a loaded 2-core machine (unloaded it takes milliseconds)."""


@pytest.fixture(scope="module")
def link():
    link = start(LoopRequest(name=f"test-estop-{os.getpid()}", params=design_study(),
                             rate=200.0), "sim")
    yield link
    stop_owned(link)


def _reset(link) -> None:
    """Reset the loop; a fresh loop's first ticks may be slow (a cold JIT cache under load)."""
    deadline = time.monotonic() + 60.0
    while True:
        try:
            link.command("reset")
            return
        except UserError as exc:
            assert time.monotonic() < deadline, f"the loop did not take a reset in 60 s: {exc}"


@pytest.fixture
def board(link):
    _reset(link)
    board = Dashboard(link, port=0)
    yield board
    board.stop()


def _click(socket, handle, value=True) -> None:
    socket.send(msgspec.msgpack.encode({"type": "GuiUpdateMessage", "uuid": handle._impl.uuid,
                                        "updates": {"value": value}}))


def _wait_for_estop(link, started: float, why: str) -> None:
    while link.status().mode != "e-stop":
        waited = time.monotonic() - started
        assert waited < BOUND, (f"E-STOP did not reach the loop within {BOUND:g} s {why} "
                                f"(supervisor {link.status().mode})")
        time.sleep(0.01)


def test_estop_reaches_the_loop_while_a_set_tunables_waits_for_its_reply(link, board):
    """The main connection's lock, the Session's and the Guards' are all held for 5 s."""
    in_flight, release = threading.Event(), threading.Event()
    client = link.client._commands
    forward = link.client.request

    def stalled(command, **args):
        if command == "set_tunables":
            with client._lock:  # what a loop that does not answer for 5 s holds
                in_flight.set()
                release.wait(5.0)
        return forward(command, **args)

    link.client.request = stalled
    try:
        with connect(board.websocket_url, subprotocols=[f"viser-v{viser.__version__}"],
                     max_size=None, open_timeout=10) as socket:
            socket.send(_camera_message())
            _click(socket, board.panels.inputs["bias"], 0.001)
            assert in_flight.wait(10.0), "the bias change never reached set_tunables in 10 s"
            started = time.monotonic()
            _click(socket, board.panels.inputs["button_estop"])
            _wait_for_estop(link, started, "behind a set_tunables held for 5 s")
    finally:
        release.set()
        link.client.request = forward


def test_estop_from_a_second_browser_while_the_first_one_is_stuck(link, board):
    release = threading.Event()
    forward = link.client.request
    link.client.request = lambda command, **args: (
        release.wait(5.0) if command == "set_tunables" else None, forward(command, **args))[1]
    urls = dict(subprotocols=[f"viser-v{viser.__version__}"], max_size=None, open_timeout=10)
    try:
        with connect(board.websocket_url, **urls) as first, \
                connect(board.websocket_url, **urls) as second:
            first.send(_camera_message())
            second.send(_camera_message())
            _click(first, board.panels.inputs["noise"], 0.001)
            started = time.monotonic()
            _click(second, board.panels.inputs["button_estop"])
            _wait_for_estop(link, started, "from a second browser")
    finally:
        release.set()
        link.client.request = forward


def test_estop_works_while_the_main_connection_is_broken(link, board):
    main = link.client._commands._sock
    main.shutdown(2)  # the loop drops it; every other input now fails
    with pytest.raises(UserError, match=r"connection lost|does not answer"):
        board.session.command("disarm")
    thread = board.panels.estop.click()
    thread.join(10.0)
    _wait_for_estop(link, time.monotonic(), "with the main connection broken")
    status = board.panels.guards["plant"].status
    assert not status.rejected and "e-stop: acknowledged" in status.text, status.text
    # The link keeps working for the next tests: a fresh main connection.
    link.client._commands = CommandClient(link.client._commands.path)


def test_a_dropped_estop_connection_is_reopened(link):
    line = link._estop
    line._client._sock.shutdown(2)
    _reset(link)
    assert link.estop().startswith("e-stop: acknowledged")
    assert line.reconnects >= 1
    _wait_for_estop(link, time.monotonic(), "after re-opening its connection")


def test_an_estop_that_cannot_be_sent_says_so(tmp_path):
    server = CommandServer(tmp_path / "loop.sock")
    line = EstopLine(server.path, timeout=0.2)
    server.close()  # the loop is gone: nothing listens and the connection is closed
    with pytest.raises(UserError, match="E-STOP NOT SENT"):
        line.send()
    line.close()
