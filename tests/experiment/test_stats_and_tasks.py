"""Statistics over seeds, the per-step readings of a run, and the learning-speed measure."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from replay.experiment.stats import fraction, mean_ci, t_quantile_975
from replay.experiment.tasks import Task, execute, sampled_cycle_codes, settling_step


def test_the_t_quantile_follows_the_table_and_tends_to_the_normal() -> None:
    assert t_quantile_975(1) == pytest.approx(12.706)
    assert t_quantile_975(19) == pytest.approx(2.093)
    assert t_quantile_975(60) == pytest.approx(2.000, abs=1e-3)
    assert t_quantile_975(10_000) == pytest.approx(1.960, abs=1e-3)
    with pytest.raises(ValueError):
        t_quantile_975(0)


def test_the_mean_of_five_values_has_the_t_interval() -> None:
    m = mean_ci([1.0, 2.0, 3.0, 4.0, 5.0])
    half = 2.776 * math.sqrt(2.5 / 5)
    assert (m.mean, m.lo, m.hi, m.n) == pytest.approx((3.0, 3.0 - half, 3.0 + half, 5))
    assert m.format(digits=2) == f"3.00 [{3 - half:.2f}, {3 + half:.2f}]"


def test_one_seed_has_no_interval() -> None:
    m = mean_ci([0.5])
    assert (m.lo, m.hi) == (0.5, 0.5) and m.format(100, 0, "%") == "50 % (1 seed)"


@given(st.lists(st.booleans(), min_size=1, max_size=60))
def test_the_wilson_interval_lies_in_0_1_and_contains_the_fraction(flags: list[bool]) -> None:
    f = fraction(flags)
    assert 0.0 <= f.lo <= f.value <= f.hi <= 1.0
    assert f.k == sum(flags) and f.n == len(flags)


def test_twenty_of_twenty_seeds_is_not_certainty() -> None:
    f = fraction([True] * 20)
    assert f.value == 1.0 and 0.8 < f.lo < 0.9 and f.hi == 1.0


def test_the_greedy_action_settles_after_its_last_change() -> None:
    assert settling_step([480, 480, 495, 480, 510, 510, 510]) == 5
    assert settling_step([495] * 10) == 1
    with pytest.raises(ValueError):
        settling_step([])


def test_sampling_a_cycle_late_sees_the_leg_standing_and_early_sees_it_walking() -> None:
    # one leg: Forward for 6 ticks then Stand for 4, in each of three 10-tick cycles
    leg = np.array(([4] * 6 + [5] * 4) * 3)
    codes = np.stack([leg] * 4, axis=1)
    fired = np.zeros(30, dtype=bool)
    fired[[0, 10, 20]] = True
    assert (sampled_cycle_codes(codes, fired, 0.05)[:, 0] == 4).all()
    assert (sampled_cycle_codes(codes, fired, 0.95)[:, 0] == 5).all()
    assert sampled_cycle_codes(codes, fired, 0.5).shape == (2, 4)


def test_a_task_reports_the_three_readings_of_the_walking_quality() -> None:
    o = execute(Task("terrain", "flat", 101, 30))
    assert o.cycles == 30 and o.steps.shape == (29, 4)
    # (the step reading counts a step with any assist as not walking, the tick reading
    # counts its ticks: either may be the higher)
    assert 0.5 < o.quality_tick < 1.0 and 0.0 < o.quality_priority <= 1.0
    assert o.quality_sampled[0] > o.quality_sampled[-1]  # early walking, late standing
    assert sum(o.shares) == pytest.approx(1.0)
    assert o.speed_m_min > 4.0 and o.q_iw is None


def test_a_learning_task_keeps_its_learning_curve_and_settling_step() -> None:
    o = execute(Task("learn", "flat", 101, 50, learn=True))
    assert o.q_iw is not None and o.q_iw.shape == (50, 10)
    assert o.settle_step is not None and 1 <= o.settle_step <= 50
    assert o.wci_ms in set(o.actions[-1])  # type: ignore[index]
