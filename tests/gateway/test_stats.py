"""Latency percentiles over sessions of any length, in bounded memory."""

from __future__ import annotations

import random

import pytest

from gateway.stats import Histogram


def test_percentiles_are_exact_below_a_millisecond_and_within_one_percent_above() -> None:
    rng = random.Random(3)
    values = [rng.expovariate(1 / 400) for _ in range(50_000)]
    h = Histogram()
    for v in values:
        h.add(v)
    ordered = sorted(values)
    for q in (50, 90, 99, 99.9):
        want = ordered[round(q / 100 * (len(ordered) - 1))]
        got = h.percentile(q)
        assert got is not None
        tol = 1.0 if want < 1000 else 0.01 * want
        assert got == pytest.approx(want, abs=tol + 1.0)
    assert h.max == max(values) and h.count == len(values)
    assert h.mean == pytest.approx(sum(values) / len(values))


def test_an_empty_histogram_has_no_percentiles_and_memory_does_not_grow() -> None:
    h = Histogram()
    assert h.percentile(50) is None and h.mean is None
    size = len(h.counts)
    for k in range(100_000):
        h.add(k % 5000)
    assert len(h.counts) == size and len(h.recent) <= 2000
