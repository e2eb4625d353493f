"""The Sarsa learner: the update against hand-computed values, traces, refinement."""

from __future__ import annotations

import dataclasses
import random

import numpy as np
import pytest

from gateway.controller.learner import IW, NIW, SarsaLearner
from gateway.exceptions import ControllerError
from gateway.robot import LearnerDescription, load_robot


def cfg(**changes: object) -> LearnerDescription:
    return dataclasses.replace(load_robot().learner, **changes)  # type: ignore[arg-type]


def test_the_thesis_configuration_is_the_default() -> None:
    lrn = SarsaLearner(load_robot().learner)
    assert lrn.q.shape == (2, 10) and not lrn.q.any()
    assert lrn.actions_ms == (465, 480, 495, 510, 525, 540, 555, 570, 585, 600)
    c = lrn.cfg
    assert (c.alpha, c.gamma, c.epsilon, c.steps) == (0.05, 0.1, 0.3, 2000)


def test_one_step_sarsa_matches_hand_computed_values() -> None:
    lrn = SarsaLearner(cfg())
    # Q(NIW,3) += 0.05 * (1 + 0.1*0 - 0) = 0.05
    assert lrn.update(NIW, 3, 1, IW, 5) == pytest.approx(1.0)
    assert lrn.q[NIW, 3] == pytest.approx(0.05)
    # Q(IW,5) += 0.05 * (-1 + 0.1*0.05 - 0) = 0.05 * -0.995
    lrn.update(IW, 5, -1, NIW, 3)
    assert lrn.q[IW, 5] == pytest.approx(-0.04975)
    # Q(NIW,3) += 0.05 * (1 + 0.1*-0.04975 - 0.05) = 0.05 * 0.945025
    lrn.update(NIW, 3, 1, IW, 5)
    assert lrn.q[NIW, 3] == pytest.approx(0.09725125)
    assert np.count_nonzero(lrn.q) == 2


def test_sarsa_lambda_matches_a_worked_example() -> None:
    lrn = SarsaLearner(cfg(trace_lambda=0.5))  # γλ = 0.05
    lrn.update(NIW, 0, 1, IW, 1)  # δ=1: Q(NIW,0)=0.05; e(NIW,0)=0.05 after decay
    assert lrn.q[NIW, 0] == pytest.approx(0.05)
    lrn.update(IW, 1, 1, IW, 2)  # δ=1: Q(IW,1)=0.05, Q(NIW,0)=0.05+0.05*0.05
    assert lrn.q[IW, 1] == pytest.approx(0.05)
    assert lrn.q[NIW, 0] == pytest.approx(0.0525)
    delta = lrn.update(IW, 2, -1, NIW, 0)  # δ = -1 + 0.1*0.0525 - 0 = -0.99475
    assert delta == pytest.approx(-0.99475)
    assert lrn.q[IW, 2] == pytest.approx(-0.0497375)  # e = 1
    assert lrn.q[IW, 1] == pytest.approx(0.047513125)  # e = 0.05
    assert lrn.q[NIW, 0] == pytest.approx(0.05237565625)  # e = 0.0025
    assert lrn.e[IW, 2] == pytest.approx(0.05)


def test_sarsa_lambda_0_is_one_step_sarsa_bit_for_bit() -> None:
    traced = SarsaLearner(cfg(trace_lambda=0.0))
    plain = np.zeros((2, 10))
    rng = random.Random(3)
    for _ in range(500):
        s, a, s2, a2 = rng.randrange(2), rng.randrange(10), rng.randrange(2), rng.randrange(10)
        r = rng.choice((1, -1))
        traced.update(s, a, r, s2, a2)
        plain[s, a] = plain[s, a] + 0.05 * (r + 0.1 * plain[s2, a2] - plain[s, a])
    assert traced.q.tobytes() == plain.tobytes()


def test_learn_updates_the_previous_pair_with_the_reward_of_the_state_reached() -> None:
    lrn = SarsaLearner(cfg())
    rng = random.Random(9)
    for step in range(1, 200):
        s, a = lrn.state, lrn.action
        before = lrn.q.copy()
        state = rng.choice((IW, NIW))
        a2 = lrn.learn(state)
        r = 1 if state == IW else -1
        expect = before[s, a] + 0.05 * (r + 0.1 * before[state, a2] - before[s, a])
        assert lrn.q[s, a] == expect
        assert lrn.history[-1] == (step, state, a2, r)
        assert (lrn.state, lrn.action, lrn.reward) == (state, a2, r)


def test_the_seed_makes_the_learner_reproducible() -> None:
    def actions(seed: int) -> list[int]:
        lrn = SarsaLearner(cfg(), seed=seed)
        return [lrn.learn(IW if i % 3 else NIW) for i in range(300)]

    assert actions(5) == actions(5)
    assert actions(5) != actions(6)


def test_exploitation_takes_the_best_action_and_exploration_takes_any() -> None:
    greedy = SarsaLearner(cfg(epsilon=0.0))
    greedy.q[IW, 7] = 1.0
    assert {greedy.choose(IW) for _ in range(50)} == {7}
    explorer = SarsaLearner(cfg(epsilon=1.0))
    explorer.q[IW, 7] = 1.0
    assert {explorer.choose(IW) for _ in range(500)} == set(range(10))


def test_learning_stops_after_the_configured_steps() -> None:
    lrn = SarsaLearner(cfg(steps=3))
    for _ in range(3):
        lrn.learn(IW)
    frozen = lrn.q.copy()
    assert lrn.frozen
    for _ in range(10):
        assert lrn.learn(NIW) == lrn.greedy(NIW)
    assert np.array_equal(lrn.q, frozen) and len(lrn.history) == 3


def test_refinement_halves_the_grid_around_the_best_action_within_the_range() -> None:
    lrn = SarsaLearner(cfg(wci_base_ms=400, wci_step_ms=40, n_actions=5, refine_min_step_ms=10))
    assert lrn.actions_ms == (440, 480, 520, 560, 600)
    lrn.q[IW] = [0.1, 0.2, 0.9, 0.3, 0.0]
    lrn.q[NIW] = [1.0, 2.0, 3.0, 4.0, 5.0]
    assert lrn.refine()
    assert lrn.actions_ms == (480, 500, 520, 540, 560) and lrn.step_ms == 20
    # each new action starts from the nearest old one (ties: the lower)
    assert lrn.q[NIW].tolist() == [2.0, 2.0, 3.0, 3.0, 4.0]
    assert lrn.refine()
    assert lrn.actions_ms == (500, 510, 520, 530, 540) and lrn.step_ms == 10
    assert not lrn.refine()  # at the floor
    assert lrn.actions_ms == (500, 510, 520, 530, 540)


def test_refinement_at_the_edge_of_the_range_stays_inside_it() -> None:
    lrn = SarsaLearner(cfg(wci_base_ms=400, wci_step_ms=40, n_actions=5))
    lrn.q[IW, 4] = 1.0  # 600 ms is best
    lrn.refine()
    assert lrn.actions_ms == (520, 540, 560, 580, 600)
    assert min(lrn.actions_ms) >= 440 and max(lrn.actions_ms) <= 600


def test_refinement_runs_every_refine_every_steps_when_enabled() -> None:
    lrn = SarsaLearner(
        cfg(
            refine=True,
            refine_every=20,
            wci_step_ms=60,
            wci_base_ms=0,
            n_actions=10,
            refine_min_step_ms=15,
        )
    )
    spacings = []
    for _ in range(100):
        lrn.learn(IW)
        spacings.append(lrn.step_ms)
    assert spacings[18] == 60 and spacings[19] == 30 and spacings[39] == 15
    assert spacings[-1] == 15
    assert all(60 <= a <= 600 for a in lrn.actions_ms)
    assert 0 <= lrn.action < 10


def test_a_bad_state_is_rejected() -> None:
    with pytest.raises(ControllerError, match="neither IW"):
        SarsaLearner(cfg()).learn(2)
