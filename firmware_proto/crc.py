"""CRC-32C (Castagnoli): reflected poly 0x82F63B78, init and xorout 0xFFFFFFFF.

Check value: ``crc32c(b"123456789") == 0xE3069283``.
"""

from __future__ import annotations

import sys

POLY = 0x82F63B78


def _make_table() -> tuple[int, ...]:
    table = []
    for n in range(256):
        c = n
        for _ in range(8):
            c = (c >> 1) ^ POLY if c & 1 else c >> 1
        table.append(c)
    return tuple(table)


TABLE = _make_table()


def _make_table16(t: tuple[int, ...]) -> tuple[int, ...]:
    # Two byte steps at once: the CRC register after feeding the 16-bit word i.
    return tuple(t[(t[i & 0xFF] ^ (i >> 8)) & 0xFF] ^ (t[i & 0xFF] >> 8) for i in range(65536))


TABLE16 = _make_table16(TABLE)
# Four bytes per step: the register after the low half-word of a 32-bit word and 16 more
# zero bits.  The high half-word is then exactly TABLE16 (zeros move it down untouched).
_LITTLE = sys.byteorder == "little"  # the word-wise path reads native 32-bit words
TABLE32_LO = tuple(TABLE16[t & 0xFFFF] ^ (t >> 16) for t in TABLE16)


def crc32c_bytewise(data: bytes, crc: int = 0) -> int:
    """Reference implementation, one table step per byte (the C firmware's algorithm)."""
    c = crc ^ 0xFFFFFFFF
    t = TABLE
    for b in data:
        c = t[(c ^ b) & 0xFF] ^ (c >> 8)
    return c ^ 0xFFFFFFFF


def crc32c(data: bytes, crc: int = 0) -> int:
    """CRC-32C of ``data``; pass a previous result as ``crc`` to continue it.

    Consumes four bytes per step through two 65536-entry tables (about four times the
    speed of :func:`crc32c_bytewise` in CPython, same result).
    """
    if not _LITTLE:
        return crc32c_bytewise(data, crc)
    c = crc ^ 0xFFFFFFFF
    n = len(data)
    lo, hi = TABLE32_LO, TABLE16
    whole = n & ~3
    if whole:
        for w in memoryview(data[:whole]).cast("I"):
            x = c ^ w
            c = lo[x & 0xFFFF] ^ hi[x >> 16]
    t = TABLE
    for b in data[whole:]:
        c = t[(c ^ b) & 0xFF] ^ (c >> 8)
    return c ^ 0xFFFFFFFF
