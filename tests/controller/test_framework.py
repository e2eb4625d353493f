"""The generic Subsumption framework: arbitration, executor semantics, stage timeouts."""

from __future__ import annotations

import dataclasses
import itertools

import pytest

from gateway.controller.behaviours import BEHAVIOUR_NAMES, LegContext, build_leg
from gateway.controller.framework import Action, Behaviour, Executor, Program, Stage, Subsumption
from gateway.exceptions import ControllerError
from gateway.robot import load_robot


class Ctx:
    """A context whose trigger conditions are set directly as a bitmask of behaviour IDs."""

    def __init__(self) -> None:
        self.conditions = 0
        self.flag = False
        self.events: list[str] = []


def bit_trigger(bit: int):  # type: ignore[no-untyped-def]
    return lambda c: bool(c.conditions & bit)


def long_program(name: str, ticks: int = 1000) -> Program[Ctx, str]:
    return Program(name, (Stage("only", lambda c: name, None, ticks),))


def walking_leg_with_bit_triggers() -> Subsumption[Ctx, str]:
    """The real leg behaviours' IDs, masks and order, with directly settable triggers."""
    leg = build_leg(load_robot(), load_robot().legs[0])
    behaviours = tuple(
        Behaviour(b.name, b.id, b.mask, bit_trigger(b.id), Action(long_program(b.name)))
        for b in leg.behaviours
    )
    return Subsumption("leg", behaviours, Executor("idle"))


def test_the_leg_behaviours_have_the_thesis_ids_masks_and_order() -> None:
    leg = build_leg(load_robot(), load_robot().legs[0])
    table = [(b.name, b.id, b.mask) for b in leg.behaviours]
    assert table == [
        ("Stand", 1, 0),
        ("Backward", 2, 1),
        ("Forward", 4, 3),
        ("Balance", 8, 7),
        ("LegDown", 16, 15),
        ("Protect", 32, 31),
    ]
    assert {b.id: b.name for b in leg.behaviours} == BEHAVIOUR_NAMES


def expected_winner(conditions: int, active: int) -> int:
    """The thesis rule: the highest-priority triggered behaviour whose mask holds the active."""
    masks = {1: 0, 2: 1, 4: 3, 8: 7, 16: 15, 32: 31}
    winner = active
    for bid in sorted(masks, reverse=True):
        if conditions & bid and bid != active and (active == 0 or masks[bid] & active):
            return bid
    return winner


@pytest.mark.parametrize("active", [0, 1, 2, 4, 8, 16, 32])
def test_arbitration_table_is_exhaustively_the_mask_rule(active: int) -> None:
    sub = walking_leg_with_bit_triggers()
    by_id = {b.id: b for b in sub.behaviours}
    ctx = Ctx()
    for conditions in range(64):
        ctx.conditions = conditions
        winner = sub.arbitrate(ctx, by_id.get(active))
        assert sub.fired == conditions
        got = 0 if winner is None else winner.id
        assert got == expected_winner(conditions, active), (conditions, active)


def test_arbitration_through_step_installs_the_winner_in_the_executor() -> None:
    sub = walking_leg_with_bit_triggers()
    ctx = Ctx()
    for active_name, conditions in itertools.product(BEHAVIOUR_NAMES.values(), range(64)):
        sub.reset()
        ctx.conditions = sub.by_name(active_name).id
        sub.step(ctx, 0)
        assert sub.active is sub.by_name(active_name)
        ctx.conditions = conditions
        out = sub.step(ctx, 1)
        want = expected_winner(conditions, sub.by_name(active_name).id)
        assert sub.active is not None and sub.active.id == want
        assert out == BEHAVIOUR_NAMES[want]


def test_retriggering_the_active_behaviour_does_not_restart_its_program() -> None:
    stages: tuple[Stage[Ctx, str], ...] = (
        Stage("one", lambda c: "one", None, 3),
        Stage("two", lambda c: "two", None, 3),
    )
    b = Behaviour("B", 1, 0, lambda c: True, Action(Program("P", stages)))
    sub = Subsumption("s", (b,), Executor("idle"))
    ctx = Ctx()
    outs = [sub.step(ctx, t) for t in range(6)]
    assert outs == ["one", "one", "one", "two", "two", "two"]


def test_executor_completion_clears_the_active_behaviour() -> None:
    ctx = Ctx()
    finished: list[bool] = []
    b = Behaviour(
        "B",
        1,
        0,
        bit_trigger(1),
        Action(long_program("B", 2)),
        on_finish=lambda c, timed_out: finished.append(timed_out),
    )
    sub = Subsumption("s", (b,), Executor("idle"))
    ctx.conditions = 1
    assert sub.step(ctx, 0) == "B"
    ctx.conditions = 0
    assert sub.step(ctx, 1) == "B"
    assert sub.active is b
    active_after = _active(sub, ctx, 2)
    assert active_after is None and sub.finished is b and finished == [False]
    assert sub.step(ctx, 3) == "idle" and sub.finished is None


def _active(sub: Subsumption[Ctx, str], ctx: Ctx, now: int) -> Behaviour[Ctx, str] | None:
    assert sub.step(ctx, now) == "idle"
    return sub.active


def test_after_completion_the_next_triggered_behaviour_takes_over_in_the_same_tick() -> None:
    ctx = Ctx()
    low = Behaviour("low", 1, 0, bit_trigger(1), Action(long_program("low")))
    high = Behaviour("high", 2, 1, bit_trigger(2), Action(long_program("high", 1)))
    sub = Subsumption("s", (low, high), Executor("idle"))
    ctx.conditions = 3
    assert sub.step(ctx, 0) == "high"
    ctx.conditions = 1
    assert sub.step(ctx, 1) == "low" and sub.active is low and sub.finished is high


def test_a_behaviour_finishing_again_in_the_same_tick_is_not_restarted() -> None:
    ctx = Ctx()
    instant: Program[Ctx, str] = Program("instant", (Stage("x", lambda c: "x", lambda c: True, 5),))
    b = Behaviour("b", 1, 0, lambda c: True, Action(instant))
    sub = Subsumption("s", (b,), Executor("idle"))
    assert sub.step(ctx, 0) == "idle" and sub.active is None


def test_a_stage_with_a_condition_that_runs_out_of_time_reports_the_timeout() -> None:
    ctx = Ctx()
    seen: list[bool] = []
    program: Program[Ctx, str] = Program(
        "p", (Stage("wait", lambda c: "wait", lambda c: c.flag, 4),)
    )
    b = Behaviour("b", 1, 0, bit_trigger(1), Action(program), on_finish=lambda c, t: seen.append(t))
    sub = Subsumption("s", (b,), Executor("idle"))
    ctx.conditions = 1
    outs = [sub.step(ctx, t) for t in range(3)]
    ctx.conditions = 0
    outs += [sub.step(ctx, t) for t in range(3, 6)]
    assert outs == ["wait"] * 4 + ["idle"] * 2
    assert seen == [True]


def test_a_completion_condition_ends_a_stage_before_its_timeout() -> None:
    ctx = Ctx()
    program: Program[Ctx, str] = Program(
        "p",
        (
            Stage("wait", lambda c: "wait", lambda c: c.flag, 100),
            Stage("then", lambda c: "then", None, 100),
        ),
    )
    ex: Executor[Ctx, str] = Executor("idle")
    ex.load(program, 0)
    assert not ex.run(ctx, 0) and ex.output == "wait"
    ctx.flag = True
    assert not ex.run(ctx, 1) and ex.output == "then" and ex.index == 1 and not ex.timed_out


def test_skipped_ticks_count_against_stage_timeouts() -> None:
    ex: Executor[Ctx, str] = Executor("idle")
    ex.load(long_program("p", 10), 0)
    assert not ex.run(Ctx(), 9)
    assert ex.run(Ctx(), 10)


def test_the_active_program_is_overwritten_by_a_suppressing_behaviour() -> None:
    ctx = Ctx()
    events: list[str] = []
    low = Behaviour(
        "low",
        1,
        0,
        bit_trigger(1),
        Action(long_program("low")),
        on_finish=lambda c, t: events.append("low finished"),
    )
    high = Behaviour(
        "high",
        2,
        1,
        bit_trigger(2),
        Action(long_program("high")),
        on_start=lambda c: events.append("high started"),
    )
    sub = Subsumption("s", (low, high), Executor("idle"))
    ctx.conditions = 1
    sub.step(ctx, 0)
    ctx.conditions = 3
    assert sub.step(ctx, 1) == "high"
    assert events == ["high started"]  # suppression is not completion


def test_invalid_behaviour_sets_are_rejected_with_clear_errors() -> None:
    prog = Action(long_program("p"))
    with pytest.raises(ControllerError, match="not a single bit"):
        Behaviour("x", 3, 0, bit_trigger(1), prog)
    with pytest.raises(ControllerError, match="suppresses itself"):
        Behaviour("x", 2, 2, bit_trigger(1), prog)
    a = Behaviour("a", 1, 0, bit_trigger(1), prog)
    with pytest.raises(ControllerError, match="used twice"):
        Subsumption("s", (a, dataclasses.replace(a, name="b")), Executor("idle"))
    with pytest.raises(ControllerError, match="unknown ids"):
        Subsumption("s", (dataclasses.replace(a, id=2, mask=4),), Executor("idle"))
    with pytest.raises(ControllerError, match=">= 1 tick"):
        Stage("s", lambda c: 0, None, 0)
    with pytest.raises(ControllerError, match="no stages"):
        Program("p", ())
    with pytest.raises(ControllerError, match="select"):
        Action((long_program("a"), long_program("b")))


def test_leg_context_is_what_the_walking_triggers_read() -> None:
    leg = build_leg(load_robot(), load_robot().legs[0])
    ctx = LegContext()
    ctx.owed, ctx.phase = True, 0
    assert leg.by_name("Forward").trigger(ctx) and not leg.by_name("Backward").trigger(ctx)
    ctx.phase = 2
    assert leg.by_name("Backward").trigger(ctx) and not leg.by_name("Forward").trigger(ctx)
    ctx.tilt, ctx.foot = True, True
    assert leg.by_name("Balance").trigger(ctx) and not leg.by_name("LegDown").trigger(ctx)
    ctx.foot = False
    assert leg.by_name("LegDown").trigger(ctx) and not leg.by_name("Balance").trigger(ctx)
