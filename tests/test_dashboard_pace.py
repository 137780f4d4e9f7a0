"""The publisher's pace: the page lag a localStorage round trip measures, the rate it sets,
and the frames the publisher then sends (issue 22 item 1: the banner must not wait behind
a backlog). All on fake clocks and fake pages: nothing here waits on real time but the
probe thread's own test, which polls with a deadline."""

from __future__ import annotations

import threading

import pytest

from rwp_twin.dashboard import pace
from rwp_twin.dashboard.pace import (
    ADJUST_EVERY,
    LAG_HIGH,
    LAG_LOW,
    MIN_RATE,
    RATE_STEP,
    Pace,
    PageLag,
)


class Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


class Storage:
    """A page's localStorage: each read takes ``delay`` on the fake clock, or raises."""

    def __init__(self, clock: Clock, delay: float = 0.0, error: type[Exception] | None = None):
        self.clock, self.delay, self.error = clock, delay, error
        self.reads = 0

    def get_item(self, key: str, timeout: float | None = None) -> str | None:
        assert key == pace.PROBE_KEY and timeout == pace.PROBE_TIMEOUT
        self.reads += 1
        self.clock.now += self.delay
        if self.error is not None:
            raise self.error("no answer")
        return None


class FakePage:
    def __init__(self, client_id: int, storage: Storage) -> None:
        self.client_id, self.local_storage = client_id, storage


def _lag_of(pages: dict, clock: Clock) -> PageLag:
    lag = PageLag(lambda: dict(pages), clock=clock)
    with lag._lock:  # registered without their threads: probe_once is driven by hand
        for cid in pages:
            lag._probes[cid] = pace._Probe()
    return lag


def test_the_lag_is_the_round_trip_of_the_slowest_page_that_answers():
    clock = Clock()
    fast = FakePage(1, Storage(clock, delay=0.05))
    slow = FakePage(2, Storage(clock, delay=1.5))
    script = FakePage(3, Storage(clock, delay=pace.PROBE_TIMEOUT, error=TimeoutError))
    pages = {1: fast, 2: slow, 3: script}
    lag = _lag_of(pages, clock)
    assert lag.seconds() == 0.0  # nobody has answered yet
    for page in pages.values():
        assert lag.probe_once(page)
    # The scripted client never answered: it is not a page and is not waited for.
    assert lag.seconds() == pytest.approx(1.5) and lag.answered() == {1, 2}
    slow.local_storage.delay = 0.1
    assert lag.probe_once(slow)
    assert lag.seconds() == pytest.approx(0.1)


def test_a_probe_still_out_counts_for_its_age_and_a_page_that_stops_answering_for_its_wait():
    clock = Clock()
    page = FakePage(1, Storage(clock, delay=0.1))
    lag = _lag_of({1: page}, clock)
    assert lag.probe_once(page)
    with lag._lock:
        lag._probes[1].sent = clock.now  # the next probe is out…
    clock.now += 7.0  # …and the page has not answered for 7 s
    assert lag.seconds() == pytest.approx(7.0)
    page.local_storage.error, page.local_storage.delay = TimeoutError, 3.0
    assert lag.probe_once(page)
    assert lag.seconds() == pytest.approx(3.0)  # answered before: a timeout is that late


def test_a_refused_read_is_an_answer_and_a_gone_page_ends_its_probing():
    clock = Clock()
    pages = {1: FakePage(1, Storage(clock, delay=0.3, error=RuntimeError))}
    lag = _lag_of(pages, clock)
    assert lag.probe_once(pages[1])  # localStorage refused, page still connected: answered
    assert lag.seconds() == pytest.approx(0.3)
    gone = pages.pop(1)
    assert not lag.probe_once(gone)  # RuntimeError and no longer connected: the end
    lag.poll()
    assert lag.seconds() == 0.0


def test_a_forgotten_page_is_sent_nothing_more_while_viser_still_lists_it():
    # viser's disconnect callback runs while get_clients() may still list the client; a probe
    # sent then was queued on a closed connection and viser warned in serve's output (seen
    # in a CI run's warnings summary, 2 of the serial step's tests).
    clock = Clock()
    storage = Storage(clock, delay=0.1)
    pages = {1: FakePage(1, storage)}
    lag = _lag_of(pages, clock)
    assert lag.probe_once(pages[1]) and storage.reads == 1
    lag.forget(1)
    assert not lag.probe_once(pages[1]) and storage.reads == 1  # nothing sent
    lag.poll()  # still listed: not probed again
    assert 1 not in lag._probes and lag.answered() == set() and lag.seconds() == 0.0
    del pages[1]
    lag.poll()
    assert lag._gone == set()  # once viser stops listing it, it is done with


def test_poll_starts_one_probe_thread_per_new_page():
    """The real threads: a page answering at once is probed again and again."""
    answered = threading.Event()

    class Quick:
        reads = 0

        def get_item(self, key, timeout=None):
            Quick.reads += 1
            if Quick.reads >= 3:
                answered.set()
            return None

    pages = {7: FakePage(7, Quick())}  # type: ignore[arg-type]
    lag = PageLag(lambda: dict(pages), period=0.01)
    try:
        lag.poll()
        lag.poll()  # a second poll starts no second thread
        assert answered.wait(30.0), "the probe thread did not read three times in 30 s"
        names = [t.name for t in threading.enumerate() if t.name == "rwp-twin-page-lag-7"]
        assert len(names) == 1
    finally:
        lag.stop()


def test_the_rate_halves_while_pages_lag_and_grows_back_while_they_keep_up():
    clock, lag = Clock(), [0.0]
    p = Pace(lambda: lag[0], 30.0, clock=clock)
    assert p.rate == 30.0 and p.divider() == 1
    lag[0] = LAG_HIGH + 0.1
    assert p.update() == 30.0  # not before ADJUST_EVERY
    rates = []
    for _ in range(6):
        clock.now += ADJUST_EVERY
        rates.append(p.update())
    assert rates == [15.0, 7.5, 3.75, MIN_RATE, MIN_RATE, MIN_RATE]
    assert p.divider() == 15
    lag[0] = 0.5 * (LAG_LOW + LAG_HIGH)  # between: kept
    clock.now += ADJUST_EVERY
    assert p.update() == MIN_RATE
    lag[0] = LAG_LOW / 2
    clock.now += ADJUST_EVERY
    assert p.update() == MIN_RATE + RATE_STEP
    for _ in range(20):
        clock.now += ADJUST_EVERY
        p.update()
    assert p.rate == 30.0  # + RATE_STEP a second, capped at the full rate


def test_the_publisher_sends_scene_and_charts_every_divider_th_frame_and_status_as_before():
    from rwp_twin.dashboard import publisher as publisher_module
    from rwp_twin.dashboard.publisher import Publisher

    status_calls, data_calls = [], []

    class Atomic:
        def atomic(self):
            import contextlib
            return contextlib.nullcontext()

    class FixedPace:
        def __init__(self, divider: int) -> None:
            self._divider = divider

        def divider(self) -> int:
            return self._divider

        def update(self) -> float:
            return 10.0

    class Feed:
        def window(self, seconds):
            data_calls.append(seconds)
            return None  # counted as empty: enough to see that data was asked for

    pub = Publisher(Atomic(), scene=type("S", (), {"set_geometry": lambda self, g: None})(),
                    plots=None, feed=Feed, geometry=lambda: None,
                    wheel_speed_per_bias=lambda: 0.0, on_status=lambda s: None,
                    pace=lambda rate: FixedPace(3))  # type: ignore[arg-type]
    pub._publish_status = lambda feed: status_calls.append(1)  # type: ignore[method-assign]
    for index in range(13):
        pub.frame(index)
    assert len(data_calls) == 5  # frames 0, 3, 6, 9, 12
    assert len(status_calls) == 3  # frames 0, 6, 12: STATUS_EVERY, paced or not
    assert publisher_module.STATUS_EVERY == 6
    # Without a pace, every frame.
    data_calls.clear()
    plain = Publisher(Atomic(), scene=pub._scene, plots=None, feed=Feed, geometry=lambda: None,
                      wheel_speed_per_bias=lambda: 0.0,
                      on_status=lambda s: None)  # type: ignore[arg-type]
    plain._publish_status = lambda feed: None  # type: ignore[method-assign]
    for index in range(4):
        plain.frame(index)
    assert len(data_calls) == 4


def test_a_probe_to_a_page_whose_connection_just_closed_warns_nothing():
    """A real viser server and client: the page closes before viser's disconnect callback
    could run ``forget``, and the probe is sent on its closed connection. viser warned in
    serve's output ("Queued a LocalStorageGetItemRequestMessage on a closed connection",
    CI, stop 28); the probe's send is one of viser's sanctioned dead writes now."""
    import time
    import warnings

    import viser
    from websockets.sync.client import connect

    from rwp_twin.dashboard.probe import _camera_message

    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        url = f"ws://127.0.0.1:{server.get_port()}/"
        with connect(url, subprotocols=[f"viser-v{viser.__version__}"],
                     open_timeout=10) as socket:
            socket.send(_camera_message())  # viser lists a client once it has a camera
            deadline = time.monotonic() + 10.0
            while not server.get_clients() and time.monotonic() < deadline:
                time.sleep(0.02)
            assert server.get_clients(), "the client was not listed within 10 s"
            (page,) = server.get_clients().values()
        deadline = time.monotonic() + 10.0  # closed: wait for viser to see it
        while server.get_clients() and time.monotonic() < deadline:
            time.sleep(0.02)
        assert not server.get_clients(), "viser still lists the closed client after 10 s"
        lag = PageLag(server.get_clients)
        with lag._lock:  # still probed: forget() has not run (the race of the CI run)
            lag._probes[page.client_id] = pace._Probe()
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            assert not lag.probe_once(page)  # the read raises at once: the page is gone
        assert not [str(w.message) for w in caught], [str(w.message) for w in caught]
    finally:
        server.stop()
