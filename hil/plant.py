"""The plant interface: what stands behind a device's A/D, digital inputs and valve coils.

Both device implementations drive a plant through this interface: the Python virtual
device (:mod:`hil.virtual_device`) and the simavr board harness (:mod:`hil.simavr`),
where the firmware's measured coil on-times are turned into drives.  The kinematic stub
implements it too, so the same robot model stands behind either device.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from typing import Protocol, runtime_checkable

N_CHANNELS = 16
N_ADC = 16
N_DI = 12


@runtime_checkable
class Plant(Protocol):
    """A plant advanced in device time.

    ``drive`` has one float per valve channel (16): ``+d`` is EXTEND at duty ``d``
    (0..1, the fraction of the interval the extend coil was on), ``-d`` is CONTRACT,
    ``0`` is LOCK.  Time only moves forward.
    """

    def advance(self, t_us: int, drive: Sequence[float]) -> None:
        """Integrate from the plant's current time to ``t_us`` under ``drive``."""
        ...

    def sense(self) -> tuple[tuple[int, ...], int]:
        """Raw A/D counts (16 values, 10-bit) and the 12 digital-input bits, now."""
        ...


class HeldPlant:
    """A plant that holds whatever the test sets, and remembers the last drive it saw.

    Thread-safe: a test thread sets inputs while the device thread advances it.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._adc: tuple[int, ...] = (512,) * N_ADC
        self._di = 0
        self._drive: tuple[float, ...] = (0.0,) * N_CHANNELS
        self._t_us = 0

    def set_inputs(self, adc: Sequence[int] | None = None, di: int | None = None) -> None:
        with self._lock:
            if adc is not None:
                if len(adc) != N_ADC or any(not 0 <= v <= 1023 for v in adc):
                    raise ValueError(f"adc must be {N_ADC} counts in 0..1023")
                self._adc = tuple(int(v) for v in adc)
            if di is not None:
                if not 0 <= di < (1 << N_DI):
                    raise ValueError(f"di must fit in {N_DI} bits")
                self._di = di

    def advance(self, t_us: int, drive: Sequence[float]) -> None:
        with self._lock:
            self._t_us = max(self._t_us, t_us)
            self._drive = tuple(drive)

    def sense(self) -> tuple[tuple[int, ...], int]:
        with self._lock:
            return self._adc, self._di

    @property
    def drive(self) -> tuple[float, ...]:
        """The drive of the last :meth:`advance` (what the coils did)."""
        with self._lock:
            return self._drive

    @property
    def t_us(self) -> int:
        with self._lock:
            return self._t_us
