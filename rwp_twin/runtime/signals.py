"""Signals that stop the loop cleanly: SIGTERM and SIGINT become a stop at the next tick."""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Callable, Iterator
from typing import Any


@contextlib.contextmanager
def stop_signals(request_stop: Callable[[str], None]) -> Iterator[None]:
    """SIGTERM and a first SIGINT ask the loop to stop at the next tick; a second SIGINT raises.

    Outside the main thread signals cannot be caught; the loop then relies on
    its other exits.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    interrupted = False

    def on_signal(signum: int, frame: Any) -> None:
        nonlocal interrupted
        name = signal.Signals(signum).name
        if signum == signal.SIGINT and interrupted:
            raise KeyboardInterrupt
        interrupted = True
        request_stop(f"stopped by {name}")

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
