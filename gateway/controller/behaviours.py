"""The six leg behaviours of the four-phase walking strategy (thesis 3.5.2, tables 5.1-5.7).

Each leg is one :class:`~gateway.controller.framework.Subsumption` with the behaviours
Stand 1, Backward 2, Forward 4, Balance 8, LegDown 16, Protect 32; each suppresses every
lower one (masks 0, 1, 3, 7, 15, 31).  Their actions are multi-stage cylinder programs whose
outputs are 4-tuples of :class:`~firmware_proto.messages.Valve` for (α, β, γ, δ):

==========  ===========  ==========================================  ======================
behaviour   stage        cylinders                                   ends when (or timeout)
==========  ===========  ==========================================  ======================
Stand       lock         all locked                                  never (``stand``)
Forward     prepare      α β δ extend full duty (a timed push; only  its time (prepare)
                         δ when restarted in the same cycle)
Forward     swing        α β contract full (lock at ``lift``), γ     swing >= d
                         full duty toward d
Forward     finish       α β extend half, δ contract half to neutral foot contact closes
Backward@k  push         γ half duty one unit back (d→c, c→b, b→a);  swing within tol of
                         α β extend half while the foot is off        the target, or stalled
                                                                     (``timeouts.stall``)
Balance     level        α β extend (corner low) / contract (corner  the corner's tilt
                         high) half duty, or hold when ambiguous     cleared
LegDown     lower        α β extend full duty                        foot contact closes
Protect     reset        every joint full duty to the safe posture   all within tolerance
==========  ===========  ==========================================  ======================

Triggers (thesis table 5.2) read a :class:`LegContext` the controller refreshes every tick.
"CPP has fired" is latched per leg in ``owed`` until the leg has run the walking behaviour
its phase asks for (so a Forward suppressed by Balance resumes afterwards, as thesis 5.2.3
describes); ``owed`` is cleared when that behaviour's program ends in the same cycle.
"""

from __future__ import annotations

from collections.abc import Callable

from firmware_proto.messages import Valve, ValveMode
from gateway.controller.framework import Action, Behaviour, Executor, Program, Stage, Subsumption
from gateway.robot import LegDescription, RobotDescription

__all__ = [
    "BACKWARD",
    "BALANCE",
    "BEHAVIOUR_NAMES",
    "FORWARD",
    "LEGDOWN",
    "PROTECT",
    "STAND",
    "LegContext",
    "build_leg",
]

STAND, BACKWARD, FORWARD, BALANCE, LEGDOWN, PROTECT = 1, 2, 4, 8, 16, 32
BEHAVIOUR_NAMES: dict[int, str] = {
    STAND: "Stand",
    BACKWARD: "Backward",
    FORWARD: "Forward",
    BALANCE: "Balance",
    LEGDOWN: "LegDown",
    PROTECT: "Protect",
}
#: Table 6.1 codes (Backward's code is its phase 1..3, set per program).
CODE_FORWARD, CODE_STAND, CODE_BALANCE, CODE_LEGDOWN, CODE_PROTECT = 4, 5, 6, 7, 8

Out = tuple[Valve, Valve, Valve, Valve]  #: (α, β, γ, δ)


class LegContext:
    """The snapshot one leg's behaviours see; refreshed in place every tick (no allocation)."""

    __slots__ = (
        "a",
        "b",
        "completed",
        "corner",
        "cycle",
        "d",
        "foot",
        "g",
        "owed",
        "p",
        "p_ref",
        "p_start",
        "phase",
        "protect",
        "pushed",
        "started_cycle",
        "still",
        "tilt",
    )

    def __init__(self) -> None:
        self.phase = 0  #: this leg's digit of the current PSS
        self.owed = False  #: the CPP fired and the phase's walking behaviour has not run yet
        self.cycle = 0  #: number of CPP firings so far
        self.started_cycle = -1  #: cycle in which the running walking behaviour started
        self.completed = False  #: the scheduled walking behaviour's program ended this cycle
        self.foot = False  #: foot contact closed
        self.tilt = False  #: any tilt switch closed
        self.corner = 0  #: +1 this leg's corner is low, -1 high, 0 level / ambiguous
        self.protect = False  #: the robot is losing control (T6)
        self.a = 0.0  #: α stroke fraction
        self.b = 0.0  #: β stroke fraction
        self.g = 0.0  #: γ stroke fraction
        self.d = 0.0  #: δ stroke fraction
        self.p = 0.0  #: swing position (0 = a, 1 = d)
        self.p_ref = 0.0  #: swing position when it last moved by ``gait.stall_move``
        self.still = 0  #: ticks γ was driven since the swing last moved by ``gait.stall_move``
        self.p_start = 0.0  #: swing position when this cycle's walking behaviour started
        self.pushed = 0  #: ticks since this cycle's walking behaviour started


def _valve(mode: ValveMode, duty: int) -> Valve:
    return Valve(mode, duty)


def build_leg(robot: RobotDescription, leg: LegDescription) -> Subsumption[LegContext, Out]:
    """The Subsumption object of one leg, with its six behaviours and their programs."""
    gait, tmo, duty = robot.gait, robot.timeouts, robot.duty
    tk = robot.ticks
    tol = gait.tolerance
    L = _valve(ValveMode.LOCK, 0)
    EF, CF = _valve(ValveMode.EXTEND, duty.full), _valve(ValveMode.CONTRACT, duty.full)
    EH, CH = _valve(ValveMode.EXTEND, duty.half), _valve(ValveMode.CONTRACT, duty.half)
    # γ: swinging forward is extending for a front leg, contracting for a back leg.
    fwd_full, fwd_half, back_half = (EF, EH, CH) if leg.front else (CF, CH, EH)
    lock4: Out = (L, L, L, L)

    # ---- Stand
    stand: Program[LegContext, Out] = Program(
        "Stand", (Stage("lock", lambda c: lock4, None, tk(tmo.stand)),), CODE_STAND
    )

    # ---- Forward: prepare / swing / finish
    lift = gait.lift
    # The swing runs at full duty onto position d itself (not d - tol): stopping a
    # tolerance short made the first Backward unit (d → c + tol) shorter still.
    d_reached = gait.d
    delta_hi = gait.delta_neutral + tol
    prepare_out: Out = (EF, EF, L, EF)

    # Every output is one of a few tuples, built once: a leg's output is then the same
    # object while it does not change (the closed loop maps it to drives by identity).
    swing_outs: tuple[Out, ...] = tuple(
        (CF if ha else L, CF if hb else L, fwd_full, L)
        for ha in (False, True)
        for hb in (False, True)
    )
    finish_outs: tuple[Out, Out] = ((EH, EH, L, L), (EH, EH, L, CH))

    def swing_out(c: LegContext) -> Out:
        return swing_outs[(c.a > lift) * 2 + (c.b > lift)]

    def finish_out(c: LegContext) -> Out:
        return finish_outs[c.d > delta_hi]

    forward_stages: tuple[Stage[LegContext, Out], ...] = (
        Stage("prepare", lambda c: prepare_out, None, tk(tmo.forward_prepare)),
        Stage("swing", swing_out, lambda c: c.p >= d_reached, tk(tmo.forward_swing)),
        Stage("finish", finish_out, lambda c: c.foot, tk(tmo.forward_finish)),
    )
    # A Forward interrupted by an assisting behaviour restarts, in the same cycle, with a
    # prepare that only shifts the weight sideways (δ): pushing α β out again would
    # ratchet the leg longer with every interruption.
    reprepare_out: Out = (L, L, L, EF)
    forward_programs = (
        Program("Forward", forward_stages, CODE_FORWARD),
        Program(
            "Forward",
            (
                Stage("prepare", lambda c: reprepare_out, None, tk(tmo.forward_prepare)),
                *forward_stages[1:],
            ),
            CODE_FORWARD,
        ),
    )

    def forward_select(c: LegContext) -> int:
        return 1 if c.started_cycle == c.cycle else 0

    # ---- Backward@phase: one unit back, target c (phase 3), b (phase 2), a (phase 1)
    stall = tk(tmo.stall)

    # The push is paced (the thesis's PWM closed loop, fig. 3.4): γ drives at half duty only
    # while the swing lags a reference that moves back at ``gait.push_rate`` from where the
    # push started, and locks while it is ahead.  So a push that gravity helps (downhill)
    # does not finish early and stand; a push that cannot keep the pace (uphill, a leg
    # carrying much of the weight) just lags it, and stalls when it has no strength left.
    pace = gait.push_rate / robot.tick_hz  # swing fraction per tick

    def backward(phase: int, target: float) -> Program[LegContext, Out]:
        lo, hi = target - tol, target + tol
        # (foot down, foot up) for each γ drive, built once
        back = ((L, L, back_half, L), (EH, EH, back_half, L))
        fwd = ((L, L, fwd_half, L), (EH, EH, fwd_half, L))
        hold = ((L, L, L, L), (EH, EH, L, L))

        def out(c: LegContext) -> Out:
            p = c.p
            if p > hi:
                g = back if p > c.p_start - pace * (c.pushed + 1) else hold
            else:
                g = fwd if p < lo else hold
            return g[0] if c.foot else g[1]

        def done(c: LegContext) -> bool:
            # reached, or stalled: the cylinder has no strength left against its load
            return lo <= c.p <= hi or c.still >= stall

        return Program(f"Backward@{phase}", (Stage("push", out, done, tk(tmo.backward)),), phase)

    backward_programs = (
        backward(1, gait.a),
        backward(1, gait.a),  # index 0 is never selected (phase 0 triggers Forward)
        backward(2, gait.b),
        backward(3, gait.c),
    )

    # ---- Balance: extend / hold / contract by the sign of the corner's tilt
    def balance(
        name: str, out: Out, done: Callable[[LegContext], bool]
    ) -> Program[LegContext, Out]:
        return Program(name, (Stage("level", lambda c: out, done, tk(tmo.balance)),), CODE_BALANCE)

    balance_programs = (
        balance("Balance-contract", (CH, CH, L, L), lambda c: c.corner >= 0),
        balance("Balance-hold", lock4, lambda c: not c.tilt or c.corner != 0),
        balance("Balance-extend", (EH, EH, L, L), lambda c: c.corner <= 0),
    )

    # ---- LegDown
    legdown_out: Out = (EF, EF, L, L)
    legdown: Program[LegContext, Out] = Program(
        "LegDown",
        (Stage("lower", lambda c: legdown_out, lambda c: c.foot, tk(tmo.legdown)),),
        CODE_LEGDOWN,
    )

    # ---- Protect: every joint to the safe posture
    st_lo, st_hi = gait.stance - tol, gait.stance + tol
    g_safe = leg.swing_to_gamma(gait.safe_swing)
    g_lo, g_hi = g_safe - tol, g_safe + tol
    d_lo, d_hi = gait.delta_neutral - tol, gait.delta_neutral + tol

    # each joint: 0 extend (below its range), 1 contract (above), 2 lock; the 81 outputs
    # built once, indexed 27·α + 9·β + 3·γ + δ
    three = (EF, CF, L)
    protect_outs: tuple[Out, ...] = tuple(
        (three[i], three[j], three[k], three[m])
        for i in range(3)
        for j in range(3)
        for k in range(3)
        for m in range(3)
    )

    def protect_out(c: LegContext) -> Out:
        a, b, g, d = c.a, c.b, c.g, c.d
        return protect_outs[
            27 * (0 if a < st_lo else 1 if a > st_hi else 2)
            + 9 * (0 if b < st_lo else 1 if b > st_hi else 2)
            + 3 * (0 if g < g_lo else 1 if g > g_hi else 2)
            + (0 if d < d_lo else 1 if d > d_hi else 2)
        ]

    def protect_done(c: LegContext) -> bool:
        return (
            st_lo <= c.a <= st_hi
            and st_lo <= c.b <= st_hi
            and g_lo <= c.g <= g_hi
            and d_lo <= c.d <= d_hi
        )

    protect = Program(
        "Protect", (Stage("reset", protect_out, protect_done, tk(tmo.protect)),), CODE_PROTECT
    )

    # ---- hooks: the walking behaviours settle the CPP's "fired" latch of their cycle
    def walk_start(c: LegContext) -> None:
        # A walking behaviour resumed in its own cycle (after Balance or LegDown) is the
        # same push going on: it keeps its stall timer.  Restarting the timer at every
        # interruption let a push that Balance interrupts every few ticks (uphill) never
        # be judged stalled, so a leg without the strength to push never stood.
        if c.started_cycle == c.cycle:
            return
        c.started_cycle = c.cycle
        c.p_ref = c.p
        c.p_start = c.p
        c.still = 0
        c.pushed = 0

    def walk_finish(c: LegContext, timed_out: bool) -> None:
        # ended (by its conditions or a timeout) in the cycle that scheduled it
        if c.started_cycle == c.cycle:
            c.owed = False
            c.completed = True

    behaviours = (
        Behaviour("Stand", STAND, 0, lambda c: True, Action(stand)),
        Behaviour(
            "Backward",
            BACKWARD,
            STAND,
            lambda c: c.owed and c.phase != 0,
            Action(backward_programs, lambda c: c.phase),
            walk_start,
            walk_finish,
        ),
        Behaviour(
            "Forward",
            FORWARD,
            STAND | BACKWARD,
            lambda c: c.owed and c.phase == 0,
            Action(forward_programs, forward_select),
            walk_start,
            walk_finish,
        ),
        Behaviour(
            "Balance",
            BALANCE,
            STAND | BACKWARD | FORWARD,
            lambda c: c.tilt and c.foot,
            Action(balance_programs, lambda c: c.corner + 1),
        ),
        Behaviour(
            "LegDown",
            LEGDOWN,
            STAND | BACKWARD | FORWARD | BALANCE,
            lambda c: c.tilt and not c.foot,
            Action(legdown),
        ),
        Behaviour(
            "Protect",
            PROTECT,
            STAND | BACKWARD | FORWARD | BALANCE | LEGDOWN,
            lambda c: c.protect,
            Action(protect),
        ),
    )
    def triggers(c: LegContext) -> int:
        # the six triggers above in one call (the hot path); a test checks they agree
        fired = STAND
        if c.owed:
            fired |= BACKWARD if c.phase != 0 else FORWARD
        if c.tilt:
            fired |= BALANCE if c.foot else LEGDOWN
        if c.protect:
            fired |= PROTECT
        return fired

    return Subsumption(leg.name, behaviours, Executor(lock4), triggers=triggers)
