"""The loop's decisions without I/O: answer the newest, only an armed device, degrade, stop."""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import pytest
from hypothesis import settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, invariant, precondition, rule

from firmware_proto.messages import (
    LOCKED,
    N_VALVES,
    DeviceState,
    State,
    StateFlags,
    Valve,
    ValveMode,
)
from gateway.loop_core import LoopCore, LoopPolicy

EXTEND = tuple(Valve(ValveMode.EXTEND, 70) for _ in range(N_VALVES))
MS = 1_000_000


@dataclass
class Result:
    command: tuple[Valve, ...]
    observation: object = None


@dataclass
class Recorder:
    """A controller that commands EXTEND and remembers the sequence numbers it saw."""

    seen: list[int] = field(default_factory=list)

    def step(self, state: State) -> Result:
        self.seen.append(state.sample_seq)
        return Result(EXTEND)


def sample(seq: int, state: DeviceState = DeviceState.ARMED,
           flags: StateFlags = StateFlags.NONE) -> State:
    return State(seq * 5000, seq, (512,) * 16, 0, 0, 0, LOCKED, state, flags)


@pytest.fixture
def core() -> LoopCore:
    c = LoopCore(Recorder(), LoopPolicy(miss_window=10, miss_budget=3))
    c.new_segment(0)
    return c


def test_of_a_batch_only_the_newest_sample_is_answered_and_the_rest_are_skipped(
    core: LoopCore,
) -> None:
    d = core.on_states([sample(1), sample(2), sample(3)], 15 * MS)
    assert d.answer is not None and d.answer.sample_seq == 3
    assert [s.sample_seq for s in d.skipped] == [1, 2]
    assert d.valves == EXTEND
    assert core.stats.skipped == 2 and core.stats.answered == 1


def test_samples_from_before_the_arm_took_effect_are_not_answered_and_cost_nothing(
    core: LoopCore,
) -> None:
    d = core.on_states([sample(0, DeviceState.CONFIGURED), sample(1, DeviceState.CONFIGURED)],
                       MS)
    assert d.answer is None and d.stop is None
    assert len(d.unanswered) == 2 and core.stats.skipped == 0


def test_a_device_that_latches_safe_after_arming_ends_the_segment_with_the_reason(
    core: LoopCore,
) -> None:
    core.on_states([sample(1)], MS)
    d = core.on_states([sample(2, DeviceState.SAFE, StateFlags.LATCHED | StateFlags.WATCHDOG)],
                       2 * MS)
    assert d.answer is None
    assert d.stop == "device latched SAFE (watchdog)"
    d = core.on_states([sample(3, DeviceState.SAFE, StateFlags.LATCHED | StateFlags.ESTOP)],
                       3 * MS)
    assert d.stop == "device latched SAFE (ESTOP)"


def test_a_device_disarmed_by_someone_else_is_not_commanded(core: LoopCore) -> None:
    core.on_states([sample(1)], MS)
    d = core.on_states([sample(2, DeviceState.CONFIGURED)], 2 * MS)
    assert d.answer is None and d.stop is not None and "disarmed" in d.stop


def test_over_the_miss_budget_every_valve_is_locked_until_a_whole_window_is_clean(
    core: LoopCore,
) -> None:
    seq = 0
    d = None
    for _ in range(2):  # 2 x 2 skipped > budget 3
        d = core.on_states([sample(seq + 1), sample(seq + 2), sample(seq + 3)], seq * MS)
        seq += 3
    assert d is not None and d.degraded and d.valves == LOCKED
    assert any(kind == "degraded" for _, kind, _ in d.events)
    for _ in range(9):
        seq += 1
        d = core.on_states([sample(seq)], seq * MS)
        assert d.degraded, "still inside the window"
    seq += 1
    d = core.on_states([sample(seq)], seq * MS)
    assert not d.degraded and d.valves == EXTEND
    assert any(kind == "resumed" for _, kind, _ in d.events)


def test_device_reported_late_samples_count_against_the_budget(core: LoopCore) -> None:
    d = None
    for seq in range(1, 6):
        d = core.on_states([sample(seq, flags=StateFlags.LATE)], seq * MS)
    assert d is not None and d.degraded and core.stats.late == 5


def test_the_operators_stand_locks_every_valve_but_the_controller_keeps_time(
    core: LoopCore,
) -> None:
    core.standing = True
    d = core.on_states([sample(1)], MS)
    assert d.valves == LOCKED and d.standing
    assert isinstance(core.controller, Recorder) and core.controller.seen == [1]


def test_no_sample_for_the_link_loss_time_is_a_lost_link(core: LoopCore) -> None:
    core.on_states([sample(1)], 10 * MS)
    assert not core.link_lost(10 * MS + 400 * MS)
    assert core.link_lost(10 * MS + 501 * MS)


def test_after_a_reconnect_the_controllers_time_goes_on_by_the_gap(core: LoopCore) -> None:
    ctrl = core.controller
    assert isinstance(ctrl, Recorder)
    core.on_states([sample(100)], 100 * MS)
    core.new_segment(1_000 * MS)
    d = core.on_states([sample(0, DeviceState.CONFIGURED)], 1_001 * MS)
    assert d.answer is None
    d = core.on_states([sample(3)], 1_100 * MS)  # 1 s after the last answer = 200 periods
    assert d.ctrl_seq == 300 and ctrl.seen == [100, 300]
    d = core.on_states([sample(4)], 1_105 * MS)
    assert d.ctrl_seq == 301
    assert core.segment == 1


def test_gaps_in_sample_seq_are_counted_as_lost(core: LoopCore) -> None:
    core.on_states([sample(1)], MS)
    core.on_states([sample(5)], 2 * MS)
    assert core.stats.lost == 3


class LoopSafety(RuleBasedStateMachine):
    """Whatever the device reports, in whatever batches: the loop's safety rules hold."""

    def __init__(self) -> None:
        super().__init__()
        self.ctrl = Recorder()
        self.core = LoopCore(self.ctrl, LoopPolicy(miss_window=8, miss_budget=2))
        self.t = 0
        self.seq = 0
        self.core.new_segment(0)
        self.last = None

    @rule(n=st.integers(1, 4),
          state=st.sampled_from(list(DeviceState)),
          flags=st.sets(st.sampled_from([StateFlags.LATE, StateFlags.STALE, StateFlags.LATCHED,
                                         StateFlags.WATCHDOG, StateFlags.ESTOP])),
          stand=st.booleans())
    def batch(self, n: int, state: DeviceState, flags: set[StateFlags], stand: bool) -> None:
        f = StateFlags.NONE
        for x in flags:
            f |= x
        self.core.standing = stand
        states = []
        for _ in range(n):
            self.seq += 1
            states.append(sample(self.seq, state, f))
        self.t += n * 5 * MS
        seen_before = len(self.ctrl.seen)
        d = self.core.on_states(states, self.t)
        self.last = d
        if d.answer is not None:
            assert d.answer is states[-1], "only the newest sample is answered"
            assert d.answer.state in (DeviceState.ARMED, DeviceState.STALE), \
                "nothing is commanded unless the device is armed"
            if d.degraded or stand:
                assert d.valves == LOCKED
            assert len(self.ctrl.seen) == seen_before + 1
        else:
            assert d.valves is None and len(self.ctrl.seen) == seen_before
        if state not in (DeviceState.ARMED, DeviceState.STALE):
            assert d.answer is None

    @precondition(lambda self: self.core.segment < 5)
    @rule()
    def reconnect(self) -> None:
        self.t += 300 * MS
        self.seq = 0
        self.core.new_segment(self.t)

    @invariant()
    def the_controller_only_ever_sees_time_move_forward(self) -> None:
        seen = self.ctrl.seen
        assert all(b > a for a, b in itertools.pairwise(seen))

    @invariant()
    def counts_add_up(self) -> None:
        s = self.core.stats
        assert s.answered == len(self.ctrl.seen)
        assert s.degraded + s.standing <= s.answered


TestLoopSafety = LoopSafety.TestCase
TestLoopSafety.settings = settings(max_examples=60, stateful_step_count=30, deadline=None)


# ---------------------------------------------------------------------- older samples
@dataclass
class Forward:
    """A controller that fails if it is ever handed a sample not newer than the last."""

    seqs: list[int] = field(default_factory=list)

    def step(self, state: State) -> Result:
        if self.seqs and state.sample_seq <= self.seqs[-1]:
            raise AssertionError(f"sample {state.sample_seq} after {self.seqs[-1]}")
        self.seqs.append(state.sample_seq)
        return Result(EXTEND)


def forward_core() -> tuple[LoopCore, Forward]:
    seen = Forward()
    c = LoopCore(seen, LoopPolicy())
    c.new_segment(0)
    return c, seen


def test_a_reordered_older_sample_is_not_answered_and_is_counted_stale() -> None:
    c, seen = forward_core()
    c.on_states([sample(1)], 5 * MS)
    d = c.on_states([sample(0)], 6 * MS)
    assert d.answer is None and d.unanswered == (d.unanswered[0],)
    assert c.stats.stale == 1 and seen.seqs == [1]
    assert c.on_states([sample(2)], 10 * MS).answer == sample(2)


def test_a_duplicated_sample_is_answered_once() -> None:
    c, seen = forward_core()
    assert c.on_states([sample(5)], 5 * MS).answer is not None
    assert c.on_states([sample(5)], 6 * MS).answer is None
    assert seen.seqs == [5] and c.stats.stale == 1 and c.stats.skipped == 0


def test_a_new_segment_may_start_its_samples_from_zero_again() -> None:
    c, seen = forward_core()
    c.on_states([sample(900)], 5 * MS)
    c.new_segment(100 * MS)
    assert c.on_states([sample(0)], 101 * MS).answer is not None
    assert c.stats.stale == 0 and len(seen.seqs) == 2
