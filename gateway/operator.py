"""The link between a running session and the operator's console, in its own process.

The console (``gateway/console``, a Textual app) runs in a child process on the terminal,
so that drawing it never holds the loop's interpreter lock.  The two talk over a Unix
``SOCK_SEQPACKET`` socket pair, one JSON object per packet:

- console → session: ``{"type": "key", "key": NAME, "action": ACTION, "t_ns": T, ...}`` for
  every key the operator presses (``action`` one of :data:`ACTIONS`; a jog carries
  ``channel``, ``mode``, ``duty``); ``t_ns`` is the console's ``time.monotonic_ns()`` at the
  key press (the same clock as the session's, for the e-stop latency).
- session → console: ``{"type": "status", ...}`` about ten times a second (a snapshot: one
  that does not fit the socket is dropped, the next replaces it), ``{"type": "event", ...}``
  for each line worth telling, and ``{"type": "end", "summary": {...}}`` at the end.

:class:`OperatorEndpoint` is the session's end: non-blocking, polled by the loop once per
iteration.  A console that goes away (its process died, the terminal closed) is seen as
end of file: the session stops safely.
"""

from __future__ import annotations

import json
import socket
from typing import Any

__all__ = ["ACTIONS", "ConsoleEndpoint", "OperatorEndpoint", "socket_pair"]

#: What a key can ask of the session.
ACTIONS = ("arm", "rearm", "walk", "stand", "learn", "quit", "estop", "jog", "release",
           "go", "skip", "none")
_MAX_PACKET = 1 << 16


def socket_pair() -> tuple[socket.socket, socket.socket]:
    """(session end, console end) of a fresh ``SOCK_SEQPACKET`` pair."""
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    return a, b


class OperatorEndpoint:
    """The session's end of the console link (non-blocking).

    Parameters
    ----------
    sock
        A connected ``SOCK_SEQPACKET`` socket.
    """

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        sock.setblocking(False)
        self.gone = False  #: the console closed its end (or the socket failed)
        self.dropped = 0  #: status snapshots that did not fit

    def poll(self) -> list[dict[str, Any]]:
        """Every message the console sent since the last poll."""
        out: list[dict[str, Any]] = []
        if self.gone:
            return out
        while True:
            try:
                data = self.sock.recv(_MAX_PACKET)
            except BlockingIOError:
                return out
            except OSError:
                self.gone = True
                return out
            if not data:
                self.gone = True
                return out
            try:
                msg = json.loads(data)
            except ValueError:
                continue
            if isinstance(msg, dict):
                out.append(msg)

    def send(self, msg: dict[str, Any]) -> bool:
        """Send without blocking; False if it did not fit (or the console is gone)."""
        if self.gone:
            return False
        try:
            self.sock.send(json.dumps(msg, separators=(",", ":"), default=str).encode())
            return True
        except BlockingIOError:
            self.dropped += 1
            return False
        except OSError:
            self.gone = True
            return False

    def send_final(self, msg: dict[str, Any], timeout: float = 2.0) -> None:
        """Send ``msg`` waiting up to ``timeout`` (the end of the session must arrive)."""
        if self.gone:
            return
        try:
            self.sock.settimeout(timeout)
            self.sock.send(json.dumps(msg, separators=(",", ":"), default=str).encode())
        except OSError:
            self.gone = True
        finally:
            self.sock.setblocking(False)

    def close(self) -> None:
        self.sock.close()


class ConsoleEndpoint:
    """The console's end: blocking receive with a timeout, send of key messages."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self.gone = False

    def receive(self, timeout: float) -> list[dict[str, Any]]:
        out: list[dict[str, Any]] = []
        self.sock.settimeout(timeout)
        while not self.gone:
            try:
                data = self.sock.recv(_MAX_PACKET)
            except (TimeoutError, BlockingIOError):
                break
            except OSError:
                self.gone = True
                break
            if not data:
                self.gone = True
                break
            try:
                msg = json.loads(data)
            except ValueError:
                continue
            if isinstance(msg, dict):
                out.append(msg)
            self.sock.settimeout(0)
        return out

    def send(self, msg: dict[str, Any]) -> None:
        if self.gone:
            return
        try:
            self.sock.settimeout(1.0)
            self.sock.send(json.dumps(msg, separators=(",", ":")).encode())
        except OSError:
            self.gone = True

    def close(self) -> None:
        self.sock.close()
