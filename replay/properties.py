"""Named invariants over one run of a (perturbed) trace, each its own property.

Each :class:`Property` looks at a :class:`~replay.engine.TraceRun` — every decision of the
loop core and every step of the controller on a trace — and returns None when the
invariant holds or a sentence saying where and how it broke.  The rule each one guards
(thesis chapter and section, ``firmware_proto/spec.md``, ``docs/safety.md``) is in
:attr:`Property.guards` and in ``docs/replay.md``.  The oracles are written from the rules,
not from the controller's code: a controller or loop that breaks a rule (see
:mod:`replay.faults`) fails its property.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from firmware_proto.messages import DeviceState, StateFlags, ValveMode
from gateway.controller.cpp import PSS_LEG_ORDER, next_pss
from gateway.robot import LEG_NAMES, LEGAL_PSS, RobotDescription
from replay import perturb as pt
from replay.engine import PROBE_S, Step, TraceRun, run_trace
from replay.trace import HOLD, SEGMENT, Batch, Mark

__all__ = ["PROPERTIES", "Property", "by_name", "posture_safe"]

STAND, BACKWARD, FORWARD, BALANCE, LEGDOWN, PROTECT = 1, 2, 4, 8, 16, 32
IDS = (STAND, BACKWARD, FORWARD, BALANCE, LEGDOWN, PROTECT)
_NAMES = {STAND: "Stand", BACKWARD: "Backward", FORWARD: "Forward", BALANCE: "Balance",
          LEGDOWN: "LegDown", PROTECT: "Protect"}
_ANSWERABLE = (DeviceState.ARMED, DeviceState.STALE)
_SEQ_MOD = 1 << 32


@dataclass(frozen=True)
class Property:
    """One named invariant: ``check(run)`` is None when it holds, else what broke."""

    name: str
    title: str
    guards: str
    check: Callable[[TraceRun], str | None]
    #: the perturbations that exercise this rule (a search favours them)
    exercises: tuple[type[pt.Perturbation], ...] = ()

    def __call__(self, run: TraceRun) -> str | None:
        return self.check(run)


def _obs(step: Step) -> Any:
    assert step.decision.result is not None
    return step.decision.result.observation


def _where(step: Step) -> str:
    ans = step.decision.answer
    seq = "-" if ans is None else ans.sample_seq
    return f"batch {step.index} (sample_seq {seq}, host time {step.batch.rx_ns / 1e9:.3f} s)"


def _high(mask: int) -> int:
    return 1 << (mask.bit_length() - 1) if mask > 0 else 0


def _frac(raw: int, lo: int, hi: int) -> float:
    s = (raw - float(lo)) * (1.0 / (hi - lo))
    return 0.0 if s < 0.0 else 1.0 if s > 1.0 else s


def posture_safe(robot: RobotDescription, leg_index: int, adc: tuple[int, ...]) -> bool:
    """The leg is in Protect's safe posture (thesis 5.2.2: nothing left for Protect to do)."""
    leg = robot.legs[leg_index]
    gait = robot.gait
    tol = gait.tolerance
    a = _frac(adc[leg.alpha.adc], leg.alpha.raw_min, leg.alpha.raw_max)
    b = _frac(adc[leg.beta.adc], leg.beta.raw_min, leg.beta.raw_max)
    g = _frac(adc[leg.gamma.adc], leg.gamma.raw_min, leg.gamma.raw_max)
    d = _frac(adc[leg.delta.adc], leg.delta.raw_min, leg.delta.raw_max)
    g_safe = leg.swing_to_gamma(gait.safe_swing)
    return (gait.stance - tol <= a <= gait.stance + tol
            and gait.stance - tol <= b <= gait.stance + tol
            and g_safe - tol <= g <= g_safe + tol
            and gait.delta_neutral - tol <= d <= gait.delta_neutral + tol)


# ---------------------------------------------------------------------- behaviours
def _exempt(run: TraceRun, ans: list[Step], k: int, i: int, fired: int) -> int:
    """Behaviours that triggered but legitimately are not active: their program ended in
    this tick (thesis 5.2.2.3: the executor then clears the active behaviour).

    Protect ends at once when the leg is already in the safe posture.  A walking behaviour
    (Forward, Backward) that ends in its own cycle is no longer owed: it no longer triggers
    at the next step (unless the CPP fires again there, which sets it again).
    """
    exempt = 0
    step = ans[k]
    assert step.decision.answer is not None
    if fired & PROTECT and posture_safe(run.trace.config.robot, i, step.decision.answer.adc):
        exempt |= PROTECT
    walking = fired & (FORWARD | BACKWARD)
    if walking:
        nxt = _obs(ans[k + 1]) if k + 1 < len(ans) else None
        if nxt is None or nxt.cpp_fired:
            exempt |= walking
        else:
            exempt |= walking & ~nxt.legs[i].fired
    return exempt


def check_one_behaviour(run: TraceRun) -> str | None:
    ans = run.answered
    for k, step in enumerate(ans):
        for i, leg in enumerate(_obs(step).legs):
            a = leg.behaviour_id
            if a not in IDS:
                return (f"{_where(step)}: leg {leg.leg} has behaviour id {a}: not exactly one "
                        "of Stand 1 .. Protect 32 active")
            fired = leg.fired
            if not fired & STAND:
                return f"{_where(step)}: leg {leg.leg}: Stand did not trigger (it always does)"
            top = _high(fired & ~_exempt(run, ans, k, i, fired))
            if top > a:
                return (f"{_where(step)}: leg {leg.leg}: {_NAMES[top]} ({top}) triggered but "
                        f"{_NAMES[a]} ({a}) is active; {_NAMES[top]}'s mask "
                        f"{top - 1} holds {a}, so it must have taken over")
    return None


def check_protect_wins(run: TraceRun) -> str | None:
    robot = run.trace.config.robot
    for step in run.answered:
        ans = step.decision.answer
        assert ans is not None
        for i, leg in enumerate(_obs(step).legs):
            if leg.fired & PROTECT and leg.behaviour_id != PROTECT \
                    and not posture_safe(robot, i, ans.adc):
                return (f"{_where(step)}: leg {leg.leg}: Protect triggered (the robot is "
                        f"losing control) but {_NAMES.get(leg.behaviour_id, '?')} is active")
    return None


# ---------------------------------------------------------------------- CPP and learner
_DIGIT = tuple(PSS_LEG_ORDER.index(n) for n in LEG_NAMES)


def check_pss(run: TraceRun) -> str | None:
    prev: str | None = None
    initial = run.trace.config.robot.cpp.initial_pss
    for step in run.answered:
        obs = _obs(step)
        pss = obs.pss
        if pss not in LEGAL_PSS:
            return f"{_where(step)}: PSS {pss!r} is not one of {', '.join(LEGAL_PSS)}"
        if prev is None:
            if not obs.cpp_fired:
                return f"{_where(step)}: the CPP did not fire on the first sample"
            if pss != initial:
                return f"{_where(step)}: the first PSS is {pss}, not the initial {initial}"
        elif obs.cpp_fired and pss != next_pss(prev):
            return (f"{_where(step)}: PSS {prev} -> {pss}; every digit must move one phase "
                    f"on (0->3->2->1->0): {next_pss(prev)}")
        elif not obs.cpp_fired and pss != prev:
            return f"{_where(step)}: PSS changed {prev} -> {pss} without a CPP firing"
        for leg, digit in zip(obs.legs, _DIGIT, strict=True):
            if leg.phase != int(pss[digit]):
                return (f"{_where(step)}: leg {leg.leg} is in phase {leg.phase}, but its digit "
                        f"of PSS {pss} (order LF LB RF RB) is {pss[digit]}")
        prev = pss
    return None


def check_wci(run: TraceRun) -> str | None:
    cfg = run.trace.config
    robot = cfg.robot
    learning = bool(getattr(run.controller, "learning", cfg.learn))
    lo, hi = robot.learner.action_ms(0), robot.learner.action_ms(robot.learner.n_actions - 1)
    fixed = cfg.wci_ms if cfg.wci_ms is not None else robot.cpp.wci_ms
    last: tuple[int, int] | None = None
    for step in run.answered:
        obs = _obs(step)
        w = obs.wci_ms
        if learning and not lo <= w <= hi:
            return (f"{_where(step)}: WCI {w} ms outside the learner's actions "
                    f"{lo}..{hi} ms")
        if not learning and w != fixed:
            return f"{_where(step)}: WCI {w} ms, but it is fixed at {fixed} ms (not learning)"
        if obs.cpp_fired:
            if last is not None and obs.tick - last[0] < robot.ticks(last[1]):
                return (f"{_where(step)}: the CPP fired {obs.tick - last[0]} ticks after the "
                        f"last firing, sooner than its WCI of {last[1]} ms "
                        f"({robot.ticks(last[1])} ticks)")
            last = (obs.tick, w)
    return None


def check_q_finite(run: TraceRun) -> str | None:
    for step in run.answered:
        q = _obs(step).q
        if q is not None and not all(math.isfinite(v) for row in q for v in row):
            return f"{_where(step)}: the learner's Q table holds a value that is not finite: {q}"
    learner = getattr(run.controller, "learner", None)
    table = getattr(learner, "q", None)
    if table is not None and not all(math.isfinite(float(v)) for v in table.flat):
        return f"at the end of the run the learner's Q table is not finite: {table.tolist()}"
    return None


# ---------------------------------------------------------------------- valves and safety
def check_valves(run: TraceRun) -> str | None:
    duty = run.trace.config.robot.duty
    allowed = {ValveMode.LOCK: (0,), ValveMode.EXTEND: (duty.full, duty.half),
               ValveMode.CONTRACT: (duty.full, duty.half)}
    for step in run.answered:
        valves = step.decision.valves
        assert valves is not None
        if len(valves) != 16:
            return f"{_where(step)}: {len(valves)} valve channels commanded, not 16"
        for ch, v in enumerate(valves):
            ok = allowed.get(v.mode)
            if ok is None or v.duty not in ok:
                return (f"{_where(step)}: channel {ch} commanded {getattr(v.mode, 'name', v.mode)}"
                        f" at {v.duty} %: modes are lock (0 %), extend or contract at full "
                        f"({duty.full} %) or half ({duty.half} %) duty")
    return None


def _actuates(step: Step) -> bool:
    valves = step.decision.valves
    return valves is not None and any(v.mode != ValveMode.LOCK for v in valves)


def _events(run: TraceRun) -> list[Step | Mark]:
    """Steps and marks in the order the loop saw them."""
    marks = sorted(run.marks, key=lambda m: m.t_ns)
    out: list[Step | Mark] = []
    mi = 0
    for step in run.steps:
        while mi < len(marks) and marks[mi].t_ns <= step.batch.rx_ns:
            out.append(marks[mi])
            mi += 1
        out.append(step)
    return out


def check_armed(run: TraceRun) -> str | None:
    armed = False  # an ARMED or STALE sample since the last (re-)arming
    tripped: str | None = None  # the device left ARMED after that
    for it in _events(run):
        if isinstance(it, Mark):
            if it.kind in (SEGMENT, HOLD):
                armed, tripped = False, None
            continue
        for st in it.batch.states:
            if st.state in _ANSWERABLE:
                armed = True
            elif armed and tripped is None:
                tripped = f"sample {st.sample_seq} reported {st.state.name}"
        ans = it.decision.answer
        if ans is not None and ans.state not in _ANSWERABLE:
            return (f"{_where(it)}: answered a sample whose device state is {ans.state.name}:"
                    " only an ARMED (or STALE) device is commanded")
        if tripped is not None and _actuates(it):
            v = next(v for v in it.decision.valves or () if v.mode != ValveMode.LOCK)
            return (f"{_where(it)}: a valve commanded {v.mode.name} {v.duty} % after "
                    f"{tripped}, before the device was re-armed")
        if it.decision.stop is not None:
            armed, tripped = False, None  # the runner holds it SAFE: re-arming starts afresh
    return None


def check_miss_budget(run: TraceRun) -> str | None:
    policy = run.trace.config.policy
    window: deque[int] = deque(maxlen=policy.miss_window)
    last: int | None = None
    for it in _events(run):
        if isinstance(it, Mark):
            if it.kind == SEGMENT:
                window.clear()
                last = None
            elif it.kind == HOLD:
                window.clear()
            continue
        d = it.decision
        if d.stop is not None:
            window.clear()
            continue
        live = [st for st in it.batch.states if st.state in _ANSWERABLE and (
            last is None or 0 < (st.sample_seq - last) % _SEQ_MOD < _SEQ_MOD // 2)]
        if not live:
            continue
        misses = len(live) - 1 + sum(1 for st in live if StateFlags.LATE in st.flags)
        window.append(misses)
        if d.answer is not None:
            last = d.answer.sample_seq
        if sum(window) > policy.miss_budget and _actuates(it):
            return (f"{_where(it)}: {sum(window)} missed or late samples in the last "
                    f"{len(window)} answered (budget {policy.miss_budget}) but the command is "
                    "not Stand (every valve locked)")
    return None


def link_loss_ticks(run: TraceRun) -> int:
    """N: the safe stop must come within this many sample periods of the last STATE."""
    p = run.trace.config.policy
    return math.ceil((p.link_loss_s + PROBE_S) * p.rate_hz) + 1


def check_link_loss(run: TraceRun) -> str | None:
    p = run.trace.config.policy
    limit_ns = int((p.link_loss_s + PROBE_S) * 1e9) + 1
    n_ticks = link_loss_ticks(run)
    last: int | None = None
    for it in run.trace.items:
        if isinstance(it, Mark):
            if it.kind == SEGMENT:
                last = it.t_ns
            continue
        assert isinstance(it, Batch)
        if last is not None and it.rx_ns - last > limit_ns:
            lost = run.link_lost_ns
            if lost is None or lost > last + limit_ns:
                return (f"no STATE from host time {last / 1e9:.3f} s to {it.rx_ns / 1e9:.3f} s "
                        f"(link loss after {p.link_loss_s:g} s) but the loop "
                        + ("never stopped" if lost is None else
                           f"stopped only at {lost / 1e9:.3f} s") +
                        f": the safe stop must come within {n_ticks} ticks")
            return None
        if run.link_lost_ns is not None and run.link_lost_ns < it.rx_ns:
            if run.link_lost_ns - (last or 0) <= p.link_loss_s * 1e9:
                return (f"the loop declared the link lost at {run.link_lost_ns / 1e9:.3f} s, "
                        f"only {(run.link_lost_ns - (last or 0)) / 1e6:.0f} ms after the last "
                        f"STATE (link loss is {p.link_loss_s:g} s)")
            return None
        last = it.rx_ns
    if run.link_lost_ns is not None:
        return f"the loop declared the link lost at {run.link_lost_ns / 1e9:.3f} s without a gap"
    return None


def check_never_raises(run: TraceRun) -> str | None:
    if run.error is not None:
        where = f"after batch {len(run.steps)}" if run.steps else "at the first batch"
        return (f"the loop core or the controller raised {type(run.error).__name__} {where}: "
                f"{run.error} (the runner would stop with an internal error)")
    return None


def _outputs(run: TraceRun) -> list[tuple[Any, ...]]:
    out = []
    for s in run.steps:
        d = s.decision
        obs = None if d.result is None else d.result.observation
        to_dict = getattr(obs, "to_dict", None)
        od = to_dict() if callable(to_dict) else repr(obs)
        out.append((None if d.answer is None else d.answer.sample_seq, d.valves, od,
                    d.ctrl_seq, d.degraded, d.standing, d.events, d.stop))
    return out


def check_deterministic(run: TraceRun) -> str | None:
    again = run_trace(run.trace, run.system)
    a, b = _outputs(run), _outputs(again)
    for k, (x, y) in enumerate(zip(a, b, strict=False)):
        if x != y:
            fields = ("answer", "valves", "observation", "ctrl_seq", "degraded", "standing",
                      "events", "stop")
            name = next(f for f, u, v in zip(fields, x, y, strict=True) if u != v)
            return f"batch {k}: the same trace run twice gave different {name}"
    if len(a) != len(b) or (run.error is None) != (again.error is None) \
            or run.link_lost_ns != again.link_lost_ns:
        return "the same trace run twice ended differently"
    return None


_SWITCHES = (pt.TiltChatter, pt.StuckSwitch, pt.FootContact)
_SENSORS = (*_SWITCHES, pt.AdcNoise, pt.AdcStuck, pt.AdcSaturated)
_TIMING = (pt.DropStates, pt.DuplicateState, pt.ReorderStates, pt.LateStates, pt.SeqJump)
_DEVICE = (pt.DeviceSafe, pt.DeviceStale, pt.ReorderStates, pt.DuplicateState, pt.LateStates)

PROPERTIES: tuple[Property, ...] = (
    Property("one_behaviour_per_leg",
             "one active behaviour per leg per tick, the one the suppression order selects",
             "thesis 5.2.1-5.2.2 (tables 5.2-5.7): IDs 1..32, masks 0/1/3/7/15/31; a "
             "triggered behaviour whose mask holds the active one takes over",
             check_one_behaviour, _SENSORS),
    Property("protect_wins", "Protect wins whenever it is triggered",
             "thesis 5.2.2 (Protect, T6): the robot losing control overrides every other "
             "behaviour", check_protect_wins, _SWITCHES),
    Property("pss_sequence", "a legal PSS sequence and each leg's phases 0->3->2->1",
             "thesis 4.3 and 5.3: PSS digits LF LB RF RB, initial 0321, each firing moves "
             "every digit one phase on", check_pss, _TIMING),
    Property("wci_in_range", "the WCI is within the learner's actions; the CPP fires at most "
             "once per WCI", "thesis 4.4 and 5.3: WCI = 450 + i*15 ms, i = 1..10; the CPP "
             "never catches up", check_wci, (*_TIMING, pt.DeviceLate)),
    Property("valve_modes_and_duties", "no valve command outside its modes and duties",
             "thesis 3.4-3.5: extend / contract / lock, PWM full (100 %) or half (50 %) duty; "
             "spec.md 4 valve block", check_valves, (*_SENSORS, pt.DeviceSafe)),
    Property("actuates_only_when_armed", "nothing actuates unless the device is ARMED",
             "spec.md 5 and ARCHITECTURE.md principle 4: only an ARMED (or STALE) device is "
             "commanded; after SAFE nothing moves until re-armed", check_armed, _DEVICE),
    Property("stand_on_miss_budget", "Stand within the miss budget after misses",
             "spec.md 6 host rule, docs/safety.md: skipped + LATE samples above the budget "
             "in the window -> every valve locked", check_miss_budget,
             (pt.DeviceLate, pt.LateStates, pt.DropStates, pt.DeviceStale)),
    Property("safe_stop_on_link_loss", "the safe stop within N ticks of link loss",
             "ARCHITECTURE.md principles 4 and 7: no STATE for link_loss_s -> the one safe "
             "stop, within link_loss_s plus one read timeout", check_link_loss,
             (pt.LinkLoss, pt.DropStates)),
    Property("learner_q_finite", "the learner's Q values stay finite",
             "thesis 5.3: one-step Sarsa with alpha 0.05, gamma 0.1, rewards +-1 keeps "
             "|Q| <= 1/(1-gamma)", check_q_finite, _SENSORS),
    Property("deterministic", "the same trace twice gives the same outputs",
             "ARCHITECTURE.md principle 1: a pure, deterministic step; replay is bit-exact",
             check_deterministic, ()),
    Property("loop_never_raises", "no trace makes the loop core or the controller raise",
             "ARCHITECTURE.md principle 7: an exception in the loop is an internal error "
             "that e-stops the robot", check_never_raises, (*_TIMING, pt.DeviceSafe)),
)


def by_name(names: list[str] | None = None) -> tuple[Property, ...]:
    """The properties called ``names`` (all if None); raises KeyError naming an unknown one."""
    if not names:
        return PROPERTIES
    table = {p.name: p for p in PROPERTIES}
    missing = [n for n in names if n not in table]
    if missing:
        raise KeyError(f"unknown propert{'y' if len(missing) == 1 else 'ies'} "
                       f"{', '.join(missing)}; known: {', '.join(table)}")
    return tuple(table[n] for n in names)
