"""The Central Pattern Producer: the PSS sequence and its timing."""

from __future__ import annotations

import itertools

import pytest

from gateway.controller.cpp import PSS_LEG_ORDER, CentralPatternProducer, next_pss
from gateway.exceptions import ControllerError
from gateway.robot import LEG_NAMES, LEGAL_PSS


def fire_times(cpp: CentralPatternProducer, interval: int, ticks: int) -> list[tuple[int, str]]:
    out = []
    for now in range(ticks):
        if cpp.tick(now):
            out.append((now, cpp.pss))
            cpp.schedule(now, interval)
    return out


def test_the_pss_cycles_through_the_four_legal_sets_from_0321() -> None:
    cpp = CentralPatternProducer("0321")
    fired = fire_times(cpp, 100, 100 * 40)
    assert [p for _, p in fired[:5]] == ["0321", "3210", "2103", "1032", "0321"]
    assert all(p == LEGAL_PSS[i % 4] for i, (_, p) in enumerate(fired))
    assert len(fired) == 40


def test_every_leg_runs_its_phases_0_3_2_1_over_many_cycles() -> None:
    cpp = CentralPatternProducer("0321")
    per_leg: dict[str, list[int]] = {n: [] for n in LEG_NAMES}
    for now in range(0, 50 * 7, 1):
        if cpp.tick(now):
            cpp.schedule(now, 7)
            for name, phase in zip(LEG_NAMES, cpp.phases, strict=True):
                per_leg[name].append(phase)
    for seq in per_leg.values():
        assert len(seq) == 50
        for a, b in itertools.pairwise(seq):
            assert b == (a + 3) % 4  # 0 -> 3 -> 2 -> 1 -> 0


def test_legs_enter_phase_0_in_the_order_lf_rb_rf_lb() -> None:
    cpp = CentralPatternProducer("0321")
    order = []
    for now in range(8):
        assert cpp.tick(now)
        cpp.schedule(now, 1)
        order.append(LEG_NAMES[cpp.phases.index(0)])
    assert order == ["LF", "RB", "RF", "LB"] * 2


def test_pss_digits_are_ordered_lf_lb_rf_rb() -> None:
    cpp = CentralPatternProducer("0321")
    cpp.tick(0)
    assert PSS_LEG_ORDER == ("LF", "LB", "RF", "RB")
    phases = dict(zip(LEG_NAMES, cpp.phases, strict=True))
    assert phases == {"LF": 0, "LB": 3, "RF": 2, "RB": 1}


def test_the_cpp_fires_once_per_interval_exactly() -> None:
    cpp = CentralPatternProducer("0321")
    times = [t for t, _ in fire_times(cpp, 93, 1000)]
    assert times == list(range(0, 1000, 93))


def test_skipped_ticks_fire_once_late_and_never_catch_up() -> None:
    cpp = CentralPatternProducer("0321")
    assert cpp.tick(0)
    cpp.schedule(0, 10)
    assert not cpp.tick(5)
    assert cpp.tick(37) and cpp.pss == "3210"  # 3.7 intervals later: one firing
    cpp.schedule(37, 10)
    assert not cpp.tick(46) and cpp.tick(47) and cpp.pss == "2103"


def test_next_pss_and_bad_inputs() -> None:
    assert [next_pss(p) for p in LEGAL_PSS] == [*LEGAL_PSS[1:], LEGAL_PSS[0]]
    with pytest.raises(ControllerError, match="not a legal PSS"):
        next_pss("0000")
    with pytest.raises(ControllerError, match="not legal"):
        CentralPatternProducer("1234")
    cpp = CentralPatternProducer("2103")
    assert cpp.tick(0) and cpp.pss == "2103"
    with pytest.raises(ControllerError, match="at least 1 tick"):
        cpp.schedule(0, 0)
