"""The host side of the wire contract's request/response part: handshake, CONFIG, ARM.

:class:`DeviceClient` wraps a :class:`~gateway.link.SerialLink` with the requests of
``firmware_proto/spec.md`` and turns every refusal into a clear exception.  The
real-time loop (:mod:`gateway.runner`) uses it to bring a device up and then streams
STATE/CMD itself.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

from firmware_proto import SCHEMA_HASHES, Frame
from firmware_proto.messages import (
    PROTO_MAJOR,
    PROTO_MINOR,
    Ack,
    Arm,
    Caps,
    Config,
    Counters,
    Disarm,
    Error,
    ErrorCode,
    Estop,
    GetCounters,
    Hello,
    Message,
    MsgType,
    Ping,
    Pong,
)
from gateway.exceptions import (
    DeviceRefusedError,
    DeviceResetError,
    HandshakeError,
    VersionMismatchError,
)
from gateway.link import SerialLink


class _VersionRefused(VersionMismatchError):
    """The device refused HELLO's version (so a lower one may be tried)."""


def error_name(code: int) -> str:
    """``ErrorCode`` name of a device error code, or the number if it is not one we know."""
    try:
        return ErrorCode(code).name
    except ValueError:
        return f"error {code}"


@dataclass(frozen=True)
class ClockSample:
    """One PING/PONG exchange: round trip and device-minus-host clock offset, µs."""

    rtt_us: int
    offset_us: float


class DeviceClient:
    """Requests to one device over one link."""

    def __init__(self, link: SerialLink, *, timeout: float = 1.0) -> None:
        self.link = link
        self.timeout = timeout
        self.caps: Caps | None = None
        self.boot_count: int | None = None
        #: called with every frame that arrived while waiting for an answer and was not it
        #: (the STATEs streamed meanwhile, for the recorder)
        self.on_other_frame: Callable[[Frame], None] | None = None

    # ------------------------------------------------------------------ helpers
    def _wait(self, predicate: Callable[[Frame], bool], timeout: float) -> Frame | None:
        frame, seen = self.link.wait_for(predicate, timeout)
        hook = self.on_other_frame
        if hook is not None:
            for f in seen:
                if f is not frame:
                    hook(f)
        return frame

    def _request(self, msg: Message, answer: type[Message], timeout: float | None = None
                 ) -> Frame:
        timeout = self.timeout if timeout is None else timeout
        seq = self.link.send(msg)
        session = self.link.session

        def matches(f: Frame) -> bool:
            if f.session not in (session, 0) and not isinstance(f.msg, Pong):
                return False  # another session's answer is not ours (0: a device that lost it)
            if isinstance(f.msg, Error) and f.msg.ref_type == int(msg.TYPE):
                return True
            if isinstance(f.msg, Ack):
                return f.msg.ref_type == int(msg.TYPE) and f.msg.ref_seq == seq
            return isinstance(f.msg, answer)

        frame = self._wait(matches, timeout)
        if frame is None:
            raise DeviceRefusedError(
                f"{self.link.url}: no answer to {msg.TYPE.name} within {timeout:.1f} s")
        if isinstance(frame.msg, Error):
            raise DeviceRefusedError(
                f"device refused {msg.TYPE.name}: {error_name(frame.msg.code)}: "
                f"{frame.msg.text}", frame.msg.code)
        if isinstance(frame.msg, Ack) and frame.msg.status != 0:
            raise DeviceRefusedError(f"device refused {msg.TYPE.name} (ACK status "
                                     f"{frame.msg.status})")
        return frame

    # ------------------------------------------------------------------ requests
    def hello(self, session: int, *, proto_major: int = PROTO_MAJOR,
              schema_hash: int | None = None, minor: int | None = None) -> Caps:
        """Open ``session``: HELLO, wait for CAPS, check versions. Raises on any refusal.

        The host asks for protocol 1.``minor`` (default: the link's ``proto_minor``; 1.1
        streams STATE_COMPACT, 1.0 full STATE only).  A device that refuses that version
        (a 1.0 firmware) is asked again in 1.0, unless a version or hash was forced.
        """
        if not 1 <= session <= 0xFFFF:
            raise HandshakeError(f"session must be 1..65535, got {session}")
        want = self.link.proto_minor if minor is None else minor
        try:
            return self._hello(session, proto_major, want, schema_hash)
        except _VersionRefused:
            if want == 0 or schema_hash is not None or proto_major != PROTO_MAJOR:
                raise
            return self._hello(session, proto_major, 0, None)

    def _hello(self, session: int, proto_major: int, minor: int,
               schema_hash: int | None) -> Caps:
        asked = SCHEMA_HASHES.get(minor, 0) if schema_hash is None else schema_hash
        self.link.session = session
        self.link.send(Hello(proto_major, minor, session, asked), session=session)

        def answer(f: Frame) -> bool:
            return isinstance(f.msg, Caps) or (
                isinstance(f.msg, Error) and f.msg.ref_type == int(MsgType.HELLO))

        frame = self._wait(answer, self.timeout)
        if frame is None:
            raise HandshakeError(f"{self.link.url}: no CAPS within {self.timeout:.1f} s "
                                 "(is a fourphase device on this port, at this baud rate?)")
        if isinstance(frame.msg, Error):
            text = f"device refused HELLO: {error_name(frame.msg.code)}: {frame.msg.text}"
            if frame.msg.code in (ErrorCode.VERSION_MISMATCH, ErrorCode.SCHEMA_MISMATCH):
                raise _VersionRefused(text)
            raise HandshakeError(text)
        caps = frame.msg
        assert isinstance(caps, Caps)
        if caps.proto_major != PROTO_MAJOR:
            raise VersionMismatchError(
                f"device speaks protocol {caps.proto_major}.{caps.proto_minor}, host speaks "
                f"{PROTO_MAJOR}.0 and {PROTO_MAJOR}.{PROTO_MINOR}: update the firmware or the "
                "gateway")
        if caps.schema_hash != asked:
            raise VersionMismatchError(
                f"device schema 0x{caps.schema_hash:08X} differs from host schema "
                f"0x{asked:08X}: firmware and gateway were built from different specs")
        if frame.session != session:
            raise HandshakeError(f"CAPS for session {frame.session}, asked for {session}")
        if self.boot_count is not None and caps.boot_count != self.boot_count:
            self.caps = caps
            self.boot_count = caps.boot_count
            raise DeviceResetError(
                f"device rebooted (boot count now {caps.boot_count}, reset cause "
                f"0x{caps.reset_cause:02X}); it is SAFE and must be re-armed")
        self.caps = caps
        self.boot_count = caps.boot_count
        return caps

    def configure(self, config: Config) -> None:
        self._request(config, Ack)

    def arm(self, timeout: float | None = None) -> None:
        self._request(Arm(), Ack, timeout)

    def disarm(self, timeout: float | None = None) -> None:
        self._request(Disarm(), Ack, timeout)

    def estop(self, timeout: float | None = None) -> None:
        self._request(Estop(), Ack, timeout)

    def counters(self, timeout: float | None = None) -> Counters:
        msg = self._request(GetCounters(), Counters, timeout).msg
        assert isinstance(msg, Counters)
        return msg

    def ping(self) -> ClockSample:
        h0 = time.monotonic_ns() // 1000
        frame = self._request(Ping(h0), Pong)
        h1 = time.monotonic_ns() // 1000
        pong = frame.msg
        assert isinstance(pong, Pong)
        rtt = (h1 - h0) - (pong.device_tx_us - pong.device_rx_us)
        offset = ((pong.device_rx_us - h0) + (pong.device_tx_us - h1)) / 2
        return ClockSample(rtt, offset)
