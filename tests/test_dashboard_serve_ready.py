"""``serve`` is ready before it prints its address (CI, stop 28: the packaging test read the
address, fetched the page and sent SIGTERM before ``ready`` had run, so serve's handler
took it for a signal during start-up and exited 143 instead of stopping with 0).

The dashboard's parts are fakes here: what is checked is the order of ``serve``'s steps.
"""

from __future__ import annotations

import threading

import pytest

from rwp_twin.dashboard import app
from rwp_twin.dashboard.launch import LoopRequest


class _FakeDashboard:
    def __init__(self, link, **_kwargs) -> None:
        self.link = link

    def stop(self) -> None:
        pass


class _FakeSwitcher:
    def __init__(self, request) -> None:
        self.request, self.dashboard = request, None

    def switch_preset(self, *_a) -> None: ...
    def switch_params(self, *_a) -> None: ...
    def switch_rig(self, *_a) -> None: ...


class _FakeLink:
    backend, process = "sim", None

    def close(self) -> None:
        pass


@pytest.fixture
def steps(monkeypatch) -> list[str]:
    said: list[str] = []
    monkeypatch.setattr(app, "ensure_fork_server", lambda: None)
    monkeypatch.setattr(app, "connect", lambda _request: _FakeLink())
    monkeypatch.setattr(app, "BackendSwitcher", _FakeSwitcher)
    monkeypatch.setattr(app, "Dashboard", _FakeDashboard)
    monkeypatch.setattr(app, "announce", lambda *_a: said.append("address printed"))
    monkeypatch.setattr(app, "stop_owned", lambda _link: said.append("loop stopped"))
    return said


def test_ready_is_called_before_the_address_is_printed(steps) -> None:
    stop = threading.Event()

    def ready(_dashboard) -> None:
        steps.append("ready")
        stop.set()  # as a SIGTERM right after would: serve must then stop with 0

    assert app.serve(LoopRequest(name="t"), ready=ready, stop=stop) == 0
    assert steps == ["ready", "address printed", "loop stopped"], steps
