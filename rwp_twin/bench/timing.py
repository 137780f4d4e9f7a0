"""Small helpers for benchmarks: repeated timing and medians."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable


def time_repeats(func: Callable[[], object], repeats: int) -> list[float]:
    """Wall-clock seconds of ``repeats`` calls of ``func`` (perf_counter)."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        func()
        times.append(time.perf_counter() - start)
    return times


def median(values: list[float]) -> float:
    """Median of ``values``."""
    return statistics.median(values)
