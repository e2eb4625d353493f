"""The Central Pattern Producer (thesis 4.3, 5.3): an open-loop phase-signal-set clock.

A PSS is four digits, one phase per leg, ordered LF LB RF RB (initially ``0321``).  Each
firing moves every leg one phase on, 0→3→2→1→0, so the legs enter phase 0 in the order
LF, RB, RF, LB.  The CPP fires at its first tick and then once per walking cycle interval
(WCI), quantised to ticks.  Time is the controller's tick count; if ticks are skipped the
CPP fires once, late, and the next interval counts from then (it never catches up).
"""

from __future__ import annotations

from gateway.exceptions import ControllerError
from gateway.robot import LEG_NAMES, LEGAL_PSS

__all__ = ["PSS_LEG_ORDER", "CentralPatternProducer", "next_pss"]

#: Leg names in PSS digit order.
PSS_LEG_ORDER: tuple[str, ...] = ("LF", "LB", "RF", "RB")
#: For each leg in robot order (LF, RF, LB, RB), the index of its digit in the PSS.
_DIGIT_OF_LEG: tuple[int, ...] = tuple(PSS_LEG_ORDER.index(n) for n in LEG_NAMES)


def next_pss(pss: str) -> str:
    """The PSS after ``pss``: every digit one phase on (0→3→2→1→0)."""
    if pss not in LEGAL_PSS:
        raise ControllerError(f"{pss!r} is not a legal PSS (one of {', '.join(LEGAL_PSS)})")
    return "".join(str((int(ch) + 3) % 4) for ch in pss)


class CentralPatternProducer:
    """Fires once per WCI and hands out the next PSS.

    Parameters
    ----------
    initial_pss
        The PSS of the first firing (a member of :data:`gateway.robot.LEGAL_PSS`).
    """

    __slots__ = ("_initial", "_next_fire", "fired", "index", "phases", "pss")

    def __init__(self, initial_pss: str) -> None:
        if initial_pss not in LEGAL_PSS:
            raise ControllerError(
                f"initial PSS {initial_pss!r} is not legal (one of {', '.join(LEGAL_PSS)})"
            )
        self._initial = LEGAL_PSS.index(initial_pss)
        self.reset()

    def reset(self) -> None:
        self.index = self._initial - 1  #: position in LEGAL_PSS of the current PSS
        self.pss = LEGAL_PSS[self.index % 4]  #: current PSS (before the first firing: the one
        #: preceding the initial PSS, so the first firing hands out the initial PSS)
        self.phases: tuple[int, ...] = self._phases(self.pss)  #: per leg in LF RF LB RB order
        self.fired = False  #: fired at the last tick
        self._next_fire = 0  #: tick of the next firing

    @staticmethod
    def _phases(pss: str) -> tuple[int, ...]:
        return tuple(int(pss[i]) for i in _DIGIT_OF_LEG)

    def tick(self, now: int) -> bool:
        """True if the CPP fires at tick ``now`` (then :attr:`pss` is the new PSS)."""
        if now < self._next_fire:
            self.fired = False
            return False
        self.index = (self.index + 1) % 4
        self.pss = LEGAL_PSS[self.index]
        self.phases = self._phases(self.pss)
        self.fired = True
        return True

    def schedule(self, now: int, interval_ticks: int) -> None:
        """Set the next firing ``interval_ticks`` (>= 1) after ``now``."""
        if interval_ticks < 1:
            raise ControllerError(f"WCI of {interval_ticks} ticks: must be at least 1 tick")
        self._next_fire = now + interval_ticks
