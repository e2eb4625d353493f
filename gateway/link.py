"""Links: a byte transport plus the frame codec, opened by URL.

Every device is opened through :func:`serial.serial_for_url`: a real port
(``/dev/ttyACM0``), ``loop://``, ``socket://host:port``, a pty path, or ``hilsim://``
(registered by the ``fourphase.url_handlers`` entry point group, so that this package
never imports :mod:`hil`).
"""

from __future__ import annotations

import contextlib
import importlib
import threading
import time
import urllib.parse
from collections.abc import Callable
from importlib.metadata import entry_points
from typing import Any

import serial

from firmware_proto import Frame, FrameDecoder, encode
from firmware_proto.expander import StateExpander
from firmware_proto.messages import PROTO_MINOR, GetState, Message
from gateway.exceptions import LinkBusyError, LinkClosedError, LinkError, SessionStopped

DEFAULT_BAUD = 1_000_000
_registered = False


def register_url_handlers() -> None:
    """Append every package of the ``fourphase.url_handlers`` group to pyserial's list."""
    global _registered
    if _registered:
        return
    for ep in entry_points(group="fourphase.url_handlers"):
        module = importlib.import_module(ep.value)
        register = getattr(module, "register", None)
        if callable(register):
            register()
        elif ep.value not in serial.protocol_handler_packages:
            serial.protocol_handler_packages.append(ep.value)
    _registered = True


def open_port(url: str, baudrate: int = DEFAULT_BAUD, timeout: float = 0.05, *,
              exclusive: bool = True) -> Any:
    """Open ``url`` with pyserial, turning its errors into one clear :class:`LinkError`.

    Serial ports are opened ``exclusive`` (pyserial's ``flock``): one writer per robot.  A
    port another program holds raises :class:`LinkBusyError` naming it, and that program
    is left alone.  (A CAN bus is shared by nature; sessions keep writers apart there.)
    """
    if url.startswith("can://"):
        from gateway.can_link import open_can_port

        return open_can_port(url, timeout)
    if url.startswith("socket://"):
        _check_socket_url(url)
    register_url_handlers()
    try:
        return serial.serial_for_url(url, baudrate=baudrate, timeout=timeout,
                                     write_timeout=1.0, exclusive=exclusive or None)
    except (serial.SerialException, ValueError, OSError) as exc:
        text = str(exc)
        if "exclusively lock" in text or "already running" in text:
            raise LinkBusyError(
                f"{url} is in use by another program (another fourphase gateway?): one "
                "writer per robot; stop the other one first. It was left alone.") from exc
        if "Inappropriate ioctl" in text:
            text += " (not a serial port: a regular file?)"
        raise LinkError(f"cannot open device {url!r}: {text}") from exc


def _check_socket_url(url: str) -> None:
    """pyserial's own complaints about a malformed ``socket://`` URL name no part of it."""
    parts = urllib.parse.urlsplit(url)
    try:
        port = parts.port
    except ValueError:
        port = None
    if not parts.hostname or port is None or not 1 <= port <= 65535:
        raise LinkError(f"cannot open device {url!r}: want socket://HOST:PORT with PORT "
                        "within 1..65535")


class SerialLink:
    """Frames over a pyserial port: :meth:`send` a message, :meth:`receive` frames.

    The link numbers the frames it sends (one u16 ``seq`` counter) and stamps them with
    the current ``session``.  It keeps a :class:`~firmware_proto.FrameDecoder` whose
    counters say what arrived corrupt.
    """

    def __init__(self, port: Any, url: str = "", baudrate: int = DEFAULT_BAUD) -> None:
        self.port = port
        self.url = url or str(getattr(port, "portstr", ""))
        self.baudrate = baudrate
        self.decoder = FrameDecoder()
        self.session = 0
        self.tx_seq = 0
        self.bytes_tx = 0
        #: set to a list to keep every raw chunk read, as ``(time.monotonic_ns(), bytes)``
        self.rx_log: list[tuple[int, bytes]] | None = None
        #: set to a list to keep every frame written, as ``(time.monotonic_ns(), bytes)``
        self.tx_log: list[tuple[int, bytes]] | None = None
        #: checked while waiting for an answer; True ends the wait with SessionStopped
        self.should_abort: Callable[[], bool] | None = None
        self._send_lock = threading.Lock()  # an e-stop may come from the operator's thread
        self._pending: list[Frame] = []
        self.proto_minor = PROTO_MINOR  #: the version HELLO asks for (1: compact STATE, 0: full)
        self.states = StateExpander()  #: turns STATE_COMPACT (1.1) into State; see its counters

    @classmethod
    def open(cls, url: str, baudrate: int = DEFAULT_BAUD, timeout: float = 0.05, *,
             exclusive: bool = True) -> SerialLink:
        return cls(open_port(url, baudrate, timeout, exclusive=exclusive), url, baudrate)

    def send(self, msg: Message, session: int | None = None) -> int:
        """Encode and write one message; returns the header seq it was sent with.

        Safe to call from two threads (the loop and an operator's e-stop).
        """
        with self._send_lock:
            seq = self.tx_seq
            sess = self.session if session is None else session
            # A leading delimiter flushes whatever line noise the receiver holds, so that
            # noise can cost at most itself, never the next frame (spec.md 2).
            frame = b"\x00" + encode(msg, sess, seq)
            self.tx_seq = (seq + 1) & 0xFFFF
            self.states.sent(Frame(sess, seq, msg))
            try:
                self.port.write(frame)
            except (serial.SerialException, OSError, ValueError) as exc:
                raise LinkClosedError(f"{self.url}: write failed: {exc}") from exc
            self.bytes_tx += len(frame)
            if self.tx_log is not None:
                self.tx_log.append((time.monotonic_ns(), frame))
        return seq

    def receive(self, timeout: float | None = None) -> list[Frame]:
        """Frames that arrived; waits up to ``timeout`` s (port default if None) for the first."""
        if self._pending:  # frames that arrived behind the answer a request waited for
            frames, self._pending = self._pending, []
            return frames
        port = self.port
        try:
            # (setting it reconfigures the port, which fails like a read on a vanished one)
            if timeout is not None and port.timeout != timeout:
                port.timeout = timeout
            first = port.read(1)
            rest = port.read(port.in_waiting) if first and port.in_waiting else b""
        except (serial.SerialException, OSError, ValueError, TypeError) as exc:
            # pyserial raises TypeError when the fd was closed under it (a vanished port)
            raise LinkClosedError(f"{self.url}: read failed: {exc}") from exc
        data = first + rest
        if not data:
            return []
        if self.rx_log is not None:
            self.rx_log.append((time.monotonic_ns(), data))
        frames = self.states.expand(self.decoder.feed(data))
        if self.states.take_request():  # a compact sample could not be verified
            self.send(GetState())
        return frames

    def wait_for(self, predicate: Any, timeout: float) -> tuple[Frame | None, list[Frame]]:
        """Receive until a frame satisfies ``predicate``; returns it and every frame seen."""
        deadline = time.monotonic() + timeout
        seen: list[Frame] = []
        while True:
            if self.should_abort is not None and self.should_abort():
                raise SessionStopped(f"{self.url}: stopped while waiting for the device")
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None, seen
            frames = self.receive(min(remaining, 0.05))
            for i, frame in enumerate(frames):
                seen.append(frame)
                if predicate(frame):
                    # what came in behind it is the next receive()'s: nothing is dropped
                    self._pending = frames[i + 1:] + self._pending
                    return frame, seen

    def reset_input(self) -> None:
        self._pending = []
        try:
            self.port.reset_input_buffer()
        except (serial.SerialException, OSError) as exc:
            raise LinkClosedError(f"{self.url}: {exc}") from exc
        self.decoder.reset()

    def close(self) -> None:
        with contextlib.suppress(serial.SerialException, OSError):
            self.port.close()

    def __enter__(self) -> SerialLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
