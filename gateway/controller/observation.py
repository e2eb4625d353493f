"""What each controller step exposes for the recorder, and the thesis's walking quality.

Behaviour codes are thesis table 6.1: Backward at phase 1..3 = 1..3, Forward = 4, Stand = 5,
Balance = 6, LegDown = 7, Protect = 8 (0 = no active behaviour, which the walking controller
never produces since Stand is always triggered).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from gateway.exceptions import ControllerError

__all__ = [
    "CODE_NAMES",
    "LegObservation",
    "Observation",
    "is_walking_code",
    "walking_quality",
]

CODE_NAMES: tuple[str, ...] = (
    "none",
    "Backward@1",
    "Backward@2",
    "Backward@3",
    "Forward",
    "Stand",
    "Balance",
    "LegDown",
    "Protect",
)


def is_walking_code(code: int) -> bool:
    """True for the ideal walking behaviours Forward and Backward (codes 1..4)."""
    return 1 <= code <= 4


@dataclass(frozen=True, slots=True)
class LegObservation:
    """One leg after one step."""

    leg: str  #: LF, RF, LB or RB
    behaviour: str  #: active behaviour name ("" if none)
    behaviour_id: int  #: its one-bit ID (0 if none)
    phase: int  #: the leg's digit of the current PSS
    code: int  #: table 6.1 code
    fired: int  #: bitmask of the behaviour IDs whose trigger condition held
    stage: str  #: name of the running action stage ("" if none)
    stage_index: int  #: its index in the program (-1 if none)

    def to_dict(self) -> dict[str, Any]:
        return {
            "leg": self.leg,
            "behaviour": self.behaviour,
            "behaviour_id": self.behaviour_id,
            "phase": self.phase,
            "code": self.code,
            "fired": self.fired,
            "stage": self.stage,
            "stage_index": self.stage_index,
        }


@dataclass(frozen=True, slots=True)
class Observation:
    """The controller's state after one step (plain data; :meth:`to_dict` is JSON-ready)."""

    tick: int  #: controller time in ticks since the first sample
    sample_seq: int  #: the STATE sample this step answered
    legs: tuple[LegObservation, ...]  #: LF, RF, LB, RB
    cpp_fired: bool
    pss: str  #: the current phase signal set (digits LF LB RF RB)
    wci_ms: int  #: the walking cycle interval in force
    learner_state: str | None  #: "IW" / "NIW" of the last completed cycle (None before one)
    learner_action: int | None  #: index of the current learner action (None if not learning)
    learner_reward: int | None  #: reward of the last completed cycle (None before one)
    q: tuple[tuple[float, ...], ...] | None  #: the Q table (2 × n) when it changed, else None

    @property
    def codes(self) -> tuple[int, ...]:
        return tuple(leg.code for leg in self.legs)

    def to_dict(self) -> dict[str, Any]:
        return {
            "tick": self.tick,
            "sample_seq": self.sample_seq,
            "legs": [leg.to_dict() for leg in self.legs],
            "cpp_fired": self.cpp_fired,
            "pss": self.pss,
            "wci_ms": self.wci_ms,
            "learner_state": self.learner_state,
            "learner_action": self.learner_action,
            "learner_reward": self.learner_reward,
            "q": None if self.q is None else [list(row) for row in self.q],
        }


def walking_quality(codes: npt.ArrayLike) -> float:
    """The thesis's walking quality P = Σ(Forward + Backward) / Σ(all behaviours).

    Parameters
    ----------
    codes
        Table 6.1 behaviour codes, shape (n_ticks, 4): one row per tick, one column per leg.

    Returns
    -------
    float
        The fraction (0..1) of leg-ticks spent in Forward or Backward.
    """
    arr = np.asarray(codes)
    if arr.ndim != 2 or arr.shape[1] != 4:
        raise ControllerError(f"behaviour codes must have shape (n_ticks, 4), got {arr.shape}")
    if arr.size == 0:
        raise ControllerError("walking quality of no behaviour codes is undefined")
    if not np.issubdtype(arr.dtype, np.integer):
        raise ControllerError(f"behaviour codes must be integers, got dtype {arr.dtype}")
    if arr.min() < 0 or arr.max() > 8:
        raise ControllerError(
            f"behaviour codes must be 0..8 (table 6.1), got {arr.min()}..{arr.max()}"
        )
    walking = np.count_nonzero((arr >= 1) & (arr <= 4))
    return walking / arr.size
