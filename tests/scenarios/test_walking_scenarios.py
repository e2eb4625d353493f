"""Closed-loop walking scenarios of thesis chapter 6, on the kinematic stub (seeded).

Each run walks the real controller on the model in process.  The figures come out of the
model's cylinder speeds, loads, slopes and obstacles; nothing here is scripted.  The first
cycles (the robot finding its feet from the initial posture) are left out of the
correlation analyses, as the thesis's plots show steady walking.
"""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest

from hil.analysis import (
    LEG_INDEX,
    autocorrelation,
    cross_correlation,
    cycle_codes,
    first_peak,
    staircase_fraction,
)
from hil.closed_loop import RunResult, run

pytestmark = pytest.mark.scenario

SEEDS = (1, 2, 3)
WARM_UP_CYCLES = 12
ASSISTS = ("Balance", "LegDown", "Protect")


@cache
def walk(terrain: str, seed: int, wci_ms: int | None = None, cycles: int = 100) -> RunResult:
    return run(terrain, cycles=cycles, seed=seed, wci_ms=wci_ms)


def total(r: RunResult, *names: str) -> int:
    return sum(c.get(n, 0) for c in r.counts().values() for n in names)


def share(r: RunResult, *names: str) -> float:
    """Fraction of all leg-ticks spent in the named behaviours."""
    return total(r, *names) / (4 * r.n_ticks)


def steady_cycles(r: RunResult) -> np.ndarray:
    return cycle_codes(r.codes, r.fired)[WARM_UP_CYCLES:]


@pytest.mark.parametrize("seed", SEEDS)
def test_flat_ground_at_500_ms_walks_forward_steadily_at_the_thesis_speed(seed: int) -> None:
    r = walk("flat", seed)
    assert 5.8 <= r.speed_m_min <= 7.5  # thesis 6.2.1: about 6 to 7 m/min
    assert r.falls == 0
    assert r.walking_quality > 0.7


@pytest.mark.parametrize("seed", SEEDS)
def test_every_leg_follows_the_forward_backward_staircase_most_of_the_time(seed: int) -> None:
    frac = staircase_fraction(steady_cycles(walk("flat", seed)))
    assert (frac >= 0.7).all(), frac


@pytest.mark.parametrize("seed", SEEDS)
def test_behaviour_codes_have_their_autocorrelation_peak_at_lag_4(seed: int) -> None:
    cyc = steady_cycles(walk("flat", seed))
    for leg in range(4):
        assert first_peak(autocorrelation(cyc[:, leg], 12), start=1) == 4


@pytest.mark.parametrize("seed", SEEDS)
def test_cross_correlations_first_peak_at_the_phase_delays_between_legs(seed: int) -> None:
    # Over 200 cycles: a stumble in which all four legs share assist codes (seed 2: ten
    # cycles around cycle 25, ending in a Protect) adds a peak at lag 0, and in 88 steady
    # cycles it ties LF->LB's lag 3 (0.479 against 0.475); seeds 1-10 show the delays.
    cyc = steady_cycles(walk("flat", seed, cycles=200))
    expected = {("LF", "RB"): 1, ("LF", "RF"): 2, ("LF", "LB"): 3,
                ("RB", "RF"): 1, ("RB", "LB"): 2, ("RF", "LB"): 1}
    got = {
        (a, b): first_peak(
            cross_correlation(cyc[:, LEG_INDEX[a]], cyc[:, LEG_INDEX[b]], 6), 0, period=4
        )
        for a, b in expected
    }
    assert got == expected


@pytest.mark.parametrize("seed", SEEDS)
def test_uneven_ground_walks_worse_and_slower_than_flat_ground(seed: int) -> None:
    flat, uneven = walk("flat", seed), walk("uneven", seed)
    assert uneven.walking_quality < flat.walking_quality
    assert uneven.speed_m_min < flat.speed_m_min


@pytest.mark.parametrize("terrain", ["decline", "uneven"])
def test_balance_and_legdown_show_up_more_on_the_decline_and_uneven_ground(terrain: str) -> None:
    for seed in SEEDS:
        flat, other = walk("flat", seed), walk(terrain, seed)
        assert share(other, "Balance", "LegDown") > 2 * share(flat, "Balance", "LegDown")


def test_the_incline_is_walked_much_slower_than_flat_ground() -> None:
    for seed in SEEDS:
        assert walk("incline", seed).speed_m_min < 0.6 * walk("flat", seed).speed_m_min


@pytest.mark.parametrize("seed", SEEDS[:2])
def test_too_short_an_interval_leaves_steps_unfinished_and_too_long_one_adds_stand(
    seed: int,
) -> None:
    short, good, long_ = walk("flat", seed, 300), walk("flat", seed, 450), walk("flat", seed, 600)
    assert short.walking_quality < good.walking_quality > long_.walking_quality
    assert share(short, *ASSISTS) > 2 * share(good, *ASSISTS)
    assert share(long_, "Stand") > 2 * share(good, "Stand")


@pytest.mark.parametrize("seed", SEEDS)
def test_the_2000_step_learning_run_ends_on_an_interior_action(seed: int) -> None:
    r = run("flat", cycles=2000, learn=True, seed=seed)
    assert r.q is not None
    best = int(np.argmax(r.q[0]))  # Q(IW, a)
    assert 0 < best < r.q.shape[1] - 1, r.q[0]
    assert r.wci_ms == 450 + 15 * (best + 1)


def test_the_incline_limit_lies_near_the_thesis_5_degrees() -> None:
    assert walk("slope:3.5", 1).speed_m_min > 1.5
    assert walk("slope:6", 1).speed_m_min < 0.5  # the stance cylinders stall


def test_obstacles_far_above_the_65_mm_lift_stop_the_robot() -> None:
    assert walk("obstacles:65", 1).speed_m_min > 3.0
    high = walk("obstacles:100", 1)
    assert high.speed_m_min < 1.5 and high.falls > 0


@pytest.mark.parametrize("seed", SEEDS)
def test_flat_ground_is_walked_best_of_the_four_terrains(seed: int) -> None:
    flat = walk("flat", seed).walking_quality
    for terrain in ("decline", "incline", "uneven"):
        assert walk(terrain, seed).walking_quality < flat, terrain


@pytest.mark.parametrize("seed", SEEDS)
def test_the_decline_is_walked_faster_than_flat_ground_with_more_balancing(seed: int) -> None:
    # thesis 6.2.2: about 10 m/min downhill (gravity helps the strides), more Balance
    flat, decline = walk("flat", seed), walk("decline", seed)
    # (measured 1.13-1.18x over seeds 1-5: the paced pushes keep the stride, the body
    # runs ahead of its feet; the thesis's ~1.5x "larger stride" is not reproduced)
    assert decline.speed_m_min > 1.05 * flat.speed_m_min
    assert share(decline, "Balance") > 5 * share(flat, "Balance")


@pytest.mark.parametrize("seed", SEEDS)
def test_the_decline_is_walked_better_than_the_incline(seed: int) -> None:
    # thesis table 6.2: decline 83 % > incline 79 %.  The paced push (thesis fig. 3.4)
    # does not finish early when gravity helps it, so the decline does not lose to Stand;
    # uphill the heavily loaded pushes stall and stand.
    assert walk("decline", seed).walking_quality > walk("incline", seed).walking_quality


@pytest.mark.xfail(
    strict=True,
    reason="the model walks the 3.5° incline worse than the 31 mm uneven ground "
    "(69-71 % against 76-81 %): its back legs swing with the COG outside their support "
    "uphill, and the uneven floor is nearly as easy as flat ground; no configuration of "
    "16 constants in studies/terrain_order.py gives the order and keeps the other "
    "chapter-6 observations; docs/kinematic-model.md, 'What still does not hold'",
)
@pytest.mark.parametrize("seed", SEEDS)
def test_the_incline_is_walked_better_than_uneven_ground(seed: int) -> None:
    # thesis table 6.2: incline 79 % > uneven ground 71 % (issue 5's order, not reached)
    assert walk("incline", seed).walking_quality >= walk("uneven", seed).walking_quality


@pytest.mark.parametrize("seed", SEEDS)
def test_uneven_ground_brings_out_the_most_legdown(seed: int) -> None:
    # thesis 6.2.2: "more Leg Down behaviours were activated when compared with the
    # results of the robot walking on the other terrains"
    uneven = share(walk("uneven", seed), "LegDown")
    for terrain in ("flat", "decline", "incline"):
        assert uneven > share(walk(terrain, seed), "LegDown"), terrain


@pytest.mark.parametrize("seed", SEEDS)
def test_the_incline_makes_the_legs_stand_more_than_flat_ground(seed: int) -> None:
    # thesis 6.2.2: uphill "the robot does not have enough strength ... resulting in the
    # Stand behaviour": the heavily loaded stance pushes stall and the leg stands
    incline, flat = walk("incline", seed), walk("flat", seed)
    assert share(incline, "Stand") > 1.15 * share(flat, "Stand")
