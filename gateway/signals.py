"""SIGINT, SIGTERM and SIGHUP as requests to stop a session, not as sudden deaths.

The first signal sets :attr:`StopSignals.signal`; the loop sees it within one iteration
(its waits are bounded to tens of ms) and takes the safe-stop path.  A second signal
breaks out at once (``KeyboardInterrupt``), for a loop that is stuck somewhere; the safe
stop still runs after it.  Once :attr:`StopSignals.stopping` is set, further signals are
ignored: the safe stop is bounded in time and must not be cut short.
"""

from __future__ import annotations

import signal
import threading
from types import FrameType, TracebackType

__all__ = ["STOP_SIGNALS", "StopSignals"]

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class StopSignals:
    """Installs the handlers for a ``with`` block (main thread only; elsewhere a no-op)."""

    def __init__(self) -> None:
        self.signal: int | None = None  #: the first stop signal received
        self.stopping = False  #: the safe stop is under way: ignore further signals
        self._old: dict[int, object] = {}

    def _handler(self, signum: int, _frame: FrameType | None) -> None:
        if self.stopping:
            return
        if self.signal is not None:
            raise KeyboardInterrupt(f"second {signal.Signals(signum).name}")
        self.signal = signum

    def text(self) -> str:
        assert self.signal is not None
        return f"stopped by {signal.Signals(self.signal).name}"

    def __enter__(self) -> StopSignals:
        if threading.current_thread() is threading.main_thread():
            self._old = {sig: signal.signal(sig, self._handler) for sig in STOP_SIGNALS}
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        for sig, handler in self._old.items():
            signal.signal(sig, handler)  # type: ignore[arg-type]
        self._old = {}
