"""The ranges of a seed and of a walking cycle interval: one rule for every command.

The robot description (:mod:`gateway.robot`: ``learner.seed``, ``cpp.wci_ms``, the learner's
actions), the controller, the closed loop and the ``--seed`` / ``--wci`` options of ``run``,
``sim``, ``device serve`` and ``firmware sim`` all check against these.
"""

from __future__ import annotations

import math

__all__ = ["SEED_MAX", "WCI_MAX_MS", "seed_problem", "wci_problem", "wci_range_ms"]

#: The largest seed (of the learner, ``learner.seed``, and of the simulated robot).  A seed is
#: an integer 0..SEED_MAX: ``random.Random`` seeds with the absolute value, so a negative seed
#: would repeat the run of its positive twin (the model and the learner alike).
SEED_MAX = 2**63 - 1


def seed_problem(seed: int) -> str | None:
    """Why ``seed`` is not a seed (the one rule for every command and the robot file), or None."""
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= SEED_MAX:
        return (f"a seed is an integer within 0..{SEED_MAX} (a negative one would repeat "
                f"the run of its positive twin), got {seed!r}")
    return None


#: The longest walking cycle interval (ms) a robot description allows, for ``cpp.wci_ms`` and
#: for the learner's largest action alike.
WCI_MAX_MS = 60_000


def wci_range_ms(tick_hz: int) -> tuple[int, int]:
    """The walking cycle intervals the controller can keep at ``tick_hz``, in ms.

    From one control tick (the CPP is evaluated once per tick: a shorter interval would run
    as one tick, and be recorded as what was asked) to :data:`WCI_MAX_MS`.
    """
    return math.ceil(1000 / tick_hz), WCI_MAX_MS


def wci_problem(ms: int, tick_hz: int) -> str | None:
    """Why ``ms`` cannot be the walking cycle interval of a robot sampled at ``tick_hz``, or
    None (the rule of ``cpp.wci_ms``, the learner's actions, the controller and ``--wci``)."""
    lo, hi = wci_range_ms(tick_hz)
    if lo <= ms <= hi:
        return None
    return (f"the walking cycle interval must be within {lo}..{hi} ms, got {ms}: from one "
            f"control tick at tick_hz {tick_hz} (the CPP fires at most once a tick) to the "
            f"robot description's limit of cpp.wci_ms")
