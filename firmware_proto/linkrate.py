"""The highest sample rate a serial link carries (spec.md 6, "Link budget"). Stdlib only.

A device reports it in CAPS ``max_rate_hz`` and refuses a CONFIG above it.  Both
directions of the (full-duplex) line must carry the session's traffic with room to
spare: device to host the STATE stream, host to device one CMD per sample, each using
at most ``LINK_SHARE_PCT`` per cent of the line's byte rate (bits/s divided by 10 for
8N1); the rest is room for replies (ACK, PONG, ERROR) and requests (PING).
"""

from __future__ import annotations

LINK_SHARE_PCT = 90  #: per cent of a direction's byte rate the sample stream may use
FULL_EVERY = 256  #: a 1.1 device sends every sample whose sample_seq is a multiple in full
COMPACT_MIN_RATE_HZ = 16  #: below this rate a 1.1 device sends every sample in full

#: Bytes on the wire per frame (COBS adds one byte below 254, plus the 0x00 delimiter).
STATE_FRAME_BYTES = 6 + 78 + 4 + 1 + 1  # 90
COMPACT_FRAME_BYTES = 6 + 33 + 4 + 1 + 1  # 45
CMD_FRAME_BYTES = 1 + 6 + 24 + 4 + 1 + 1  # 37, with the host's leading delimiter


def stream_bytes_per_256(minor: int) -> int:
    """Device-to-host bytes per 256 samples of a session of protocol 1.``minor``."""
    if minor >= 1:
        return (FULL_EVERY - 1) * COMPACT_FRAME_BYTES + STATE_FRAME_BYTES
    return FULL_EVERY * STATE_FRAME_BYTES


def link_max_rate_hz(bits_per_s: int, minor: int, scan_max_hz: int) -> int:
    """The highest rate a line of ``bits_per_s`` carries for a 1.``minor`` session.

    ``scan_max_hz`` is the device's own limit (its A/D scan); the result never exceeds it.
    Integer arithmetic, so that the C firmware (``fp_link_max_rate``) computes the same.
    """
    state = LINK_SHARE_PCT * bits_per_s * 256 // (1000 * stream_bytes_per_256(minor))
    cmd = LINK_SHARE_PCT * bits_per_s // (1000 * CMD_FRAME_BYTES)
    return max(0, min(scan_max_hz, state, cmd, 0xFFFF))
