"""The plant socket's records and the mapping between them and :class:`~hil.plant.Plant`.

Sans-I/O: packing, unpacking and the pure conversions.  The wire format is documented in
``hil/simavr/README.md``; the C side is ``fp_simavr.c``.

Per millisecond of AVR time the harness sends one OUT record and the plant answers one
IN record:

- OUT (72 bytes): ``u64 t_us`` (AVR time at the end of the millisecond), then
  ``u16 on_us[32]``: the on-time of each coil in that millisecond, the 16 extend coils
  (channel 0..15) first, then the 16 contract coils.
- IN (34 bytes): ``u16 adc_mv[16]`` (0..5000 mV at each A/D input), then ``u16 di``
  (bit i = digital input i closed).
"""

from __future__ import annotations

import struct
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

from hil.exceptions import SimavrError
from hil.plant import N_ADC, N_CHANNELS, N_DI

N_COILS = 2 * N_CHANNELS
OUT_RECORD = struct.Struct("<Q32H")
IN_RECORD = struct.Struct("<16HH")
ADC_FULL_SCALE = 1024  #: counts per VREF (10-bit A/D, V = counts * VREF / 1024)
VREF_MV = 5000


@dataclass(frozen=True, slots=True)
class CoilRecord:
    """One millisecond of coil activity.

    ``extend_us`` and ``contract_us`` hold 16 on-times each (µs, 0..1000), channel 0 first.
    """

    t_us: int
    extend_us: tuple[int, ...]
    contract_us: tuple[int, ...]


def unpack_out(data: bytes) -> CoilRecord:
    """Decode one OUT record (exactly :data:`OUT_RECORD` ``.size`` bytes)."""
    if len(data) != OUT_RECORD.size:
        raise SimavrError(f"OUT record of {len(data)} bytes, expected {OUT_RECORD.size}")
    v = OUT_RECORD.unpack(data)
    return CoilRecord(v[0], tuple(v[1 : 1 + N_CHANNELS]), tuple(v[1 + N_CHANNELS :]))


def pack_out(rec: CoilRecord) -> bytes:
    """Encode one OUT record (the harness's side; used by tests)."""
    return OUT_RECORD.pack(rec.t_us, *rec.extend_us, *rec.contract_us)


def counts_to_mv(counts: int) -> int:
    """Millivolts at an A/D input that make a 10-bit A/D read ``counts``.

    The smallest voltage of the count's step (rounded up to a whole mV), so that
    ``mv_to_counts(counts_to_mv(c)) == c`` for every count 0..1023.
    """
    if not 0 <= counts < ADC_FULL_SCALE:
        raise SimavrError(f"A/D count {counts} outside 0..{ADC_FULL_SCALE - 1}")
    return -(-counts * VREF_MV // ADC_FULL_SCALE)


def mv_to_counts(mv: int) -> int:
    """What the A/D reads at ``mv`` millivolts (the harness's conversion)."""
    return min(ADC_FULL_SCALE - 1, max(0, mv) * ADC_FULL_SCALE // VREF_MV)


def pack_in(adc: Sequence[int], di: int) -> bytes:
    """Encode one IN record from raw A/D counts (16) and the 12 digital-input bits."""
    if len(adc) != N_ADC:
        raise SimavrError(f"expected {N_ADC} A/D values, got {len(adc)}")
    if not 0 <= di < (1 << N_DI):
        raise SimavrError(f"digital inputs {di:#x} do not fit in {N_DI} bits")
    return IN_RECORD.pack(*(counts_to_mv(c) for c in adc), di)


def unpack_in(data: bytes) -> tuple[tuple[int, ...], int]:
    """Decode one IN record to (16 millivolt values, di bits)."""
    if len(data) != IN_RECORD.size:
        raise SimavrError(f"IN record of {len(data)} bytes, expected {IN_RECORD.size}")
    v = IN_RECORD.unpack(data)
    return tuple(v[:N_ADC]), v[N_ADC]


class DriveAverager:
    """Coil on-times → Plant drive, averaged over the last ``window_ms`` milliseconds.

    ``drive[ch] = (extend_on - contract_on) / 1000`` per millisecond (+d extend, -d
    contract, 0 lock).  With ``window_ms`` equal to the PWM period the average is the duty
    cycle itself (a sliding window over one whole period); ``window_ms=1`` passes the raw
    per-millisecond drive, which is what a physical plant model integrates.
    """

    def __init__(self, window_ms: int = 1) -> None:
        if window_ms < 1:
            raise SimavrError(f"drive window must be >= 1 ms, got {window_ms}")
        self._window: deque[tuple[float, ...]] = deque(maxlen=window_ms)
        self._sum = [0.0] * N_CHANNELS
        self._active = 0  #: records in the window with some coil on

    def push(self, rec: CoilRecord) -> tuple[float, ...]:
        """Add one millisecond; returns the averaged drive (16 floats in -1..1)."""
        drive = tuple(
            (e - c) / 1000.0 for e, c in zip(rec.extend_us, rec.contract_us, strict=True)
        )
        window, total = self._window, self._sum
        if len(window) == window.maxlen:
            oldest = window[0]
            if any(oldest):
                self._active -= 1
                for i in range(N_CHANNELS):
                    total[i] -= oldest[i]
        window.append(drive)
        if any(drive):
            self._active += 1
            for i in range(N_CHANNELS):
                total[i] += drive[i]
        if self._active == 0:
            self._sum = [0.0] * N_CHANNELS  # no float residue once everything is off
            return (0.0,) * N_CHANNELS
        n = len(window)
        return tuple(round(v / n, 6) for v in total)
