"""Field packings shared by several messages (spec.md section 4): the valve block, the safe
modes word and the 10-bit A/D block of STATE_COMPACT.

Stdlib only.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import IntEnum

from firmware_proto.crc import crc32c
from firmware_proto.exceptions import PayloadError

N_VALVES = 16
N_ADC = 16
ADC_BITS = 10
ADC_MAX = (1 << ADC_BITS) - 1
ADC10_SIZE = N_ADC * ADC_BITS // 8  #: bytes of the packed A/D block (20)


class ValveMode(IntEnum):
    """Mode of one valve channel (a pair of coils: extend and contract)."""

    LOCK = 0  #: both coils off; the closed-centre valve holds the cylinder
    EXTEND = 1  #: extend coil driven at the channel's duty
    CONTRACT = 2  #: contract coil driven at the channel's duty


@dataclass(frozen=True, slots=True)
class Valve:
    """One channel's commanded or applied output."""

    mode: ValveMode = ValveMode.LOCK
    duty: int = 0  #: percent, 0..100


LOCKED: tuple[Valve, ...] = tuple(Valve() for _ in range(N_VALVES))

# Interned values so that decoding builds no new objects on the hot path.
_VALVES: tuple[tuple[Valve, ...], ...] = tuple(
    tuple(Valve(m, d) for d in range(101)) for m in ValveMode
)


def pack_valves(valves: tuple[Valve, ...]) -> bytes:
    """Pack 16 channels as ``modes u32`` (2 bits each, channel 0 in bits 0-1) + ``duty u8[16]``."""
    if len(valves) != N_VALVES:
        raise PayloadError(f"expected {N_VALVES} valve channels, got {len(valves)}")
    modes = 0
    for i, v in enumerate(valves):
        if not 0 <= v.duty <= 100:
            raise PayloadError(f"channel {i}: duty {v.duty} outside 0..100 %")
        modes |= (int(v.mode) & 0x3) << (2 * i)
    return struct.pack("<I", modes) + bytes(v.duty for v in valves)


#: Valve blocks already unpacked, by their 20 bytes: a stream repeats the same outputs
#: from frame to frame, and one tuple per distinct block lets encoders cache by identity.
_UNPACKED: dict[bytes, tuple[Valve, ...]] = {}
_UNPACKED_LIMIT = 4096


def unpack_valves(data: bytes) -> tuple[Valve, ...]:
    """Inverse of :func:`pack_valves`; ``data`` is exactly 20 bytes.

    Equal blocks give the same (immutable) tuple object.
    """
    key = bytes(data[:20])
    hit = _UNPACKED.get(key)
    if hit is not None:
        return hit
    (modes,) = struct.unpack_from("<I", data)
    table = _VALVES
    try:
        out = tuple(
            [table[(modes >> (2 * i)) & 0x3][data[4 + i]] for i in range(N_VALVES)]
        )
    except IndexError:
        for i in range(N_VALVES):
            if (modes >> (2 * i)) & 0x3 > 2:
                raise PayloadError(
                    f"channel {i}: valve mode {(modes >> (2 * i)) & 3} is not lock/extend/contract"
                ) from None
            if data[4 + i] > 100:
                raise PayloadError(f"channel {i}: duty {data[4 + i]} outside 0..100 %") from None
        raise
    if len(_UNPACKED) >= _UNPACKED_LIMIT:
        _UNPACKED.clear()
    _UNPACKED[key] = out
    return out


def valve_digest(valves: tuple[Valve, ...]) -> int:
    """STATE_COMPACT's ``digest``: the low 16 bits of the CRC-32C of the packed valve block."""
    return crc32c(pack_valves(valves)) & 0xFFFF


def safe_valves(modes: tuple[ValveMode, ...]) -> tuple[Valve, ...]:
    """The outputs a device drives in its safe modes: duty 100 for a non-LOCK mode, else 0."""
    return tuple(_VALVES[m][0 if m == ValveMode.LOCK else 100] for m in modes)


def pack_safe_modes(modes: tuple[ValveMode, ...]) -> int:
    if len(modes) != N_VALVES:
        raise PayloadError(f"expected {N_VALVES} safe modes, got {len(modes)}")
    word = 0
    for i, m in enumerate(modes):
        word |= (int(m) & 0x3) << (2 * i)
    return word


def unpack_safe_modes(word: int) -> tuple[ValveMode, ...]:
    out = []
    for i in range(N_VALVES):
        m = (word >> (2 * i)) & 0x3
        if m > 2:
            raise PayloadError(f"channel {i}: safe mode {m} is not lock/extend/contract")
        out.append(ValveMode(m))
    return tuple(out)


def pack_adc10(adc: tuple[int, ...]) -> bytes:
    """16 counts of 10 bits, channel k in bits 10k..10k+9 of a little-endian 160-bit field."""
    if len(adc) != N_ADC:
        raise PayloadError(f"expected {N_ADC} A/D values, got {len(adc)}")
    word = 0
    for k, v in enumerate(adc):
        if not 0 <= v <= ADC_MAX:
            raise PayloadError(f"A/D channel {k}: {v} does not fit {ADC_BITS} bits")
        word |= v << (ADC_BITS * k)
    return word.to_bytes(ADC10_SIZE, "little")


def unpack_adc10(data: bytes) -> tuple[int, ...]:
    """Inverse of :func:`pack_adc10`; ``data`` is exactly 20 bytes."""
    word = int.from_bytes(data[:ADC10_SIZE], "little")
    return tuple((word >> (ADC_BITS * k)) & ADC_MAX for k in range(N_ADC))
