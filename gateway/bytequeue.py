"""A thread-safe byte queue with timed reads: the buffer behind in-process and CAN ports."""

from __future__ import annotations

import threading
import time


class ByteQueue:
    """Bytes written by one thread, read by another with pyserial-like timeouts."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self._cond = threading.Condition()
        self.closed = False

    def write(self, data: bytes) -> None:
        with self._cond:
            self._buf += data
            self._cond.notify_all()

    def read(self, size: int, timeout: float | None) -> bytes:
        """Up to ``size`` bytes; waits until there are ``size``, the timeout, or close."""
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._cond:
            while len(self._buf) < size and not self.closed:
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0:
                    break
                self._cond.wait(remaining)
            out = bytes(self._buf[:size])
            del self._buf[:size]
            return out

    def read_available(self, timeout: float) -> bytes:
        """Everything queued, waiting up to ``timeout`` s for the first byte."""
        with self._cond:
            if not self._buf and not self.closed:
                self._cond.wait(timeout)
            out = bytes(self._buf)
            self._buf.clear()
            return out

    def __len__(self) -> int:
        with self._cond:
            return len(self._buf)

    def clear(self) -> None:
        with self._cond:
            self._buf.clear()

    def close(self) -> None:
        with self._cond:
            self.closed = True
            self._cond.notify_all()
