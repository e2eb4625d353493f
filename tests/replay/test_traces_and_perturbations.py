"""Traces rebuilt from sessions, and perturbations that do what their names say."""

from __future__ import annotations

from dataclasses import replace

import pytest

from firmware_proto.messages import DeviceState, StateFlags
from gateway.robot import load_robot
from replay import perturb as p
from replay.engine import run_trace
from replay.reader import load_session
from replay.trace import HOLD, SEGMENT, Batch, Mark, trace_from_session

from .sessions import RUN, SIMS

ROBOT = load_robot()


@pytest.fixture(scope="module")
def base():  # type: ignore[no-untyped-def]
    return trace_from_session(load_session(RUN))[0]


def states(trace):  # type: ignore[no-untyped-def]
    return [st for b in trace.batches for st in b.states]


def test_a_run_session_becomes_the_batches_the_loop_core_was_fed(base) -> None:  # type: ignore[no-untyped-def]
    session = load_session(RUN)
    kinds = [it.kind for it in base.items if isinstance(it, Mark)]
    assert kinds[:2] == [SEGMENT, HOLD]
    assert len(base.batches) == session.count("/timing")  # every batch was answered here
    assert base.n_states == session.count("/state")


def test_a_sim_session_is_one_batch_per_sample_armed_from_the_start() -> None:
    trace, _ = trace_from_session(load_session(SIMS[0]))
    assert all(len(b.states) == 1 for b in trace.batches)
    assert [it.kind for it in trace.items[:2] if isinstance(it, Mark)] == [SEGMENT, HOLD]


def test_no_perturbation_and_the_whole_window_is_the_recorded_trace(base) -> None:  # type: ignore[no-untyped-def]
    assert p.Perturbed().build(base).batches == base.batches


def test_a_window_is_a_session_of_its_own(base) -> None:  # type: ignore[no-untyped-def]
    w = p.Perturbed(100, 50).build(base)
    assert len(w.batches) == 50 and w.batches[0] == base.batches[100]
    assert [it.kind for it in w.items[:2] if isinstance(it, Mark)] == [SEGMENT, HOLD]


def test_dropped_states_are_gone(base) -> None:  # type: ignore[no-untyped-def]
    window = states(p.Perturbed(0, 100).build(base))
    gone = {st.sample_seq for st in window[10:15]}
    w = p.Perturbed(0, 100, (p.DropStates(10, 5),)).build(base)
    seqs = [st.sample_seq for st in states(w)]
    assert len(seqs) == len(window) - 5 and not gone & set(seqs)


def test_a_duplicated_state_arrives_twice(base) -> None:  # type: ignore[no-untyped-def]
    seqs = [st.sample_seq for st in states(p.Perturbed(0, 50, (p.DuplicateState(7),)).build(base))]
    assert seqs.count(7) == 2 and len(seqs) == 51


def test_reordered_states_swap_places(base) -> None:  # type: ignore[no-untyped-def]
    seqs = [st.sample_seq for st in states(p.Perturbed(0, 50, (p.ReorderStates(9),)).build(base))]
    assert seqs[9:11] == [10, 9]


def test_late_states_are_read_with_a_later_batch_and_skipped(base) -> None:  # type: ignore[no-untyped-def]
    w = p.Perturbed(0, 50, (p.LateStates(20, 3),)).build(base)
    assert len(w.batches) == 47 and len(w.batches[20].states) == 4
    run = run_trace(w)
    assert len(run.steps[20].decision.skipped) == 3


def test_a_sample_seq_jump_moves_every_later_sample(base) -> None:  # type: ignore[no-untyped-def]
    seqs = [st.sample_seq for st in states(p.Perturbed(0, 50, (p.SeqJump(30, 999),)).build(base))]
    assert seqs[29] == 29 and seqs[30] == 30 + 999 and seqs[-1] == 49 + 999


def test_a_link_loss_window_removes_the_batches_of_that_time(base) -> None:  # type: ignore[no-untyped-def]
    w = p.Perturbed(0, 400, (p.LinkLoss(100, 700),)).build(base)
    t0 = base.batches[100].rx_ns
    assert not [b for b in w.batches if t0 <= b.rx_ns < t0 + 700_000_000]
    run = run_trace(w)
    assert run.link_lost_ns is not None and run.link_lost_ns - base.batches[99].rx_ns > 5e8


def test_sensor_perturbations_change_only_their_channel_and_span(base) -> None:  # type: ignore[no-untyped-def]
    orig = states(p.Perturbed(0, 60).build(base))
    noisy = states(p.Perturbed(0, 60, (p.AdcNoise(10, 20, 3, 50, 1),)).build(base))
    changed = {i for i, (a, b) in enumerate(zip(orig, noisy, strict=True)) if a != b}
    assert changed and changed <= set(range(10, 30))
    assert all(a.adc[:3] == b.adc[:3] and a.adc[4:] == b.adc[4:] for a, b in zip(orig, noisy,
                                                                                   strict=True))
    sat = states(p.Perturbed(0, 60, (p.AdcSaturated(0, 60, 5, True),)).build(base))
    assert {st.adc[5] for st in sat} == {1023}
    stuck = states(p.Perturbed(0, 60, (p.AdcStuck(10, 30, 2),)).build(base))
    assert len({st.adc[2] for st in stuck[10:40]}) == 1


def test_switch_perturbations_close_and_open_their_bit(base) -> None:  # type: ignore[no-untyped-def]
    foot = 1 << ROBOT.legs[1].foot_di
    lost = states(p.Perturbed(0, 60, (p.FootContact(0, 60, 1, stuck=False),)).build(base))
    assert not any(st.di & foot for st in lost)
    tilt = 1 << ROBOT.inputs.tilt_front_10
    stuck = states(p.Perturbed(0, 60, (p.StuckSwitch(0, 60, 1, closed=True),)).build(base))
    assert all(st.di & tilt for st in stuck)
    orig = states(p.Perturbed(0, 60).build(base))
    chat = states(p.Perturbed(0, 60, (p.TiltChatter(0, 10, 0),)).build(base))
    flips = [(a.di ^ b.di) != 0 for a, b in zip(orig[:10], chat[:10], strict=True)]
    assert flips == [True, False] * 5


def test_device_perturbations_report_late_stale_and_safe(base) -> None:  # type: ignore[no-untyped-def]
    late = states(p.Perturbed(0, 30, (p.DeviceLate(5, 3),)).build(base))
    assert [StateFlags.LATE in st.flags for st in late[4:9]] == [False, True, True, True, False]
    stale = states(p.Perturbed(0, 30, (p.DeviceStale(5, 3),)).build(base))
    assert stale[6].state == DeviceState.STALE
    safe = p.Perturbed(0, 30, (p.DeviceSafe(10, 5, rearm=True),)).build(base)
    sts = states(safe)
    assert {st.state for st in sts[10:15]} == {DeviceState.SAFE}
    assert sts[15].state == DeviceState.ARMED
    assert sum(1 for it in safe.items if isinstance(it, Mark) and it.kind == HOLD) == 2
    run = run_trace(safe)
    assert any(s.decision.stop for s in run.steps)
    assert run.steps[-1].decision.answer is not None  # re-armed, answered again


def test_perturbations_compose_in_the_order_given(base) -> None:  # type: ignore[no-untyped-def]
    a = p.Perturbed(0, 50, (p.DropStates(0, 1), p.DuplicateState(0))).build(base)
    b = p.Perturbed(0, 50, (p.DuplicateState(0), p.DropStates(0, 1))).build(base)
    assert [s.sample_seq for s in states(a)][:2] == [1, 1]
    assert [s.sample_seq for s in states(b)][:2] == [0, 1]


def test_a_batch_is_a_value(base) -> None:  # type: ignore[no-untyped-def]
    b = base.batches[0]
    assert replace(b) == b and isinstance(b, Batch)
