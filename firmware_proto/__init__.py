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
from firmware_proto.schema import SCHEMA_HASH, SCHEMA_HASH_1_0, SCHEMA_HASHES, minor_of_hash

__all__ = [
    "MAX_ENCODED", "MAX_PAYLOAD", "MTU", "SCHEMA_HASH", "SCHEMA_HASHES", "SCHEMA_HASH_1_0",
    "DecoderCounters", "Frame", "FrameDecoder", "FrameError", "PayloadError", "ProtocolError",
    "VersionMismatchError", "crc32c", "decode_frame", "encode", "minor_of_hash",
]
