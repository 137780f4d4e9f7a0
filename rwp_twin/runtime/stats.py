"""Constant-memory timing statistics for the real-time loop.

A run of any length keeps a fixed-size logarithmic histogram per quantity, so
percentiles cost nothing per tick beyond one ``log`` and the memory never grows
(a 10-minute run at 2 kHz has 1.2 million ticks). Bins are 1 % wide, so every
percentile is exact to within 1 % (reported as the bin's upper edge, capped by
the exact maximum).
"""

from __future__ import annotations

import math
from typing import Any

_PERCENTILES = {"p50": 50.0, "p90": 90.0, "p99": 99.0, "p999": 99.9}


class LogHistogram:
    """Counts of non-negative values [s] in bins of relative width ``1 + rel``.

    Bin 0 holds everything ≤ ``low``; the last bin everything ≥ ``high``.
    """

    def __init__(self, low: float = 1e-7, high: float = 10.0, rel: float = 0.01) -> None:
        if not (0 < low < high) or not rel > 0:
            raise ValueError(f"need 0 < low < high and rel > 0, got {low}, {high}, {rel}")
        self.low = low
        self.rel = rel
        self._scale = 1.0 / math.log1p(rel)
        self._bins = int(math.log(high / low) * self._scale) + 2
        # A list, not a numpy array: list item increments are ~4x cheaper per tick.
        self._counts = [0] * self._bins
        self.count = 0
        self.total = 0.0
        self.maximum = -math.inf
        self.minimum = math.inf

    def add(self, value: float) -> None:
        """Count one value [s]."""
        if value > self.low:
            index = min(int(math.log(value / self.low) * self._scale) + 1, self._bins - 1)
        else:
            index = 0
        self._counts[index] += 1
        self.count += 1
        self.total += value
        if value > self.maximum:
            self.maximum = value
        if value < self.minimum:
            self.minimum = value

    def merge(self, other: LogHistogram) -> None:
        """Add ``other``'s counts to these (both must have the same bins)."""
        if (other.low, other.rel, other._bins) != (self.low, self.rel, self._bins):
            raise ValueError("cannot merge histograms with different bins")
        self._counts = [a + b for a, b in zip(self._counts, other._counts, strict=True)]
        self.count += other.count
        self.total += other.total
        self.maximum = max(self.maximum, other.maximum)
        self.minimum = min(self.minimum, other.minimum)

    def upper_edge(self, index: int) -> float:
        """Largest value that falls into bin ``index``."""
        return self.low * (1.0 + self.rel) ** index

    def percentile(self, q: float) -> float:
        """The ``q``-th percentile (0–100) within one bin width; NaN when empty."""
        return self.percentiles((q,))[0]

    def percentiles(self, qs: tuple[float, ...]) -> list[float]:
        """Several percentiles (ascending ``qs``, 0–100) in one pass over the bins."""
        if self.count == 0:
            return [math.nan] * len(qs)
        ranks = [max(math.ceil(q / 100.0 * self.count), 1) for q in qs]
        out: list[float] = []
        running = 0
        for index, n in enumerate(self._counts):
            running += n
            while len(out) < len(ranks) and running >= ranks[len(out)]:
                out.append(min(self.upper_edge(index), self.maximum))
            if len(out) == len(ranks):
                break
        return out

    def summary_us(self) -> dict[str, float]:
        """p50/p90/p99/p999, mean and max in microseconds (NaN when empty)."""
        values = self.percentiles(tuple(_PERCENTILES.values()))
        out = {key: 1e6 * v for key, v in zip(_PERCENTILES, values, strict=True)}
        out["mean"] = 1e6 * self.total / self.count if self.count else math.nan
        out["max"] = 1e6 * self.maximum if self.count else math.nan
        return out


class TimingStats:
    """What the loop measures about itself: lateness, compute time, period, overruns."""

    def __init__(self, period: float) -> None:
        self.period = period
        """Nominal period [s]."""
        self.lateness = LogHistogram()
        """Wake-up time minus the tick's deadline [s]."""
        self.compute = LogHistogram()
        """Time spent in a tick's work [s]."""
        self.overruns = 0
        """Deadlines skipped because the loop could not start a tick within their period."""
        self.late_ticks = 0
        """Ticks that woke more than one period after their deadline."""
        self._last_wake = math.nan
        self._intervals = 0
        self._interval_sum = 0.0
        self._interval_sq = 0.0
        self._interval_min = math.inf
        self._interval_max = -math.inf

    def record_wake(self, wake: float, lateness: float, skipped: int) -> None:
        """One tick started at ``wake`` [s], ``lateness`` [s] after its deadline."""
        self.lateness.add(lateness)
        self.overruns += skipped
        if lateness > self.period:
            self.late_ticks += 1
        if self._last_wake == self._last_wake:  # not NaN: skip the first tick
            interval = wake - self._last_wake
            self._intervals += 1
            self._interval_sum += interval
            self._interval_sq += interval * interval
            self._interval_min = min(self._interval_min, interval)
            self._interval_max = max(self._interval_max, interval)
        self._last_wake = wake

    @classmethod
    def combined(cls, windows: list[TimingStats]) -> TimingStats:
        """One set of figures over consecutive windows (the whole run across
        ``timing reset`` commands); the one interval between two windows is not counted."""
        if not windows:
            raise ValueError("need at least one window")
        whole = cls(windows[0].period)
        for part in windows:
            whole.lateness.merge(part.lateness)
            whole.compute.merge(part.compute)
            whole.overruns += part.overruns
            whole.late_ticks += part.late_ticks
            whole._intervals += part._intervals
            whole._interval_sum += part._interval_sum
            whole._interval_sq += part._interval_sq
            whole._interval_min = min(whole._interval_min, part._interval_min)
            whole._interval_max = max(whole._interval_max, part._interval_max)
        return whole

    def summary(self) -> dict[str, Any]:
        """Plain-data figures: lateness and compute percentiles [µs], period [µs], counts."""
        n = self._intervals
        mean = self._interval_sum / n if n else math.nan
        var = max(self._interval_sq / n - mean * mean, 0.0) if n else math.nan
        ticks = self.lateness.count
        return {
            "ticks": ticks,
            "overruns": self.overruns,
            "late_ticks": self.late_ticks,
            "late_fraction": self.late_ticks / ticks if ticks else math.nan,
            "lateness_us": self.lateness.summary_us(),
            "compute_us": self.compute.summary_us(),
            "period_us": {
                "nominal": 1e6 * self.period,
                "mean": 1e6 * mean,
                "std": 1e6 * math.sqrt(var) if n else math.nan,
                "min": 1e6 * self._interval_min if n else math.nan,
                "max": 1e6 * self._interval_max if n else math.nan,
            },
        }
