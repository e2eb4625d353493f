"""Learning in the closed loop: the learned interval, the Q(IW, a) trace, ``fourphase sim``."""

from __future__ import annotations

import numpy as np
import pytest

from gateway.cli import main as fourphase
from gateway.robot import load_robot
from hil.closed_loop import run
from hil.exceptions import ClosedLoopError

REFINE = load_robot().replace(learner={"refine": True, "refine_every": 50})


def test_with_refinement_the_learned_interval_is_the_greedy_action_on_the_refined_grid() -> None:
    # (before the fix it was looked up on the original 465..600 ms grid: 480 for 520)
    r = run("flat", cycles=250, learn=True, seed=5, robot=REFINE)
    assert r.q is not None and r.actions_trace is not None
    grid = r.actions_trace[-1]
    assert list(grid) != [465 + 15 * i for i in range(10)]  # the grid was refined
    assert r.wci_ms == grid[int(np.argmax(r.q[0]))]
    assert r.wci_ms == r.greedy_wci_trace()[-1]


def test_the_q_trace_has_one_row_per_learning_step_and_ends_on_the_final_table() -> None:
    r = run("flat", cycles=40, learn=True, seed=2)
    assert r.q_iw_trace is not None and r.q is not None
    assert r.q_iw_trace.shape == (40, 10)
    assert np.array_equal(r.q_iw_trace[-1], r.q[0])
    assert not np.array_equal(r.q_iw_trace[0], r.q_iw_trace[-1])


def test_a_run_that_does_not_learn_has_no_learning_trace() -> None:
    r = run("flat", cycles=5, seed=2)
    assert r.q_iw_trace is None
    with pytest.raises(ClosedLoopError, match="did not learn"):
        r.greedy_wci_trace()


def test_fourphase_sim_learns_by_sarsa_lambda_from_a_flag(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert fourphase(["sim", "--trace-lambda", "0.9", "--duration", "20", "--seed", "3"]) == 0
    assert "learned WCI" in capsys.readouterr().out


def test_fourphase_sim_refines_the_grid_from_a_flag(capsys: pytest.CaptureFixture[str]) -> None:
    assert fourphase(["sim", "--refine", "--duration", "20", "--seed", "3"]) == 0
    assert "learned WCI" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--trace-lambda", "1.5"], "trace_lambda = 1.5 is out of range"),
        (["--refine", "--wci", "400"], "not with --wci"),
    ],
)
def test_fourphase_sim_refuses_bad_learner_flags_without_a_traceback(
    argv: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert fourphase(["sim", *argv]) == 2
    assert message in capsys.readouterr().err
