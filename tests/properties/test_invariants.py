"""Each named invariant holds on perturbations of every recorded session of the corpus.

One Hypothesis property per invariant: a perturbed trace (a window of a recorded session,
with dropped, duplicated, reordered and late STATEs, sequence jumps, sensor faults, device
LATE / STALE / SAFE and link-loss windows) is run through the controller and the runner's
decision logic without I/O, and the invariant must hold on the run.
"""

from __future__ import annotations

import pytest
from hypothesis import given

from replay.engine import run_trace
from replay.perturb import Perturbed
from replay.properties import PROPERTIES, Property, by_name
from replay.trace import Trace

from .corpus import CI, examples

pytestmark = pytest.mark.properties


def holds(prop: Property, case: tuple[Trace, Perturbed]) -> None:
    base, ex = case
    msg = prop(run_trace(ex.build(base)))
    assert msg is None, f"{prop.name}: {msg}\n  example: {ex.describe()}"


_TESTED: list[str] = []


def _test(name: str):  # type: ignore[no-untyped-def]
    prop = by_name([name])[0]
    _TESTED.append(name)

    @CI
    @given(examples(prop.exercises))
    def test(case: tuple[Trace, Perturbed]) -> None:
        holds(prop, case)

    test.__doc__ = f"{prop.title} ({prop.guards})"
    return test


test_one_active_behaviour_per_leg_the_one_the_suppression_order_selects = _test(
    "one_behaviour_per_leg")
test_protect_wins_whenever_it_is_triggered = _test("protect_wins")
test_the_pss_sequence_is_legal_and_each_leg_goes_0_3_2_1 = _test("pss_sequence")
test_the_wci_stays_within_the_learners_actions = _test("wci_in_range")
test_no_valve_is_commanded_outside_its_modes_and_duties = _test("valve_modes_and_duties")
test_nothing_actuates_unless_the_device_is_armed = _test("actuates_only_when_armed")
test_the_loop_stands_within_the_miss_budget_after_misses = _test("stand_on_miss_budget")
test_the_safe_stop_comes_within_n_ticks_of_link_loss = _test("safe_stop_on_link_loss")
test_the_learners_q_values_stay_finite = _test("learner_q_finite")
test_the_same_perturbed_trace_twice_gives_the_same_outputs = _test("deterministic")
test_no_trace_makes_the_loop_raise = _test("loop_never_raises")


def test_every_property_has_its_own_test() -> None:
    assert sorted(_TESTED) == sorted(p.name for p in PROPERTIES)


def test_every_property_holds_on_every_recorded_session_unperturbed() -> None:
    from .corpus import NAMES, trace

    for name in NAMES:
        run = run_trace(trace(name))
        for prop in PROPERTIES:
            assert prop(run) is None, f"{name}: {prop.name}: {prop(run)}"
