"""The robot on a bench stand: 16 free cylinders and their pots, no body, no ground.

This is the plant for bring-up and calibration (``fourphase io``, ``fourphase calibrate``):
with the robot lifted, every cylinder moves at its free speed (``hil.model.cylinders``,
scaled by the PWM duty) to its mechanical ends and stops there; each joint potentiometer
reads its cylinder's stroke through its *own* calibration, which need not be the robot
file's: that is what calibration finds out.  Pots have a little noise; the switches are
open (tilt level, feet in the air).  Deterministic for a seed.

``hilsim://stand?seed=N`` and ``fourphase device serve --plant stand`` put it behind the
virtual device; :func:`StandPlant.miscalibrated` makes one whose pots are off the robot
file by a random offset, span and direction, for the calibration tests.
"""

from __future__ import annotations

import random
import threading
from collections.abc import Sequence

from hil.model.cylinders import V_FREE
from hil.plant import N_ADC, N_CHANNELS

__all__ = ["StandPlant"]

ADC_MAX = 1023


class StandPlant:
    """Free cylinders behind the valve channels, pots with the given calibrations.

    Parameters
    ----------
    pots
        Per A/D channel ``(raw at stroke 0, raw at stroke 1)``; default the robot file's
        102 / 921 for all.
    strokes
        Initial stroke fractions per channel (default 0.5).
    noise_counts
        Standard deviation of the pot noise, A/D counts.
    speed
        Stroke fractions per second at full duty, per channel (default the free speeds of
        α, β, γ, δ in turn, as the robot file maps channels 4k..4k+3 to one leg).
    """

    def __init__(
        self,
        pots: Sequence[tuple[int, int]] | None = None,
        *,
        strokes: Sequence[float] | None = None,
        noise_counts: float = 0.7,
        speed: Sequence[float] | None = None,
        seed: int = 1,
    ) -> None:
        self.pots = list(pots) if pots is not None else [(102, 921)] * N_ADC
        if len(self.pots) != N_ADC:
            raise ValueError(f"pots must give {N_ADC} (raw_min, raw_max) pairs")
        self.strokes = list(strokes) if strokes is not None else [0.5] * N_CHANNELS
        self.speed = list(speed) if speed is not None else [V_FREE[k % 4] for k in
                                                            range(N_CHANNELS)]
        self.noise = noise_counts
        self._rng = random.Random(seed)
        self._lock = threading.Lock()
        self._t_us = 0
        self._drive: tuple[float, ...] = (0.0,) * N_CHANNELS

    @classmethod
    def miscalibrated(cls, seed: int) -> StandPlant:
        """A stand whose pots differ from the robot file's: offset, span, some reversed."""
        rng = random.Random(seed)
        pots = []
        for _ in range(N_ADC):
            lo = rng.randint(40, 260)
            hi = rng.randint(760, 990)
            pots.append((hi, lo) if rng.random() < 0.25 else (lo, hi))
        return cls(pots, seed=seed)

    def advance(self, t_us: int, drive: Sequence[float]) -> None:
        with self._lock:
            dt = max(0, t_us - self._t_us) / 1e6
            self._t_us = max(self._t_us, t_us)
            for k, u in enumerate(self._drive):  # the drive in force until now
                if u:
                    s = self.strokes[k] + u * self.speed[k] * dt
                    self.strokes[k] = 0.0 if s < 0.0 else 1.0 if s > 1.0 else s
            self._drive = tuple(drive)

    def sense(self) -> tuple[tuple[int, ...], int]:
        with self._lock:
            adc = []
            for k in range(N_ADC):
                lo, hi = self.pots[k]
                raw = lo + self.strokes[k] * (hi - lo) + self._rng.gauss(0.0, self.noise)
                adc.append(min(ADC_MAX, max(0, round(raw))))
            return tuple(adc), 0

    @property
    def drive(self) -> tuple[float, ...]:
        with self._lock:
            return self._drive
