"""Consistent Overhead Byte Stuffing (Cheshire & Baker, 1999), without the trailing 0x00.

The encoder is the classic one: a run of 254 non-zero bytes closes its block with
code 0xFF and always opens a new block, so 254 non-zero bytes encode as
``FF <254 bytes> 01``.  The C firmware uses the same algorithm (spec.md §Framing).
"""

from __future__ import annotations

from firmware_proto.exceptions import FrameError


def max_encoded_len(n: int) -> int:
    """Worst-case COBS length of ``n`` bytes (delimiter not included)."""
    return n + n // 254 + 1


def cobs_encode(data: bytes) -> bytes:
    """Encode ``data`` so the result holds no 0x00 byte."""
    out = bytearray(b"\x00")
    code_at = 0
    code = 1
    for b in data:
        if b == 0:
            out[code_at] = code
            code_at = len(out)
            out.append(0)
            code = 1
        else:
            out.append(b)
            code += 1
            if code == 0xFF:
                out[code_at] = code
                code_at = len(out)
                out.append(0)
                code = 1
    out[code_at] = code
    return bytes(out)


def cobs_decode(data: bytes) -> bytes:
    """Inverse of :func:`cobs_encode`; raises :class:`FrameError` on malformed input."""
    n = len(data)
    if n == 0:
        raise FrameError("COBS: empty block")
    if 0 in data:
        raise FrameError(f"COBS: zero byte at offset {data.index(0)}")
    # Fast path (every frame within the MTU): without a 0xFF code no code byte is dropped,
    # so the output is the input shifted by one with a zero where each later code stood.
    i = data[0]
    if i == 0xFF:
        return _cobs_decode_general(data)
    fast = bytearray(data[1:])
    while i < n:
        code = data[i]
        if code == 0xFF:
            break
        fast[i - 1] = 0
        i += code
    else:
        if i != n:
            raise FrameError("COBS: the last block runs past the end of the frame")
        return bytes(fast)
    return _cobs_decode_general(data)


def _cobs_decode_general(data: bytes) -> bytes:
    n = len(data)
    out = bytearray()
    i = 0
    while i < n:
        code = data[i]
        if code == 0:
            raise FrameError(f"COBS: zero byte at offset {i}")
        end = i + code
        if end > n:
            raise FrameError(f"COBS: block at offset {i} runs past the end of the frame")
        block = data[i + 1 : end]
        if 0 in block:
            raise FrameError(f"COBS: zero byte inside the block at offset {i}")
        out += block
        i = end
        if code != 0xFF and i < n:
            out.append(0)
    return bytes(out)
