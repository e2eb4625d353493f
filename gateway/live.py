"""The live view: a session's channels served to Foxglove over its WebSocket protocol.

``fourphase run --live [HOST:PORT]`` serves every JSON channel of the session file
(``/state``, ``/cmd``, ``/observation``, ``/timing``, ``/events``, ``/counters``,
``/summary``) under the same topic names, with the same JSON Schemas
(:data:`gateway.schemas.SCHEMAS`) and the same log times (ns since the session started),
so a Foxglove layout made on a recording works on a live session and back.  The raw link
bytes (``/link/rx``, ``/link/tx``) are left out: they have no schema a panel can show,
and they stay in the file.

The server is the ``foxglove-sdk`` package's (a Rust WebSocket server on its own threads).
It runs in the recorder's child process (:mod:`gateway.record_worker`), which already gets
every record over a pipe, so the real-time loop pays nothing more for it.  It binds to
loopback (``127.0.0.1:8765``) unless the user names another address, and it is read-only:
it advertises no capability (no publishing, services or parameters), so a client can watch
the robot but never command it.  A client that cannot keep up loses its oldest messages
(the SDK's per-client backlog); neither the recording nor the loop waits for it.
"""

from __future__ import annotations

import contextlib
import errno
import ipaddress
import json
import socket
from typing import Any

from gateway.exceptions import GatewayError
from gateway.schemas import SCHEMAS, TOPICS

__all__ = ["DEFAULT_HOST", "DEFAULT_PORT", "LIVE_TOPICS", "LiveView", "LiveViewError",
           "check_live_address", "format_address", "is_loopback", "live_address",
           "parse_live_address"]

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765
#: the topics served live: every JSON channel of the session file (not the raw link bytes)
LIVE_TOPICS: tuple[str, ...] = tuple(TOPICS)


class LiveViewError(GatewayError):
    """The live view cannot be served: a bad HOST:PORT, an address in use, no such host."""


def parse_live_address(text: str) -> tuple[str, int]:
    """``HOST:PORT``, ``[IPv6]:PORT``, ``PORT`` (on loopback) or ``HOST`` (port 8765).

    Port 0 asks the system for a free port.  Raises :class:`LiveViewError` for anything else.
    """
    text = text.strip()
    if not text:
        raise LiveViewError("--live: empty address; give HOST:PORT, e.g. 127.0.0.1:8765")
    host, port_text = text, ""
    if text.startswith("["):
        end = text.find("]")
        if end < 0 or (end + 1 < len(text) and text[end + 1] != ":"):
            raise LiveViewError(f"--live {text!r}: write an IPv6 address as [ADDRESS]:PORT")
        host, port_text = text[1:end], text[end + 2:]
    elif text.isdigit():
        host, port_text = DEFAULT_HOST, text
    elif text.count(":") == 1:
        host, port_text = text.split(":")
    elif text.count(":") > 1:
        raise LiveViewError(f"--live {text!r}: write an IPv6 address as [ADDRESS]:PORT")
    if not host:
        raise LiveViewError(f"--live {text!r}: no host before the port; give HOST:PORT")
    if port_text == "":
        return host, DEFAULT_PORT
    if not port_text.isdigit() or not 0 <= int(port_text) <= 65535:
        raise LiveViewError(f"--live {text!r}: the port must be a number within 0..65535")
    return host, int(port_text)


def format_address(host: str, port: int) -> str:
    return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"


def is_loopback(host: str) -> bool:
    """True if ``host`` names this machine only (127.0.0.0/8, ::1, localhost)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def live_address(text: str) -> tuple[str, int]:
    """:func:`parse_live_address` then :func:`check_live_address`: the ``--live`` value."""
    host, port = parse_live_address(text)
    check_live_address(host, port)
    return host, port


def check_live_address(host: str, port: int) -> None:
    """Refuse an address the live view could not listen on, before anything is created.

    Binds a listening socket to it and closes it again.  Raises :class:`LiveViewError`:
    no such host, not an address of this machine, or in use (another ``--live`` session?).
    """
    what = format_address(host, port)
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except (socket.gaierror, UnicodeError) as exc:
        raise LiveViewError(f"--live {what}: no such host ({exc})") from None
    family, _, _, _, addr = infos[0]
    sock = socket.socket(family, socket.SOCK_STREAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the server does
        sock.bind(addr)
        sock.listen(1)
    except OSError as exc:
        if exc.errno == errno.EADDRINUSE:
            raise LiveViewError(f"--live {what}: the address is in use (another fourphase "
                                "run --live?); choose another port with --live HOST:PORT"
                                ) from None
        if exc.errno == errno.EADDRNOTAVAIL:
            raise LiveViewError(f"--live {what}: not an address of this machine") from None
        raise LiveViewError(f"--live {what}: cannot listen there: {exc.strerror}") from None
    finally:
        sock.close()


class LiveView:
    """A Foxglove WebSocket server with one channel per :data:`LIVE_TOPICS` topic.

    Parameters
    ----------
    host, port
        Where to listen (port 0: a free port, see :attr:`port`).
    name
        The server's name, shown by Foxglove.
    """

    def __init__(self, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, *,
                 name: str = "fourphase") -> None:
        try:
            import foxglove
        except ImportError as exc:
            raise LiveViewError(f"the live view needs the foxglove-sdk package ({exc}); "
                                "install it: pip install foxglove-sdk") from None
        with contextlib.suppress(Exception):
            foxglove.set_log_level("ERROR")  # its per-client notices would flood the terminal
        self.host = host
        self._context = foxglove.Context()
        try:
            self._server = foxglove.start_server(name=name, host=host, port=port,
                                                 context=self._context)
        except RuntimeError as exc:
            text = str(exc).removeprefix("FoxgloveError: ")
            raise LiveViewError(f"live view: cannot listen on {format_address(host, port)}: "
                                f"{text}") from None
        self.port: int = self._server.port
        self._channels: dict[str, Any] = {
            topic: foxglove.Channel(topic, schema=SCHEMAS[schema], context=self._context)
            for topic, schema in TOPICS.items()}
        self.topics = frozenset(self._channels)  #: the topics served
        self.messages = 0  #: messages handed to the server
        self.closed = False

    @property
    def address(self) -> str:
        return format_address(self.host, self.port)

    @property
    def url(self) -> str:
        """The ``ws://`` URL to open in Foxglove (Open connection → Foxglove WebSocket)."""
        return f"ws://{self.address}"

    def write(self, topic: str, log_ns: int, payload: bytes | dict[str, Any]) -> None:
        """Serve one message (its JSON, as recorded) on ``topic`` at log time ``log_ns``.

        Topics that are not served live (the raw link bytes) are ignored.  Never blocks: a
        client that is behind loses its oldest messages.
        """
        channel = self._channels.get(topic)
        if channel is None or self.closed:
            return
        data = payload if isinstance(payload, bytes) else json.dumps(
            payload, separators=(",", ":")).encode()
        channel.log(data, log_time=log_ns)
        self.messages += 1

    def close(self) -> None:
        """Stop listening; connected clients are disconnected."""
        if self.closed:
            return
        self.closed = True
        for channel in self._channels.values():
            with contextlib.suppress(Exception):
                channel.close()
        self._server.stop()
