"""Latency histograms of bounded size: percentiles over a session of any length.

A session at 1 kHz makes 3.6 million samples an hour; keeping every latency to take its
percentiles would grow without bound.  :class:`Histogram` keeps counts instead: 1 µs
buckets below ``exact_us`` (1 ms), then buckets 1 % wide up to an hour, so a percentile
is exact below a millisecond and within 1 % above.  Recording is one ``int`` and one list
increment; memory is a few tens of KB whatever the session's length.
"""

from __future__ import annotations

import math

__all__ = ["Histogram"]

_GROWTH = 1.01
_LOG_GROWTH = math.log(_GROWTH)


class Histogram:
    """Counts of non-negative values (microseconds, typically).

    Parameters
    ----------
    exact_us
        Values below this are counted in 1-unit buckets.
    """

    def __init__(self, exact_us: int = 1000, max_value: float = 3.6e9) -> None:
        self.exact = exact_us
        self._log0 = math.log(exact_us)
        n_log = int((math.log(max_value) - self._log0) / _LOG_GROWTH) + 2
        self.counts = [0] * (exact_us + n_log)
        self.count = 0
        self.total = 0.0
        self.max = 0.0
        self.recent: list[float] = []  #: the last few values, for a live view's tail
        self._recent_cap = 1000

    def _bucket(self, v: float) -> int:
        if v < self.exact:
            return int(v) if v > 0 else 0
        k = self.exact + int((math.log(v) - self._log0) / _LOG_GROWTH)
        return min(k, len(self.counts) - 1)

    def _value(self, k: int) -> float:
        if k < self.exact:
            return float(k)
        return math.exp(self._log0 + (k - self.exact + 0.5) * _LOG_GROWTH)

    def add(self, v: float) -> None:
        self.counts[self._bucket(v)] += 1
        self.count += 1
        self.total += v
        if v > self.max:
            self.max = v
        recent = self.recent
        recent.append(v)
        if len(recent) > 2 * self._recent_cap:
            del recent[: self._recent_cap]

    def percentile(self, q: float) -> float | None:
        """The ``q``-th percentile (0..100), or None with no values."""
        if self.count == 0:
            return None
        rank = min(self.count - 1, max(0, round(q / 100 * (self.count - 1))))
        seen = 0
        for k, c in enumerate(self.counts):
            seen += c
            if seen > rank:
                return min(self._value(k), self.max)
        return self.max

    @property
    def mean(self) -> float | None:
        return self.total / self.count if self.count else None

    def __len__(self) -> int:
        return self.count
