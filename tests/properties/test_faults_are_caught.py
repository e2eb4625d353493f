"""The properties can fail: each controller or loop with a known fault is caught by its property.

For every faulty system of :mod:`replay.faults` (suppression order swapped, Protect not
winning, a valve left extending after SAFE, ...), the search of ``fourphase check`` over
perturbations of a recorded session finds a trace that breaks the property named for it,
shrinks it to a short one, and the real controller and loop pass that same trace.
"""

from __future__ import annotations

import pytest

from replay.check import check_trace
from replay.engine import REAL, run_trace
from replay.faults import CAUGHT_BY, FAULTS
from replay.properties import by_name

from .corpus import trace

pytestmark = pytest.mark.properties

LEARNING = {"fault:wci_unbounded", "fault:q_diverges"}
#: faults that a perturbation exposes at once: their failures shrink to a few batches
AT_ONCE = {"fault:protect_loses", "fault:extends_after_safe", "fault:no_miss_budget",
           "fault:answers_old_samples", "fault:nondeterministic"}


@pytest.mark.parametrize("name", sorted(FAULTS), ids=lambda n: n.split(":")[1])
def test_each_known_fault_is_caught_by_its_property_on_a_short_trace(name: str) -> None:
    base = trace("sim-learn.mcap" if name in LEARNING else "run-hilsim.mcap")
    prop = by_name([CAUGHT_BY[name]])[0]
    # The search stops at the first failure; its budget is generous because Hypothesis's
    # engine is not exactly reproducible from run to run (the number of examples it takes
    # to find a fault varies with what ran before it in the process): the test is that the
    # property *can* fail, not how fast the search gets there.
    (verdict,) = check_trace(base, properties=[prop], examples=1000, seed=0,
                             system=FAULTS[name], max_len=400)
    assert verdict.failure is not None, f"{prop.name} did not catch {name}"
    failure = verdict.failure
    # shrunk: shorter than the recording, and to a few batches where nothing else is needed
    assert len(failure.trace.batches) < len(base.batches), failure.example.describe()
    if name in AT_ONCE:
        assert len(failure.trace.batches) <= 40, failure.example.describe()
    if name != "fault:nondeterministic":  # nothing else is reproducible on its own trace
        assert prop(run_trace(failure.trace, FAULTS[name])) is not None
    assert prop(run_trace(failure.trace, REAL)) is None, "the real system fails it too"


def test_every_faulty_system_names_the_property_that_must_catch_it() -> None:
    assert set(CAUGHT_BY) == set(FAULTS)
    by_name(list(CAUGHT_BY.values()))
