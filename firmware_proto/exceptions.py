"""Errors of :mod:`firmware_proto`. Every one derives from :class:`ProtocolError`."""

from __future__ import annotations


class ProtocolError(Exception):
    """Root of every error raised by the wire-contract package."""


class PayloadError(ProtocolError, ValueError):
    """A message's fields do not fit its wire layout (wrong length, value out of range)."""


class FrameError(ProtocolError, ValueError):
    """A whole frame is malformed: bad COBS, bad CRC, too short, too long, unknown type.

    ``kind`` names the decoder counter it lands in: ``"cobs"``, ``"crc"``, ``"type"``,
    ``"version"`` or ``"oversize"``.
    """

    def __init__(self, message: str, kind: str = "cobs") -> None:
        super().__init__(message)
        self.kind = kind


class VersionMismatchError(ProtocolError):
    """The peer speaks another protocol major version or schema."""
