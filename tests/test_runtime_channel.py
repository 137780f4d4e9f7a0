"""The command channel: replies, rejections, bad input, disconnects, one loop per socket."""

from __future__ import annotations

import json
import os
import socket
import threading
import time

import pytest

from rwp_twin.runtime.channel import (
    CommandClient,
    CommandRejectedError,
    CommandServer,
    LoopUnavailableError,
)


def handler(command: str, args: dict) -> object:
    if command == "echo":
        return args
    if command == "boom":
        raise RuntimeError("a bug in a handler")
    raise CommandRejectedError(f"no such thing as {command!r}")


@pytest.fixture
def server(tmp_path):
    server = CommandServer(tmp_path / "loop.sock")
    stop = threading.Event()

    def serve() -> None:
        while not stop.is_set():
            server.serve(handler, 0.01)

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    yield server
    stop.set()
    thread.join()
    server.close()


def test_a_request_gets_its_result(server):
    with_client = CommandClient(server.path)
    assert with_client.request("echo", x=1.5, name="a") == {"x": 1.5, "name": "a"}
    with_client.close()


def test_a_rejection_carries_the_reason(server):
    client = CommandClient(server.path)
    with pytest.raises(CommandRejectedError, match="frobnicate: no such thing as 'frobnicate'"):
        client.request("frobnicate")
    client.close()


def test_malformed_requests_are_answered_not_fatal(server):
    raw = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    raw.connect(str(server.path))
    raw.send(b"{not json")
    assert "not a JSON request" in json.loads(raw.recv(65536))["error"]
    raw.send(json.dumps({"id": 7, "args": {}}).encode())
    reply = json.loads(raw.recv(65536))
    assert reply["id"] == 7 and not reply["ok"] and "string 'command'" in reply["error"]
    raw.close()
    client = CommandClient(server.path)  # the server still answers
    assert client.request("echo") == {}
    client.close()


def _raw_reply(server, data: bytes) -> dict:
    raw = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    raw.connect(str(server.path))
    try:
        raw.send(data)
        raw.settimeout(5.0)
        return json.loads(raw.recv(1 << 17))
    finally:
        raw.close()


@pytest.mark.parametrize(
    ("data", "reason"),
    [
        # Probe: a 60 KB deeply nested command raised RecursionError and faulted the loop.
        (b"[" * 30000 + b"]" * 30000, "not a JSON request: nested too deeply"),
        (b'{"id": 1, "command": "echo", "args": {"x": ' + b"[" * 30000 + b"]" * 30000 + b"}}",
         "not a JSON request: nested too deeply"),
        # Probe: over 64 KiB said "Unterminated string".
        (b'{"id": 1, "command": "echo", "args": {"x": "' + b"a" * 70000 + b'"}}',
         "request too long (over 65536 bytes)"),
        (b'{"id": 3, "command": "boom"}', "failed while handling 'boom': RuntimeError: a bug"),
        (b'{"id": [[[1]]], "command": 5}', "a request is an object with a string 'command'"),
    ],
)
def test_hostile_requests_get_a_reason_and_the_server_lives(server, data, reason):
    reply = _raw_reply(server, data)
    assert not reply["ok"] and reason in reply["error"]
    client = CommandClient(server.path)
    assert client.request("echo", y=2) == {"y": 2}
    client.close()


def test_the_client_refuses_a_request_over_the_limit(server):
    client = CommandClient(server.path)
    with pytest.raises(CommandRejectedError, match=r"echo: request too long \(\d+ bytes"):
        client.request("echo", x="a" * 70000)
    assert client.request("echo") == {}
    client.close()


def test_the_server_sees_clients_come_and_go(server):
    client = CommandClient(server.path)
    client.request("echo")
    assert server.clients == 1
    client.close()
    deadline = time.monotonic() + 2.0
    while server.clients and time.monotonic() < deadline:
        time.sleep(0.01)
    assert server.clients == 0 and server.connections == 1


def test_a_second_loop_cannot_take_a_live_socket(server):
    with pytest.raises(LoopUnavailableError, match="already listening"):
        CommandServer(server.path)


def test_a_stale_socket_file_is_replaced(tmp_path):
    path = tmp_path / "stale.sock"
    dead = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    dead.bind(str(path))
    dead.close()  # the file stays, nobody listens
    server = CommandServer(path)
    assert path.stat().st_mode & 0o777 == 0o600
    server.close()
    assert not path.exists()


def test_no_server_is_a_clear_error(tmp_path):
    with pytest.raises(LoopUnavailableError, match="no loop listening"):
        CommandClient(tmp_path / "nothing.sock")


def test_a_silent_server_times_out(tmp_path):
    server = CommandServer(tmp_path / "mute.sock")  # never serves
    client = CommandClient(server.path, timeout=0.2)
    with pytest.raises(LoopUnavailableError, match=r"no reply within 0\.2 s"):
        client.request("echo")
    client.close()
    server.close()


def test_clients_beyond_the_cap_are_refused_with_the_reason(server):
    from rwp_twin.runtime.channel import MAX_CLIENTS

    clients = [CommandClient(server.path, timeout=5.0) for _ in range(MAX_CLIENTS)]
    try:
        for client in clients:
            assert client.request("echo", n=1) == {"n": 1}
        extra = CommandClient(server.path, timeout=5.0)
        with pytest.raises(LoopUnavailableError, match="too many clients"):
            extra.request("echo")
        extra.close()
        assert server.refused == 1 and server.clients == MAX_CLIENTS
        clients.pop().close()
        deadline = time.monotonic() + 10.0
        while server.clients >= MAX_CLIENTS:  # the loop notices the hang-up on its next poll
            assert time.monotonic() < deadline, "a closed client was never dropped"
            time.sleep(0.01)
        with CommandClientContext(server.path) as again:
            assert again.request("echo", n=2) == {"n": 2}
    finally:
        for client in clients:
            client.close()


class CommandClientContext(CommandClient):
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def test_file_descriptors_above_1024_do_not_fault_either_end(tmp_path):
    """select() cannot take an fd ≥ 1024 (probe: 1 034 connections faulted the loop)."""
    import resource

    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if hard != resource.RLIM_INFINITY and hard < 1200:
        pytest.skip(f"the hard limit on open files ({hard}) is below 1 200")
    resource.setrlimit(resource.RLIMIT_NOFILE, (max(soft, 1200), hard))
    filler = [os.open(os.devnull, os.O_RDONLY) for _ in range(1100)]
    try:
        server = CommandServer(tmp_path / "high.sock")
        client = CommandClient(server.path, timeout=5.0)
        assert server._listener.fileno() > 1024 and client._sock.fileno() > 1024
        result = {}
        thread = threading.Thread(target=lambda: result.update(r=client.request("echo", x=3)))
        thread.start()
        deadline = time.monotonic() + 10.0
        while thread.is_alive() and time.monotonic() < deadline:
            server.serve(handler, 0.01)
        thread.join(1.0)
        assert result.get("r") == {"x": 3}, "no reply over descriptors above 1024 within 10 s"
        client.close()
        server.close()
    finally:
        for fd in filler:
            os.close(fd)
        resource.setrlimit(resource.RLIMIT_NOFILE, (soft, hard))


def test_an_estop_is_answered_before_a_flood_from_other_clients(tmp_path):
    """Probe item 3: E-STOP must never wait behind anything, other clients' requests included."""
    server = CommandServer(tmp_path / "loop.sock")
    order: list[str] = []

    def recording(command: str, args: dict) -> object:
        order.append(command)
        return {}

    clients = []
    try:
        for _ in range(12):  # within the listen backlog: nobody accepts until serve()
            raw = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
            raw.connect(str(server.path))
            clients.append(raw)
        deadline = time.monotonic() + 10.0
        while server.clients < len(clients):  # accepting takes serve() rounds
            assert time.monotonic() < deadline, f"only {server.clients} clients accepted in 10 s"
            server.serve(recording, 0.01)
        *flooders, estop = clients
        for ident, raw in enumerate(flooders):  # already in the loop's buffers when it serves
            raw.send(json.dumps({"id": ident, "command": "set_tunables",
                                 "args": {"pad": "x" * 1000}}).encode())
        estop.send(b'{"id": "stop", "command": "estop"}')
        handled = 0
        while handled < len(clients):
            assert time.monotonic() < deadline, f"{handled} of {len(clients)} handled in 10 s"
            handled += server.serve(recording, 0.01)
        assert order[0] == "estop", (
            f"the estop was answered after {order.index('estop')} queued requests of other "
            f"clients")
        estop.settimeout(5.0)
        assert json.loads(estop.recv(1 << 16)) == {"id": "stop", "ok": True, "result": {}}
    finally:
        for raw in clients:
            raw.close()
        server.close()


class RecordingPoll:
    """``select.poll()`` that records each timeout [ms] and reports nothing ready."""

    def __init__(self) -> None:
        self.timeouts: list[float] = []

    def register(self, fd: int, eventmask: int, /) -> None:
        pass

    def unregister(self, fd: int, /) -> None:
        pass

    def poll(self, timeout: float, /) -> list[tuple[int, int]]:
        self.timeouts.append(timeout)
        return []


@pytest.mark.parametrize(
    ("timeout", "milliseconds"),
    [(-1.0, 0), (0.0, 0), (300e-6, 0), (999e-6, 0), (1e-3, 1), (1.7e-3, 1), (9e-3, 9),
     (13.5e-3, 13), (float("nan"), 0)],
)
def test_the_server_waits_whole_milliseconds_rounded_down(tmp_path, timeout, milliseconds):
    """poll(2) counts whole ms and CPython rounds a timeout up: only a wait of whole ms, rounded
    down, cannot end after the time given (selectors made 0.3 ms into 1 ms, and 9 ms into 10)."""
    polls: list[RecordingPoll] = []

    def poller() -> RecordingPoll:
        polls.append(RecordingPoll())
        return polls[-1]

    server = CommandServer(tmp_path / "loop.sock", poller=poller)
    try:
        assert server.serve(handler, timeout) == 0
    finally:
        server.close()
    (asked,) = polls[0].timeouts
    assert type(asked) is int and asked == milliseconds, (
        f"serve({timeout!r}) asked poll for {asked!r} ms, not {milliseconds} (an int)")
