"""How far behind the slowest page is, and the frame rate the publisher keeps to match it.

A page applies the dashboard's messages in order, in its render loop. A page that
renders slower than the publisher sends (software WebGL draws a frame in 0.3–1 s on a
2-core machine) falls further behind with every frame, and anything sent after, the
dead-loop banner included, waits behind the backlog: 33 s and then 92 s behind after
a minute with two such pages open (``docs/dashboard.md``, *Pace*). viser has no
acknowledgement of ordinary messages, but a localStorage read is answered by the page
from inside that same ordered queue: its round trip is the page's lag.

- :class:`PageLag` keeps one probe per connected page (:data:`PROBE_PERIOD` apart) and
  reports the largest lag of the pages that have answered at least once, a probe still
  out counting for its age. A client that never answers (the scripted probe of the tests
  and ``rwp-twin bench dashboard``) is not a page and is not waited for.
- :class:`Pace` turns that lag into the publisher's divider: every :data:`ADJUST_EVERY`
  seconds it halves the frame rate while the lag is above :data:`LAG_HIGH` and adds
  :data:`RATE_STEP` per second while it is below :data:`LAG_LOW` (additive increase,
  multiplicative decrease, as TCP does), between :data:`MIN_RATE` and the full rate.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

PROBE_PERIOD = 0.5
"""Time between the end of one probe of a page and the start of the next [s]."""
PROBE_TIMEOUT = 120.0
"""A probe not answered in this long is given up (the page is counted as that late) [s]."""
PROBE_KEY = "rwp-twin-pace-probe"
"""The localStorage key the probe reads (never written: the answer is null)."""
LAG_HIGH = 0.5
"""Above this page lag [s] the frame rate is halved."""
LAG_LOW = 0.2
"""Below this page lag [s] the frame rate grows again."""
MIN_RATE = 2.0
"""Lowest frame rate [Hz]: the twin still moves and the charts still scroll."""
RATE_STEP = 3.0
"""Frame rate regained per adjustment while the pages keep up [Hz]."""
ADJUST_EVERY = 1.0
"""Time between two adjustments of the rate [s]: a halving must show in the lag first."""


class LocalStorage(Protocol):
    """What a probe needs of ``viser.ClientHandle.local_storage``."""

    def get_item(self, key: str, timeout: float | None = None) -> str | None:
        """The page's value for ``key``, after every message sent before the request."""


class Page(Protocol):
    """What a probe needs of a ``viser.ClientHandle``."""

    client_id: int
    local_storage: LocalStorage


@dataclass
class _Probe:
    answered: bool = False
    """Whether this page has answered a probe yet (it is a page, not a scripted client)."""
    lag: float = 0.0
    """Round trip of the last answered probe [s]."""
    sent: float | None = None
    """``clock()`` when the probe now out was sent (None: none out)."""


class PageLag:
    """Probes every page in its own daemon thread; :meth:`seconds` is the worst lag now.

    ``pages`` lists the connected clients (``server.get_clients``); :meth:`poll` starts a
    probe thread for each new one (call it often: the publisher does, each frame).
    """

    def __init__(self, pages: Callable[[], dict[int, Page]],
                 clock: Callable[[], float] = time.monotonic,
                 period: float = PROBE_PERIOD) -> None:
        self._pages, self._clock, self._period = pages, clock, period
        self._probes: dict[int, _Probe] = {}
        self._gone: set[int] = set()
        """Clients :meth:`forget` was told of that ``pages`` may still list."""
        self._lock = threading.Lock()
        self._stop = threading.Event()

    def poll(self) -> None:
        """Start probing pages that connected since the last call; forget gone ones."""
        pages = self._pages()
        with self._lock:
            for gone in set(self._probes) - set(pages):
                del self._probes[gone]
            self._gone &= set(pages)  # ids are not reused: one no longer listed is done with
            new = [page for cid, page in pages.items()
                   if cid not in self._probes and cid not in self._gone]
            for page in new:
                self._probes[page.client_id] = _Probe()
        for page in new:
            threading.Thread(target=self._probe_loop, args=(page,), daemon=True,
                             name=f"rwp-twin-page-lag-{page.client_id}").start()

    def seconds(self) -> float:
        """The largest lag over the pages that have answered [s]; 0 with none."""
        now = self._clock()
        with self._lock:
            lags = [max(p.lag, 0.0 if p.sent is None else now - p.sent)
                    for p in self._probes.values() if p.answered]
        return max(lags, default=0.0)

    def answered(self) -> set[int]:
        """Client ids of the pages that have answered a probe (the pages measured)."""
        with self._lock:
            return {cid for cid, p in self._probes.items() if p.answered}

    def forget(self, client_id: int) -> None:
        """Stop probing ``client_id``, which disconnected: its thread sends nothing more.

        Called from viser's disconnect callback, while ``pages`` may still list the client:
        a probe sent then was queued on a closed connection, and viser warned of it in
        serve's output ("Queued a LocalStorageGetItemRequestMessage on a closed
        connection") on a page closed or reloaded."""
        with self._lock:
            self._gone.add(client_id)
            self._probes.pop(client_id, None)

    def stop(self) -> None:
        """End every probe thread (each at its next answer or timeout)."""
        self._stop.set()

    def probe_once(self, page: Page) -> bool:
        """Send one probe to ``page`` and wait for it; False once the page is gone."""
        with self._lock:
            probe = self._probes.get(page.client_id)
            if probe is None:
                return False
            probe.sent = self._clock()
        try:
            with _closing_page_writes(page):
                page.local_storage.get_item(PROBE_KEY, timeout=PROBE_TIMEOUT)
            answered = True
        except TimeoutError:
            answered = False
        except RuntimeError:
            # Disconnected, or the browser refused localStorage: a refusal is still an
            # answer from inside the page's queue; a gone page ends its probing.
            answered = page.client_id in self._pages()
            if not answered:
                return False
        with self._lock:
            probe = self._probes.get(page.client_id)
            if probe is None:
                return False
            assert probe.sent is not None
            if answered:
                probe.answered, probe.lag = True, self._clock() - probe.sent
            elif probe.answered:  # a page that answered before and now does not: that late
                probe.lag = self._clock() - probe.sent
            probe.sent = None
        return True

    def _probe_loop(self, page: Page) -> None:
        while not self._stop.is_set() and self.probe_once(page):
            self._stop.wait(self._period)


def _closing_page_writes(page: Page) -> contextlib.AbstractContextManager[Any]:
    """viser's own scope for writes that are benign no-ops on a closed connection.

    A page can close between the check that it is still probed and the probe's send, before
    viser's disconnect callback has run :meth:`PageLag.forget`: the probe then lands on a
    closed connection and viser warns of it in serve's output ("Queued a
    LocalStorageGetItemRequestMessage on a closed connection", CI, stop 28), although the
    read raises at once and the probing ends. No check can close that window, so the send
    goes in ``sanctioned_dead_writes``, which viser provides for such writes (viser is
    pinned in pyproject.toml; a page without it, a test's fake, gets no scope).
    """
    connection = getattr(page, "_websock_connection", None)
    buffer = getattr(connection, "get_message_buffer", lambda: None)()
    scope = getattr(buffer, "sanctioned_dead_writes", None)
    return scope() if scope is not None else contextlib.nullcontext()


class Pace:
    """The publisher's frame divider from the pages' lag (see the module docstring).

    ``lag`` gives the worst page lag now [s]; ``full_rate`` is the publisher's frame rate
    [Hz]. :meth:`divider` is how many of its frames make one published frame.
    """

    def __init__(self, lag: Callable[[], float], full_rate: float,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self._lag, self._full, self._clock = lag, float(full_rate), clock
        self.rate = float(full_rate)
        """Frames per second now published [Hz]."""
        self._last = clock()

    def update(self) -> float:
        """Adjust :attr:`rate` if :data:`ADJUST_EVERY` has passed; return it [Hz]."""
        now = self._clock()
        if now - self._last < ADJUST_EVERY:
            return self.rate
        self._last = now
        lag = self._lag()
        if lag > LAG_HIGH:
            self.rate = max(MIN_RATE, self.rate / 2.0)
        elif lag < LAG_LOW:
            self.rate = min(self._full, self.rate + RATE_STEP)
        return self.rate

    def divider(self) -> int:
        """Publisher frames per published frame (1 at the full rate)."""
        return max(1, round(self._full / self.rate))
