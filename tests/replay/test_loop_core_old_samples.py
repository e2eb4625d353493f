"""The loop core never hands the controller a sample older than the last one it answered."""

from __future__ import annotations

from dataclasses import dataclass, field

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

EXTEND = tuple(Valve(ValveMode.EXTEND, 100) for _ in range(N_VALVES))
MS = 1_000_000


@dataclass
class Result:
    command: tuple[Valve, ...]
    observation: object = None


@dataclass
class Seen:
    seqs: list[int] = field(default_factory=list)

    def step(self, state: State) -> Result:
        if self.seqs and state.sample_seq <= self.seqs[-1]:
            raise AssertionError(f"sample {state.sample_seq} after {self.seqs[-1]}")
        self.seqs.append(state.sample_seq)
        return Result(EXTEND)


def sample(seq: int) -> State:
    return State(seq * 5000, seq, (512,) * 16, 0, 0, 0, LOCKED, DeviceState.ARMED,
                 StateFlags.NONE)


def core() -> tuple[LoopCore, Seen]:
    seen = Seen()
    c = LoopCore(seen, LoopPolicy())
    c.new_segment(0)
    return c, seen


def test_a_reordered_older_sample_is_not_answered_and_is_counted_stale() -> None:
    c, seen = core()
    c.on_states([sample(1)], 5 * MS)
    d = c.on_states([sample(0)], 6 * MS)
    assert d.answer is None and d.unanswered == (d.unanswered[0],)
    assert c.stats.stale == 1 and seen.seqs == [1]
    assert c.on_states([sample(2)], 10 * MS).answer == sample(2)


def test_a_duplicated_sample_is_answered_once() -> None:
    c, seen = core()
    assert c.on_states([sample(5)], 5 * MS).answer is not None
    assert c.on_states([sample(5)], 6 * MS).answer is None
    assert seen.seqs == [5] and c.stats.stale == 1 and c.stats.skipped == 0


def test_a_new_segment_may_start_its_samples_from_zero_again() -> None:
    c, seen = core()
    c.on_states([sample(900)], 5 * MS)
    c.new_segment(100 * MS)
    assert c.on_states([sample(0)], 101 * MS).answer is not None
    assert c.stats.stale == 0 and len(seen.seqs) == 2
