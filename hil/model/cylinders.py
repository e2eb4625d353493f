"""Pneumatic cylinders: stroke integration from valve mode × PWM duty, under load.

A drive ``u`` per channel is ``+d`` (PWM extend-lock at duty ``d``), ``-d`` (contract-lock)
or 0 (lock), ``d`` in 0..1 (thesis 3.2).  A cylinder's stroke fraction ``s`` (0 contracted,
1 extended) moves at

    v = V · d · sqrt(1 - L / d)        (0 when L >= d)

where ``V`` is the free speed (stroke fractions per second at full duty, no load) and ``L``
the load opposing the motion as a fraction of the force at full supply pressure (negative
when the load helps).  Both the speed and the force grow with the duty ("the larger the
duty factor ... the faster and stronger", thesis 3.2): PWM averages the chamber pressure,
so the stall load is proportional to ``d``, and the flow through the valve orifice goes
as the square root of the pressure drop left after the load.  A locked cylinder holds but
creeps slowly in the direction of its load (the robot's "loose joints", thesis 3.2).

The constants are derived in ``docs/kinematic-model.md``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

__all__ = [
    "CREEP_PER_LOAD",
    "MAX_ASSIST",
    "V_FREE",
    "integrate_strokes",
    "stroke_speed",
]

#: Free speeds (stroke fraction / s at full duty, unloaded) of α, β, γ, δ.
V_FREE: tuple[float, float, float, float] = (5.0, 5.0, 3.2, 2.4)
#: Lock creep (stroke fraction / s per unit of load) of a locked, loaded cylinder.
CREEP_PER_LOAD = 0.08
#: An assisting load cannot make a cylinder faster than this multiple of its driven speed.
MAX_ASSIST = 1.6


def stroke_speed(duty: float, load: float, v_free: float) -> float:
    """Speed (stroke fraction / s, >= 0) of a driven cylinder.

    Parameters
    ----------
    duty
        PWM duty 0..1 of the active coil.
    load
        Load opposing the motion, as a fraction of the full-pressure force (< 0 helps).
    v_free
        Free speed at full duty.
    """
    if duty <= 0.0 or load >= duty:
        return 0.0
    k = 1.0 - load / duty
    if k > MAX_ASSIST * MAX_ASSIST:
        k = MAX_ASSIST * MAX_ASSIST
    return v_free * duty * math.sqrt(k)


def integrate_strokes(
    strokes: list[float],
    drive: Sequence[float],
    loads: Sequence[float],
    friction: Sequence[float],
    v_free: Sequence[float],
    dt: float,
) -> None:
    """Advance 16 strokes in place by ``dt`` seconds.

    Parameters
    ----------
    strokes
        Stroke fractions, shape (16,), updated in place and kept within 0..1.
    drive
        Drive per channel, shape (16,): ``+d`` extend, ``-d`` contract, 0 lock.
    loads
        Load per channel in the *extend* sense, shape (16,): positive pushes the cylinder
        toward contraction (a supporting leg's weight on α/β), negative toward extension.
    friction
        Load per channel opposing any motion (>= 0), shape (16,).
    v_free
        Free speed per channel, shape (16,).
    dt
        Time step (s).
    """
    sqrt = math.sqrt
    cap = MAX_ASSIST * MAX_ASSIST
    creep = CREEP_PER_LOAD
    if not len(drive) == len(loads) == len(strokes):
        raise ValueError("strokes, drive and loads must have the same length")
    # indexed, not zipped: CPython 3.11 runs an indexed loop over lists faster
    for k in range(len(strokes)):
        u = drive[k]
        if u == 0.0:
            # locked: creeps in the direction of its load (none: the stroke stays put)
            load = loads[k]
            if load:
                s = strokes[k] - creep * load * dt
                strokes[k] = 0.0 if s < 0.0 else 1.0 if s > 1.0 else s
        elif u > 0.0:
            opp = loads[k] + friction[k]
            if opp < u:
                q = 1.0 - opp / u
                s = strokes[k] + v_free[k] * u * sqrt(q if q < cap else cap) * dt
                strokes[k] = 0.0 if s < 0.0 else 1.0 if s > 1.0 else s
        else:
            opp = friction[k] - loads[k]
            if opp < -u:
                q = 1.0 + opp / u
                s = strokes[k] + v_free[k] * u * sqrt(q if q < cap else cap) * dt
                strokes[k] = 0.0 if s < 0.0 else 1.0 if s > 1.0 else s
