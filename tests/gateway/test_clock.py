"""The device clock lined up with the host's: offset and drift along the lower envelope."""

from __future__ import annotations

import random

import pytest

from gateway.clock import ClockFit


def feed(fit: ClockFit, *, offset_us: float, drift_ppm: float, seconds: float, seed: int = 1,
         rate_hz: int = 200) -> None:
    """A device whose clock runs ``drift_ppm`` fast, read with random positive delays."""
    rng = random.Random(seed)
    for k in range(int(seconds * rate_hz)):
        host = k * 1_000_000 / rate_hz
        device = host * (1 + drift_ppm * 1e-6) - offset_us
        delay = 80 + rng.expovariate(1 / 300)  # never below the 80 us transport floor
        fit.update(round(device), round(host + delay))


def test_a_fit_recovers_offset_and_drift_despite_random_delays() -> None:
    fit = ClockFit()
    feed(fit, offset_us=1_234_567.0, drift_ppm=50.0, seconds=60)
    assert fit.drift_ppm == pytest.approx(50.0, abs=2.0)
    device_now = 60e6 * (1 + 50e-6) - 1_234_567
    host_now = 60e6
    offset = fit.offset_us(round(device_now))
    assert offset is not None
    # host = device + offset, to within the transport floor and the envelope's noise
    assert host_now + 80 == pytest.approx(device_now + offset, abs=40)


def test_the_same_clock_gives_zero_drift() -> None:
    fit = ClockFit()
    feed(fit, offset_us=-500.0, drift_ppm=0.0, seconds=30, seed=7)
    assert fit.drift_ppm == pytest.approx(0.0, abs=1.5)


def test_before_any_sample_there_is_no_estimate_and_before_two_windows_no_drift() -> None:
    fit = ClockFit()
    assert fit.offset_us(0) is None and fit.drift_ppm is None
    fit.update(1000, 5000)
    assert fit.offset_us(1000) == 4000 and fit.drift_ppm is None


def test_a_reset_forgets_a_device_clock_that_restarted() -> None:
    fit = ClockFit()
    feed(fit, offset_us=10_000.0, drift_ppm=0.0, seconds=5)
    fit.reset()
    assert fit.offset_us(0) is None and fit.points == 0


def test_bad_parameters_are_refused() -> None:
    with pytest.raises(ValueError, match="window_us"):
        ClockFit(window_us=0)
    with pytest.raises(ValueError, match="forget"):
        ClockFit(forget=0.0)
