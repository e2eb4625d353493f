"""fourphase wire contract: messages, framing and the schema hash. Stdlib only."""

from __future__ import annotations

from firmware_proto.codec import (
    MAX_ENCODED,
    MAX_PAYLOAD,
    MTU,
    DecoderCounters,
    Frame,
    FrameDecoder,
    decode_frame,
    encode,
)
from firmware_proto.crc import crc32c
from firmware_proto.exceptions import (
    FrameError,
    PayloadError,
    ProtocolError,
    VersionMismatchError,
)
from firmware_proto.messages import *  # noqa: F403
from firmware_proto.messages import SCHEMA_TEXT

SCHEMA_HASH = crc32c(SCHEMA_TEXT.encode("ascii"))
"""CRC-32C of :data:`SCHEMA_TEXT`; HELLO and CAPS carry it, the C firmware has it frozen."""

__all__ = [
    "MAX_ENCODED", "MAX_PAYLOAD", "MTU", "SCHEMA_HASH", "DecoderCounters", "Frame",
    "FrameDecoder", "FrameError", "PayloadError", "ProtocolError", "VersionMismatchError",
    "crc32c", "decode_frame", "encode",
]
