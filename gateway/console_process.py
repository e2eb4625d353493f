"""Start the operator's console in its own process on this terminal, and end it.

The session keeps the real-time loop in its own process and main thread; the console
(:mod:`gateway.console`) draws in a child that owns the terminal, so that neither its
drawing nor its interpreter lock ever delays the loop.  While it runs, the session prints
nothing to the terminal: what it would say goes to the console as events.
"""

from __future__ import annotations

import contextlib
import subprocess
import sys
from typing import Any

from gateway.exceptions import GatewayError
from gateway.operator import OperatorEndpoint, socket_pair

__all__ = ["ConsoleProcess"]


class ConsoleProcess:
    """The console child; :attr:`endpoint` is the session's end of its socket."""

    def __init__(self, mode: str) -> None:
        ours, theirs = socket_pair()
        fd = theirs.fileno()
        try:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "gateway.console", "--fd", str(fd), "--mode", mode],
                pass_fds=(fd,), close_fds=True)
        except OSError as exc:
            ours.close()
            raise GatewayError(f"cannot start the operator's console: {exc}") from exc
        finally:
            theirs.close()
        self.endpoint = OperatorEndpoint(ours)

    def announce(self, text: str, level: str = "info") -> None:
        self.endpoint.send({"type": "event", "level": level, "text": text})

    def finish(self, summary: dict[str, Any], timeout: float = 5.0) -> None:
        """Tell the console the session ended, and wait for it to give the terminal back."""
        self.endpoint.send_final({"type": "end", "summary": summary})
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.terminate()
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.proc.wait(2.0)
        self.endpoint.close()
