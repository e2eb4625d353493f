"""The robot's sensors (thesis 3.3): joint potentiometers, mercury tilt switches, foot switches.

* Potentiometers: the stroke fraction mapped onto the calibrated A/D range
  (``raw = raw_min + s · (raw_max - raw_min)``), plus Gaussian noise, quantised to the
  10-bit converter (0..1023).  The noise comes from a table drawn once from the model's
  seed and walked with a seeded stride, so sensing costs no random draws per tick.
* Tilt switches: a mercury bead sees the *apparent* vertical ``g - a``: a switch closes
  when its side of the body is lower than the opposite side by more than its threshold
  (~5° or ~10°, each switch with its own small calibration error), or when the body's
  acceleration tips the apparent vertical that way.  By the physics of the bead
  (thesis 3.3, the cup of water in a car), a forward acceleration throws the mercury
  back and closes a *back* switch; a braking body closes a front switch; the jolt of the
  body landing on a foot after a tip throws it toward the side that fell.  The bead's
  inertia low-passes the acceleration (time constant ``BEAD_TAU_S``); each switch has
  a little hysteresis.
* Foot contact switches: closed while the foot presses on the ground.
"""

from __future__ import annotations

import math
import random

__all__ = [
    "ACCEL_GAIN",
    "BEAD_TAU_S",
    "IMPACT_GAIN",
    "POT_NOISE_COUNTS",
    "TiltSwitches",
    "pot_noise_table",
]

POT_NOISE_COUNTS = 0.7  #: standard deviation of the pot reading, A/D counts
BEAD_TAU_S = 0.15  #: the bead's response time: rolling ~5 mm across its gap at 5° takes ~0.11 s
ACCEL_GAIN = 1.0  #: apparent tilt (rad) per (m/s²)/g of low-passed acceleration
IMPACT_GAIN = 0.09  #: apparent tilt (rad) per rad/s of landing rate, at the landing
HYSTERESIS_DEG = 1.5
CALIBRATION_SPREAD_DEG = 0.4  #: the switches' thresholds differ by up to this from nominal
_NOISE_N = 4096
G = 9.81


def pot_noise_table(rng: random.Random) -> list[float]:
    """A table of pot noise values (counts), shape (4096,), drawn from ``rng``."""
    return [rng.gauss(0.0, POT_NOISE_COUNTS) for _ in range(_NOISE_N)]


class TiltSwitches:
    """Eight mercury switches: (front, back, left, right) × (5°, 10°).

    :meth:`update` integrates the bead filter; :meth:`bits` returns them in the order of
    ``[inputs]`` of the robot description: front_5, front_10, back_5, back_10, left_5,
    left_10, right_5, right_10 (bit k = switch k).
    """

    def __init__(self, rng: random.Random) -> None:
        spread = math.radians(CALIBRATION_SPREAD_DEG)
        self.thresholds = [
            math.radians(nominal) + spread * (2.0 * rng.random() - 1.0)
            for _ in range(4)
            for nominal in (5.0, 10.0)
        ]
        self._hyst = math.radians(HYSTERESIS_DEG)
        self._ax = 0.0
        self._ay = 0.0
        self._vx = 0.0
        self._vy = 0.0
        self.state = 0

    def acceleration_tilt(self) -> tuple[float, float]:
        """The apparent tilt (rad) the beads see from the body's low-passed acceleration.

        ``(back, right)``: how much the acceleration adds to "back side lower" (a forward
        acceleration throws the mercury back) and to "right side lower".
        """
        return ACCEL_GAIN * self._ax / G, ACCEL_GAIN * self._ay / G

    def update(
        self,
        pitch: float,
        roll: float,
        vx: float,
        vy: float,
        impact: float,
        impact_pitch: float,
        impact_roll: float,
        dt: float,
    ) -> None:
        """Advance the beads by ``dt`` s.

        Parameters
        ----------
        pitch, roll
            Body attitude relative to gravity (rad; nose up, left side up positive).
        vx, vy
            Body velocity in the body's forward / left direction (m/s).
        impact
            Landing rate of the last tip (rad/s, decaying), 0 when none.
        impact_pitch, impact_roll
            Unit direction of that landing in pitch / roll (negative pitch: nose fell).
        dt
            Time step (s).
        """
        if dt <= 0.0:
            return
        ax = (vx - self._vx) / dt
        ay = (vy - self._vy) / dt
        self._vx = vx
        self._vy = vy
        k = dt / BEAD_TAU_S
        if k > 1.0:
            k = 1.0
        self._ax += (ax - self._ax) * k
        self._ay += (ay - self._ay) * k
        # Apparent "back side lower" and "right side lower" angles (rad).
        back = pitch + ACCEL_GAIN * self._ax / G + IMPACT_GAIN * impact * impact_pitch
        right = roll + ACCEL_GAIN * self._ay / G + IMPACT_GAIN * impact * impact_roll
        th = self.thresholds
        hy = self._hyst
        prev = self.state
        state = 0
        # sides front (bits 0, 1), back (2, 3), left (4, 5), right (6, 7); a closed switch
        # opens only below its threshold less the hysteresis
        v = -back
        if v > (th[0] - hy if prev & 1 else th[0]):
            state |= 1
        if v > (th[1] - hy if prev & 2 else th[1]):
            state |= 2
        v = back
        if v > (th[2] - hy if prev & 4 else th[2]):
            state |= 4
        if v > (th[3] - hy if prev & 8 else th[3]):
            state |= 8
        v = -right
        if v > (th[4] - hy if prev & 16 else th[4]):
            state |= 16
        if v > (th[5] - hy if prev & 32 else th[5]):
            state |= 32
        v = right
        if v > (th[6] - hy if prev & 64 else th[6]):
            state |= 64
        if v > (th[7] - hy if prev & 128 else th[7]):
            state |= 128
        self.state = state
