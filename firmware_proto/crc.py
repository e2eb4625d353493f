"""CRC-32C (Castagnoli): reflected poly 0x82F63B78, init and xorout 0xFFFFFFFF.

Check value: ``crc32c(b"123456789") == 0xE3069283``.
"""

from __future__ import annotations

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


def crc32c_bytewise(data: bytes, crc: int = 0) -> int:
    """Reference implementation, one table step per byte (the C firmware's algorithm)."""
    c = crc ^ 0xFFFFFFFF
    t = TABLE
    for b in data:
        c = t[(c ^ b) & 0xFF] ^ (c >> 8)
    return c ^ 0xFFFFFFFF


def crc32c(data: bytes, crc: int = 0) -> int:
    """CRC-32C of ``data``; pass a previous result as ``crc`` to continue it.

    Consumes two bytes per step through a 65536-entry table (about twice the speed of
    :func:`crc32c_bytewise` in CPython, same result).
    """
    c = crc ^ 0xFFFFFFFF
    n = len(data)
    t16 = TABLE16
    if n >= 2:
        for w in memoryview(data[: n & ~1]).cast("H"):
            c = t16[(c ^ w) & 0xFFFF] ^ (c >> 16)
    if n & 1:
        c = TABLE[(c ^ data[-1]) & 0xFF] ^ (c >> 8)
    return c ^ 0xFFFFFFFF
