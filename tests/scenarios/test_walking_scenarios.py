"""Thesis chapter 6 on the kinematic stub, as claims over seeds the constants were not tuned on.

Seeds
-----
* **Development seeds 1–10** (``replay.experiment.plan.DEVELOPMENT_SEEDS``): the model's and
  the controller's constants were derived and tuned on them (``docs/kinematic-model.md``, the
  earlier version of this module).  No test here uses them.
* **Verification seeds**: the first eight of ``VERIFICATION_SEEDS`` (101–108), and the first
  four (101–104) for the 2000-step learning runs.  No constant was looked at on them.

Every claim is asserted over those seeds, as the report of ``fourphase experiment thesis``
judges it: it *holds* when it holds on at least 80 % of the seeds (7 of the 8; 4 of the 4
learning runs), or it is a mean whose 95 % interval lies on the claimed side.  The claims
and their thresholds were fixed on the development seeds before these seeds were run.

A test named ``test_calibration_...`` re-checks a thesis figure that a constant was fitted to
(``docs/constants.md``): it guards the calibration, it is not evidence that the stub
reproduces the thesis.  A test named ``test_deviation_...`` pins a documented difference from
the thesis together with its cause, so that a change of the model that moves it is noticed and
the documentation updated; it is not a target (the owner's decision on the terrain order).

The runs go through the experiment's runner (a local pool), so they are the experiment's runs.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from replay.experiment.claims import CROSS, auto_peaks, cross_peaks, staircase
from replay.experiment.plan import DEVELOPMENT_SEEDS, VERIFICATION_SEEDS
from replay.experiment.runner import make_runner
from replay.experiment.stats import fraction, mean_ci
from replay.experiment.tasks import Outcome, Task

pytestmark = pytest.mark.scenario

SEEDS = VERIFICATION_SEEDS[:8]
LEARN_SEEDS = VERIFICATION_SEEDS[:4]
assert not set(SEEDS) & set(DEVELOPMENT_SEEDS)
TERRAINS = ("flat", "decline", "incline", "uneven")
STAND, BALANCE, LEGDOWN, PROTECT = 5, 6, 7, 8
HOLDS = 0.8  #: a claim holds on at least this fraction of the seeds
LF, RF, LB, RB = range(4)


def _tasks() -> list[Task]:
    out = []
    for s in SEEDS:
        out += [Task("terrain", t, s, 100) for t in TERRAINS]
        out.append(Task("correlation", "flat", s, 200))
        out += [Task("sweep", "flat", s, 100, wci_ms=w) for w in (300, 450, 600)]
        out += [Task("limit", t, s, 100) for t in ("slope:3.5", "slope:6", "obstacles:65",
                                                    "obstacles:100")]
    out += [Task("learn", "flat", s, 2000, learn=True) for s in LEARN_SEEDS]
    return out


Runs = dict[tuple[str, str, int, int | None], Outcome]  #: (group, terrain, seed, WCI) -> run


@pytest.fixture(scope="module")
def runs() -> Runs:
    with make_runner() as runner:
        outs = runner.run(_tasks(), progress=False)
    return {(o.task.group, o.task.terrain, o.task.seed, o.task.wci_ms): o for o in outs}


def walk(runs: Runs, terrain: str, seed: int, group: str = "terrain",
         wci: int | None = None) -> Outcome:
    return runs[group, terrain, seed, wci]


def holds(flags: list[bool]) -> bool:
    """At least 80 % of the seeds (the report's "holds")."""
    return fraction(flags).value >= HOLDS


def above(values: list[float], bound: float) -> bool:
    """The mean's 95 % interval lies above ``bound``."""
    return mean_ci(values).lo > bound


def below(values: list[float], bound: float) -> bool:
    return mean_ci(values).hi < bound


# ----------------------------------------------------------------------------- 6.2.1 flat
def test_calibration_flat_ground_at_500_ms_walks_at_the_thesis_speed_without_falling(
    runs: Runs,
) -> None:
    # calibration check: the hip range and the slip were set for 6-7 m/min (thesis 6.2.1)
    speeds = [walk(runs, "flat", s).speed_m_min for s in SEEDS]
    m = mean_ci(speeds)
    assert m.lo >= 5.4 and m.hi <= 7.7, m  # "approximately 6 to 7", read as [0.9·6, 1.1·7]
    assert all(walk(runs, "flat", s).falls == 0 for s in SEEDS)


def test_every_leg_follows_the_forward_backward_staircase_most_of_the_time(
    runs: Runs,
) -> None:
    # thesis 6.2.1: "for the majority of the time, each of the legs are following the ideal
    # walking cycle"; here: the worst leg's share of 4->3->2->1 step transitions
    worst = [staircase(walk(runs, "flat", s, "correlation")) for s in SEEDS]
    assert holds([w > 0.7 for w in worst]), worst


def test_the_behaviour_codes_of_every_leg_have_their_autocorrelation_peak_at_lag_4(
    runs: Runs,
) -> None:
    peaks = [auto_peaks(walk(runs, "flat", s, "correlation")) for s in SEEDS]
    assert holds([p == [4, 4, 4, 4] for p in peaks]), peaks


def test_the_cross_correlations_first_peak_at_the_phase_delays_between_legs(
    runs: Runs,
) -> None:
    # LF/RB 1, LF/RF 2, LF/LB 3, RB/RF 1, RB/LB 2, RF/LB 1 (thesis fig. 6.2-c), 200 cycles
    peaks = [cross_peaks(walk(runs, "flat", s, "correlation")) for s in SEEDS]
    assert holds([p == CROSS for p in peaks]), peaks


# ----------------------------------------------------------------------------- 6.2.2 terrains
def test_flat_ground_is_walked_best_of_the_four_terrains(runs: Runs) -> None:
    assert holds([all(walk(runs, "flat", s).quality_tick > walk(runs, t, s).quality_tick
                      for t in ("decline", "incline", "uneven")) for s in SEEDS])


def test_the_decline_brings_out_more_balance_than_flat_ground(runs: Runs) -> None:
    # thesis 6.2.2: "more Balance behaviours (and some Leg Down behaviours)"
    more = [walk(runs, "decline", s).share(BALANCE) - walk(runs, "flat", s).share(BALANCE)
            for s in SEEDS]
    assert holds([d > 0 for d in more]) and above(more, 0.0), more


def test_the_decline_is_walked_faster_than_flat_ground(runs: Runs) -> None:
    ratio = [walk(runs, "decline", s).speed_m_min / walk(runs, "flat", s).speed_m_min
             for s in SEEDS]
    assert above(ratio, 1.0), ratio  # (1.15x on the development seeds; the thesis's ~1.5x
    # "larger step stride" is not reproduced: the paced Backward keeps the stride)


def test_the_incline_is_walked_much_slower_than_flat_ground(runs: Runs) -> None:
    ratio = [walk(runs, "incline", s).speed_m_min / walk(runs, "flat", s).speed_m_min
             for s in SEEDS]
    assert below(ratio, 0.6), ratio  # thesis: ≈ 3 against 6-7 m/min


def test_calibration_the_incline_makes_the_legs_stand_more_than_flat_ground_and_decline(
    runs: Runs,
) -> None:
    # calibration check: gait.stall_move was moved until the loaded uphill pushes stood
    assert holds([walk(runs, "incline", s).share(STAND) > max(
        walk(runs, "flat", s).share(STAND), walk(runs, "decline", s).share(STAND))
        for s in SEEDS])


def test_calibration_the_decline_is_walked_better_than_the_incline(runs: Runs) -> None:
    # calibration check: the push pace was introduced until the decline no longer lost
    gap = [walk(runs, "decline", s).quality_tick - walk(runs, "incline", s).quality_tick
           for s in SEEDS]
    assert holds([g > 0 for g in gap]) and above(gap, 0.0), gap


def test_uneven_ground_brings_out_the_most_legdown(runs: Runs) -> None:
    # thesis 6.2.2: "more Leg Down behaviours ... compared with ... the other terrains"
    assert holds([all(walk(runs, "uneven", s).share(LEGDOWN) > walk(runs, t, s).share(LEGDOWN)
                      for t in ("flat", "decline", "incline")) for s in SEEDS])


def test_uneven_ground_is_walked_worse_and_slower_than_flat_ground(runs: Runs) -> None:
    assert holds([walk(runs, "uneven", s).quality_tick < walk(runs, "flat", s).quality_tick
                  and walk(runs, "uneven", s).speed_m_min < walk(runs, "flat", s).speed_m_min
                  for s in SEEDS])


def test_balance_and_legdown_show_up_more_on_the_decline_and_uneven_ground(
    runs: Runs,
) -> None:
    for terrain in ("decline", "uneven"):
        assert holds([walk(runs, terrain, s).share(BALANCE, LEGDOWN)
                      > 2 * walk(runs, "flat", s).share(BALANCE, LEGDOWN) for s in SEEDS]), terrain


def test_deviation_the_incline_is_walked_worse_than_uneven_ground_its_back_legs_stall_and_tip(
    runs: Runs,
) -> None:
    """Table 6.2 ranks the incline (79 %) above uneven ground (71 %); the stub does not.

    A documented deviation, by the owner's decision not a target (``docs/experiments.md``):
    this pins it with its cause, so that a model change that moves it is noticed.  Uphill the
    back legs, which carry most of the weight, stall and stand more than the front legs, and
    their swings tip the body back onto the 5° switch: the incline balances more than the
    uneven ground.  (It was a strict xfail of the thesis's order until the owner's decision.)
    """
    gap = [walk(runs, "incline", s).quality_tick - walk(runs, "uneven", s).quality_tick
           for s in SEEDS]
    assert holds([g < 0 for g in gap]) and below(gap, 0.0), gap
    for s in SEEDS:
        incline = walk(runs, "incline", s)
        back_stand = incline.leg_shares[LB][STAND] + incline.leg_shares[RB][STAND]
        front_stand = incline.leg_shares[LF][STAND] + incline.leg_shares[RF][STAND]
        assert back_stand > front_stand, s
        assert incline.share(BALANCE) > walk(runs, "uneven", s).share(BALANCE), s


# ----------------------------------------------------------------------------- the interval
def test_calibration_too_short_an_interval_brings_assists_and_too_long_one_adds_stand(
    runs: Runs,
) -> None:
    # calibration check: the free speeds, stage timings and push pace come from 500 ms
    short = [walk(runs, "flat", s, "sweep", 300) for s in SEEDS]
    good = [walk(runs, "flat", s, "sweep", 450) for s in SEEDS]
    long_ = [walk(runs, "flat", s, "sweep", 600) for s in SEEDS]
    assert holds([a.quality_tick < b.quality_tick > c.quality_tick
                  for a, b, c in zip(short, good, long_, strict=True)])
    assert holds([a.share(BALANCE, LEGDOWN, PROTECT) > 2 * b.share(BALANCE, LEGDOWN, PROTECT)
                  for a, b in zip(short, good, strict=True)])
    assert holds([c.share(STAND) > 2 * b.share(STAND) for b, c in zip(good, long_, strict=True)])


# ----------------------------------------------------------------------------- the limits
def test_calibration_the_incline_limit_lies_between_3_5_and_6_degrees(runs: Runs) -> None:
    # calibration check: robot.SLOPE_LOAD was set for the thesis's 5.1° limit
    assert holds([walk(runs, "slope:3.5", s, "limit").speed_m_min > 1.5 for s in SEEDS])
    assert holds([walk(runs, "slope:6", s, "limit").speed_m_min < 0.5 for s in SEEDS])


def test_calibration_65_mm_obstacles_are_walked(runs: Runs) -> None:
    # calibration check: the 68 mm lift was set just above the thesis's 65 mm limit
    assert holds([walk(runs, "obstacles:65", s, "limit").speed_m_min > 3.0 for s in SEEDS])


def test_deviation_100_mm_obstacles_stop_the_robot_on_some_seeds_only(runs: Runs) -> None:
    """The thesis's robot could not pass obstacles above 65 mm; the stub often can.

    Few of the sparse course's obstacles lie in a foot's path, and a swinging foot that meets
    a face is carried on through it (``docs/kinematic-model.md``).  Pinned, not a target.
    """
    speeds = [walk(runs, "obstacles:100", s, "limit").speed_m_min for s in SEEDS]
    assert not holds([v < 1.5 for v in speeds]), speeds  # not stopped on most seeds
    assert mean_ci(speeds).mean > 1.5, speeds


# ----------------------------------------------------------------------------- 6.3 learning
def test_calibration_the_2000_step_learning_run_ends_on_an_interior_action(
    runs: Runs,
) -> None:
    # calibration check: learner.iw_quality was set so that the learner has a trade-off
    ends = []
    for s in LEARN_SEEDS:
        o = walk(runs, "flat", s, "learn")
        assert o.q_iw is not None and o.actions is not None
        best = int(np.argmax(o.q_iw[-1]))
        assert o.wci_ms == o.actions[-1][best]
        ends.append(0 < best < o.q_iw.shape[1] - 1)
    assert holds(ends), ends


def test_the_learned_interval_lies_near_the_empirical_500_ms(runs: Runs) -> None:
    # thesis 6.3.1: 495 ms ± 7.5; here the IW actions tie near +1 over 480-555 ms, so the
    # claim is the band, not the action (the report shows 495 itself is rarely chosen)
    learned = [float(walk(runs, "flat", s, "learn").wci_ms) for s in LEARN_SEEDS]
    m = mean_ci(learned)
    assert 465 < m.mean < 570 and not math.isnan(m.lo), learned
