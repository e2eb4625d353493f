"""The six leg behaviours: their stage programs, completion conditions and timeouts."""

from __future__ import annotations

import pytest

from firmware_proto.messages import Valve, ValveMode
from gateway.controller.behaviours import LegContext, Out, build_leg
from gateway.controller.framework import Subsumption
from gateway.robot import RobotDescription, load_robot

ROBOT = load_robot()
T = ROBOT.ticks
TMO = ROBOT.timeouts
FULL, HALF = ROBOT.duty.full, ROBOT.duty.half
L = Valve(ValveMode.LOCK, 0)
EF, CF = Valve(ValveMode.EXTEND, FULL), Valve(ValveMode.CONTRACT, FULL)
EH, CH = Valve(ValveMode.EXTEND, HALF), Valve(ValveMode.CONTRACT, HALF)


def leg(name: str = "LF", robot: RobotDescription = ROBOT) -> Subsumption[LegContext, Out]:
    return build_leg(robot, robot.leg(name))


def standing(p: float = 0.0, leg_name: str = "LF") -> LegContext:
    c = LegContext()
    c.a = c.b = ROBOT.gait.stance
    c.d = ROBOT.gait.delta_neutral
    c.p = p
    c.g = ROBOT.leg(leg_name).swing_to_gamma(p)
    c.foot = True
    return c


def scheduled(p: float, phase: int, cycle: int = 1) -> LegContext:
    """A standing leg at swing position ``p`` that the CPP has just given ``phase``."""
    c = standing(p)
    c.owed, c.phase, c.cycle = True, phase, cycle
    return c


def trace(
    sub: Subsumption[LegContext, Out], ctx: LegContext, ticks: int, start: int = 0
) -> list[tuple[str, str, Out]]:
    out = []
    for t in range(start, start + ticks):
        o = sub.step(ctx, t)
        stage = sub.executor.stage
        out.append(
            ("" if sub.active is None else sub.active.name, "" if stage is None else stage.name, o)
        )
    return out


def runs(rows: list[tuple[str, str, Out]]) -> list[tuple[str, str, int]]:
    """Run-length encoding of (behaviour, stage)."""
    out: list[tuple[str, str, int]] = []
    for b, s, _ in rows:
        if out and out[-1][:2] == (b, s):
            out[-1] = (b, s, out[-1][2] + 1)
        else:
            out.append((b, s, 1))
    return out


def test_stand_locks_every_cylinder_and_is_reissued_after_its_timeout() -> None:
    sub = leg()
    ctx = standing()
    rows = trace(sub, ctx, T(TMO.stand) + 5)
    assert {r[2] for r in rows} == {(L, L, L, L)}
    assert {r[0] for r in rows} == {"Stand"}
    assert sub.executor.since == T(TMO.stand)  # restarted, without an idle tick


def test_forward_runs_prepare_swing_finish_with_thesis_outputs() -> None:
    sub = leg("LF")
    ctx = scheduled(0.0, phase=0)
    rows = trace(sub, ctx, 1)
    assert rows[0][:2] == ("Forward", "prepare") and rows[0][2] == (EF, EF, L, EF)
    rows = trace(sub, ctx, T(TMO.forward_prepare), start=1)
    assert rows[-1][1] == "swing"  # the prepare push is timed
    assert rows[-1][2] == (CF, CF, EF, L)  # lift α β, γ full duty forward (front leg)
    ctx.a = ctx.b = ROBOT.gait.lift - 0.01
    assert sub.step(ctx, 14)[:2] == (L, L)  # lifted enough: α β hold
    ctx.p = ROBOT.gait.d  # at position d: swing done
    ctx.foot = False
    ctx.d = 0.9
    assert sub.step(ctx, 15) == (EH, EH, L, CH)
    assert sub.executor.stage is not None and sub.executor.stage.name == "finish"
    ctx.foot = True  # touch down: Forward complete, the latch is settled, Stand takes over
    assert sub.step(ctx, 16) == (L, L, L, L)
    assert sub.finished is not None and sub.finished.name == "Forward"
    assert not sub.finished_timed_out and ctx.completed and not ctx.owed
    assert sub.active is not None and sub.active.name == "Stand"


def test_a_back_leg_swings_forward_by_contracting_gamma() -> None:
    sub = leg("LB")
    ctx = standing(0.0, "LB")
    ctx.owed, ctx.phase = True, 0
    trace(sub, ctx, T(TMO.forward_prepare) + 1)
    assert sub.executor.stage is not None and sub.executor.stage.name == "swing"
    assert sub.executor.output[2] == CF


@pytest.mark.parametrize(("leg_name", "back"), [("LF", CH), ("RF", CH), ("LB", EH), ("RB", EH)])
@pytest.mark.parametrize(
    ("phase", "start", "target"), [(3, 1.0, 0.667), (2, 0.667, 0.333), (1, 0.333, 0.0)]
)
def test_backward_moves_one_unit_back_with_the_foot_on_the_ground(
    leg_name: str, back: Valve, phase: int, start: float, target: float
) -> None:
    sub = leg(leg_name)
    ctx = standing(start, leg_name)
    ctx.owed, ctx.phase = True, phase
    out = sub.step(ctx, 0)
    assert sub.active is not None and sub.active.name == "Backward"
    assert sub.executor.program is not None and sub.executor.program.tag == phase
    assert out == (L, L, back, L)
    ctx.foot = False  # foot lost: α β extend to keep it on the ground
    assert sub.step(ctx, 1) == (EH, EH, back, L)
    ctx.foot = True
    ctx.p = target  # one unit done
    sub.step(ctx, 2)
    assert sub.finished is not None and sub.finished.name == "Backward" and ctx.completed


@pytest.mark.parametrize(("leg_name", "back"), [("LF", CH), ("LB", EH)])
def test_a_backward_push_keeps_its_pace_locking_while_ahead_and_driving_while_behind(
    leg_name: str, back: Valve
) -> None:
    pace = ROBOT.gait.push_rate / ROBOT.tick_hz  # swing fraction per tick
    sub = leg(leg_name)
    ctx = standing(1.0, leg_name)
    ctx.owed, ctx.phase = True, 3
    assert sub.step(ctx, 0) == (L, L, back, L)  # drives from its first tick
    ctx.pushed, ctx.p = 1, 1.0 - 10 * pace  # gravity helped: far ahead of the pace
    assert sub.step(ctx, 1) == (L, L, L, L)
    ctx.pushed = 20  # the pace has caught up and passed it
    assert sub.step(ctx, 2) == (L, L, back, L)
    assert sub.active is not None and sub.active.name == "Backward" and not ctx.completed


@pytest.mark.parametrize(
    ("corner", "out"), [(1, (EH, EH, L, L)), (-1, (CH, CH, L, L)), (0, (L, L, L, L))]
)
def test_balance_extends_a_low_corner_and_contracts_a_high_one(corner: int, out: Out) -> None:
    sub = leg()
    ctx = standing()
    ctx.tilt, ctx.corner = True, corner
    assert sub.step(ctx, 0) == out and sub.active is not None and sub.active.name == "Balance"
    ctx.corner = -corner if corner else 1
    sub.step(ctx, 1)
    assert sub.finished is not None and sub.finished.name == "Balance"


def test_legdown_extends_until_the_foot_touches() -> None:
    sub = leg()
    ctx = standing()
    ctx.tilt, ctx.foot = True, False
    assert sub.step(ctx, 0) == (EF, EF, L, L)
    assert sub.active is not None and sub.active.name == "LegDown"
    ctx.foot = True
    ctx.tilt = False
    sub.step(ctx, 1)
    assert sub.finished is not None and sub.finished.name == "LegDown"


def test_protect_drives_every_joint_to_the_safe_posture() -> None:
    sub = leg("LF")
    ctx = standing(0.0)
    ctx.a, ctx.b, ctx.d = 0.2, 0.95, 0.1
    ctx.protect = True
    assert sub.step(ctx, 0) == (EF, CF, EF, EF)
    g = ROBOT.gait
    ctx.a = ctx.b = g.stance
    ctx.g = ROBOT.leg("LF").swing_to_gamma(g.safe_swing)
    ctx.d = g.delta_neutral
    ctx.protect = False
    assert sub.step(ctx, 1) == (L, L, L, L)
    assert sub.finished is not None and sub.finished.name == "Protect"


@pytest.mark.parametrize("active", ["Stand", "Backward", "Forward", "Balance", "LegDown"])
def test_protect_pre_empts_every_other_behaviour(active: str) -> None:
    sub = leg()
    ctx = standing(0.0)  # away from the safe posture (swing 0.5), so Protect has work to do
    if active == "Backward":
        ctx.owed, ctx.phase = True, 3
    elif active == "Forward":
        ctx.owed, ctx.phase = True, 0
    elif active == "Balance":
        ctx.tilt, ctx.corner = True, 1
    elif active == "LegDown":
        ctx.tilt, ctx.foot = True, False
    sub.step(ctx, 0)
    assert sub.active is not None and sub.active.name == active
    ctx.protect = True
    sub.step(ctx, 1)
    assert sub.active is not None and sub.active.name == "Protect"


def test_forward_suppressed_by_balance_resumes_once_balance_is_done() -> None:
    sub = leg()
    ctx = scheduled(0.0, phase=0)
    sub.step(ctx, 0)
    ctx.tilt, ctx.corner = True, 1
    sub.step(ctx, 1)
    assert sub.active is not None and sub.active.name == "Balance" and ctx.owed
    ctx.tilt, ctx.corner = False, 0
    sub.step(ctx, 2)
    assert sub.active is not None and sub.active.name == "Forward"


def test_a_forward_still_running_at_the_next_firing_finishes_before_backward() -> None:
    sub = leg()
    ctx = scheduled(0.0, phase=0)
    sub.step(ctx, 0)
    ctx.phase, ctx.cycle = 3, 2  # the CPP fired again: phase 3, latch set
    sub.step(ctx, 1)
    assert sub.active is not None and sub.active.name == "Forward"  # Backward can't suppress
    ctx.p, ctx.foot = 1.0, True
    trace(sub, ctx, T(TMO.forward_prepare) + 1, start=2)
    assert sub.active is not None and sub.active.name == "Backward" and ctx.owed
    assert sub.executor.program is not None and sub.executor.program.tag == 3
    assert not ctx.completed  # the Forward ended, but not in the cycle that scheduled it


def stage_runs(sub: Subsumption[LegContext, Out], ctx: LegContext, ticks: int):  # type: ignore[no-untyped-def]
    return runs(trace(sub, ctx, ticks))


def test_every_forward_stage_ends_at_its_timeout_when_its_condition_never_holds() -> None:
    sub = leg()
    ctx = standing(0.0)
    ctx.foot = False  # finish never touches down; the swing never reaches d (p stays 0)
    ctx.owed, ctx.phase, ctx.cycle = True, 0, 1
    got = stage_runs(sub, ctx, 200)
    assert got[:4] == [
        ("Forward", "prepare", T(TMO.forward_prepare)),
        ("Forward", "swing", T(TMO.forward_swing)),
        ("Forward", "finish", T(TMO.forward_finish)),
        (
            "Stand",
            "lock",
            200 - T(TMO.forward_prepare) - T(TMO.forward_swing) - T(TMO.forward_finish),
        ),
    ]
    assert not ctx.owed and ctx.completed  # ended (by timeout) in its cycle: no retry


@pytest.mark.parametrize("phase", [1, 2, 3])
def test_the_backward_stage_ends_at_its_timeout(phase: int) -> None:
    sub = leg()
    ctx = standing(0.5 if phase != 2 else 0.9)  # never within tolerance of the target
    ctx.p = {1: 0.5, 2: 0.9, 3: 0.2}[phase]
    ctx.owed, ctx.phase, ctx.cycle = True, phase, 1
    got = stage_runs(sub, ctx, T(TMO.backward) + 3)
    assert got[0] == ("Backward", "push", T(TMO.backward)) and got[1][0] == "Stand"
    assert ctx.completed and not ctx.owed


@pytest.mark.parametrize("corner", [1, 0, -1])
def test_the_balance_stage_ends_at_its_timeout_and_restarts_while_tilted(corner: int) -> None:
    sub = leg()
    ctx = standing()
    ctx.tilt, ctx.corner = True, corner
    timeouts = []
    for t in range(3 * T(TMO.balance)):
        sub.step(ctx, t)
        if sub.finished is not None:
            timeouts.append((t, sub.finished_timed_out))
        assert sub.active is not None and sub.active.name == "Balance"
    assert timeouts == [(T(TMO.balance), True), (2 * T(TMO.balance), True)]


def test_the_legdown_stage_ends_at_its_timeout() -> None:
    sub = leg()
    ctx = standing()
    ctx.tilt, ctx.foot = True, False
    ends = []
    for t in range(T(TMO.legdown) + 1):
        sub.step(ctx, t)
        if sub.finished is not None:
            ends.append((t, sub.finished.name, sub.finished_timed_out))
    assert ends == [(T(TMO.legdown), "LegDown", True)]


def test_the_protect_stage_ends_at_its_timeout() -> None:
    sub = leg()
    ctx = standing()
    ctx.a = 0.0  # never reaches the safe posture
    ctx.protect = True
    ends = []
    for t in range(T(TMO.protect) + 1):
        sub.step(ctx, t)
        if sub.finished is not None:
            ends.append((t, sub.finished.name, sub.finished_timed_out))
    assert ends == [(T(TMO.protect), "Protect", True)]


def test_a_forward_restarted_in_its_cycle_does_not_push_alpha_beta_out_again() -> None:
    sub = leg()
    ctx = scheduled(0.0, phase=0)
    assert sub.step(ctx, 0) == (EF, EF, L, EF)  # the first prepare pushes α β δ out
    ctx.tilt, ctx.corner = True, 1
    sub.step(ctx, 1)
    assert sub.active is not None and sub.active.name == "Balance"
    ctx.tilt, ctx.corner = False, 0
    out = sub.step(ctx, 2)  # Forward again, in the same cycle: only δ shifts the weight
    assert sub.active is not None and sub.active.name == "Forward"
    assert sub.executor.stage is not None and sub.executor.stage.name == "prepare"
    assert out == (L, L, L, EF)
    ctx.owed, ctx.cycle = True, 2  # a Forward of a later cycle prepares in full again
    ctx.completed = False
    sub.executor.clear()
    sub.active = None
    assert sub.step(ctx, 3) == (EF, EF, L, EF)


def test_a_backward_push_resumed_after_balance_in_its_cycle_keeps_its_stall_timer() -> None:
    sub = leg()
    ctx = scheduled(1.0, phase=3)
    sub.step(ctx, 0)
    assert sub.active is not None and sub.active.name == "Backward"
    ctx.still = T(TMO.stall) - 2  # the push has hardly moved the swing for a while
    ctx.tilt, ctx.corner = True, 1
    sub.step(ctx, 1)
    assert sub.active is not None and sub.active.name == "Balance"
    ctx.tilt, ctx.corner = False, 0
    sub.step(ctx, 2)  # the same cycle's push goes on ...
    assert sub.active is not None and sub.active.name == "Backward"
    assert ctx.still == T(TMO.stall) - 2  # ... with its stall timer, not a fresh one
    ctx.still = T(TMO.stall)
    assert sub.step(ctx, 3) == (L, L, L, L)
    assert sub.active is not None and sub.active.name == "Stand"


def test_a_backward_push_of_a_new_cycle_starts_a_fresh_stall_timer() -> None:
    sub = leg()
    ctx = scheduled(1.0, phase=3)
    ctx.still = T(TMO.stall) - 2
    sub.step(ctx, 0)
    assert sub.active is not None and sub.active.name == "Backward"
    assert ctx.still == 0 and ctx.p_ref == 1.0


def test_the_swing_ends_on_position_d_itself() -> None:
    sub = leg()
    ctx = scheduled(0.0, phase=0)
    trace(sub, ctx, T(TMO.forward_prepare) + 1)
    t = T(TMO.forward_prepare) + 1
    ctx.p = ROBOT.gait.d - ROBOT.gait.tolerance / 2  # within tolerance, but short of d
    sub.step(ctx, t)
    assert sub.executor.stage is not None and sub.executor.stage.name == "swing"
    ctx.p, ctx.foot = ROBOT.gait.d, False
    sub.step(ctx, t + 1)
    assert sub.executor.stage is not None and sub.executor.stage.name == "finish"


def test_a_stalled_backward_push_gives_up_and_the_leg_stands() -> None:
    sub = leg()
    ctx = scheduled(1.0, phase=3)
    sub.step(ctx, 0)
    assert sub.active is not None and sub.active.name == "Backward"
    ctx.still = T(TMO.stall) - 1  # the swing has not moved for almost the stall time
    sub.step(ctx, 1)
    assert sub.active is not None and sub.active.name == "Backward"
    ctx.still = T(TMO.stall)
    assert sub.step(ctx, 2) == (L, L, L, L)
    assert sub.finished is not None and sub.finished.name == "Backward"
    assert not sub.finished_timed_out  # it ended on its condition, not its timeout
    assert sub.active is not None and sub.active.name == "Stand" and ctx.completed
