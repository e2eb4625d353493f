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


def _packet(msg: dict[str, Any]) -> bytes:
    """One message as the packet both ends send (compact JSON; odd values as text)."""
    return json.dumps(msg, separators=(",", ":"), default=str).encode()


def _message(data: bytes) -> dict[str, Any] | None:
    """The message in a received packet, or None for one that is not a JSON object (a
    malformed packet is skipped, never fatal: the link carries keys and status only)."""
    try:
        msg = json.loads(data)
    except ValueError:
        return None
    return msg if isinstance(msg, dict) else None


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
            msg = _message(data)
            if msg is not None:
                out.append(msg)

    def send(self, msg: dict[str, Any]) -> bool:
        """Send without blocking; False if it did not fit (or the console is gone)."""
        if self.gone:
            return False
        try:
            self.sock.send(_packet(msg))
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
            self.sock.send(_packet(msg))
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
            msg = _message(data)
            if msg is not None:
                out.append(msg)
            self.sock.settimeout(0)
        return out

    def send(self, msg: dict[str, Any]) -> None:
        if self.gone:
            return
        try:
            self.sock.settimeout(1.0)
            self.sock.send(_packet(msg))
        except OSError:
            self.gone = True

    def close(self) -> None:
        self.sock.close()
