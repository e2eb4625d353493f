"""Line the device's clock up with the host's: a running fit of offset and drift, sans-I/O.

Every STATE carries the device time ``t_us`` at which it was sampled; the host knows when
it read the frame.  ``host - device`` is the clock offset plus a transport delay that is
never negative and usually near its minimum (one frame's wire time plus the host's read
latency).  So the fit follows the *lower envelope*: each window of ``window_us`` device
time contributes its minimum ``host - device`` point, and a least-squares line with
exponential forgetting through those minima gives

- ``offset_us(t)``: host session time minus device time at device time ``t`` (add it to a
  device time to place it on the host's clock, to within the minimum transport delay);
- ``drift_ppm``: how much faster the device clock runs than the host's, parts per million.

The recorder puts both on ``/timing`` for every answered sample.
"""

from __future__ import annotations

__all__ = ["ClockFit"]


class ClockFit:
    """Running lower-envelope fit of ``host_us - device_us`` against ``device_us``.

    Parameters
    ----------
    window_us
        Device time per envelope point.
    forget
        Weight kept by the older points each time a window closes (0 < forget <= 1).
    """

    def __init__(self, window_us: int = 500_000, forget: float = 0.97) -> None:
        if window_us <= 0:
            raise ValueError(f"window_us must be > 0, got {window_us}")
        if not 0.0 < forget <= 1.0:
            raise ValueError(f"forget must be in (0, 1], got {forget}")
        self.window_us = window_us
        self.forget = forget
        self.reset()

    def reset(self) -> None:
        """Forget everything (a new connection: the device clock may have restarted)."""
        self._t_ref: int | None = None
        self._win_start = 0
        self._win_min = float("inf")
        self._win_t = 0
        self._sw = self._st = self._sd = self._stt = self._std = 0.0
        self.points = 0  #: envelope points in the fit
        self._a = 0.0
        self._b: float | None = None

    def update(self, device_us: int, host_us: int) -> None:
        """One observation: a sample taken at ``device_us`` was read at ``host_us``."""
        if self._t_ref is None:
            self._t_ref = device_us
            self._win_start = device_us
        if device_us - self._win_start >= self.window_us:
            self._close_window()
            self._win_start = device_us
        d = host_us - device_us
        if d < self._win_min:
            self._win_min = d
            self._win_t = device_us

    def _close_window(self) -> None:
        if self._win_min == float("inf"):
            return
        assert self._t_ref is not None
        t = float(self._win_t - self._t_ref)
        d = float(self._win_min)
        f = self.forget
        self._sw = self._sw * f + 1.0
        self._st = self._st * f + t
        self._sd = self._sd * f + d
        self._stt = self._stt * f + t * t
        self._std = self._std * f + t * d
        self.points += 1
        self._win_min = float("inf")
        den = self._sw * self._stt - self._st * self._st
        if self.points >= 2 and den > 1e-9 * max(1.0, self._stt * self._sw):
            self._b = (self._sw * self._std - self._st * self._sd) / den
            self._a = (self._sd - self._b * self._st) / self._sw
        else:
            self._b = None
            self._a = self._sd / self._sw

    def offset_us(self, device_us: int) -> float | None:
        """Host time minus device time at ``device_us``; None before the first sample."""
        if self._t_ref is None:
            return None
        if self.points == 0:
            return self._win_min if self._win_min != float("inf") else None
        if self._b is None:
            return self._a
        return self._a + self._b * (device_us - self._t_ref)

    @property
    def drift_ppm(self) -> float | None:
        """Device clock rate minus host clock rate, ppm (None until two windows closed)."""
        return None if self._b is None else -self._b * 1e6
