"""The thesis's chapter-6 observations, each as a claim checked on every seed.

A :class:`Claim` quotes the thesis, says where our figure comes from (``source``): a
**calibration input** (a constant of the model or controller was fitted to this figure, so
agreement is by construction) or a **result** (it came out of the model), and decides per
seed whether the observation holds.  Its verdict over the seeds, by rules fixed before the
runs:

* **holds** on at least 80 % of the seeds, **differs** on at most 20 %, **mixed** between;
* "approximately a to b" is read as [0.9 a, 1.1 b] and "approximately x" as x ± 15 %;
  table 6.2's percentages are met within ± 5 points; a limit within ± 10 %; "about 200
  steps" within a factor 1.5 (133-300 steps).

Every claim that differs carries a one-line ``why``, from the diagnostics of the model
(``docs/kinematic-model.md``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from hil.analysis import (
    LEG_INDEX,
    AnalysisError,
    autocorrelation,
    cross_correlation,
    first_peak,
    staircase_fraction,
)
from replay.experiment.plan import Results
from replay.experiment.stats import Fraction, fraction, mean_ci
from replay.experiment.tasks import Outcome

__all__ = ["CLAIMS", "WARM_UP_CYCLES", "Claim", "Verdict", "judge"]

WARM_UP_CYCLES = 12  #: cycles left out of the correlations (the robot finding its feet)
STAND, BALANCE, LEGDOWN, PROTECT = 5, 6, 7, 8
CROSS = {("LF", "RB"): 1, ("LF", "RF"): 2, ("LF", "LB"): 3,
         ("RB", "RF"): 1, ("RB", "LB"): 2, ("RF", "LB"): 1}
THESIS_P = {"flat": 0.92, "decline": 0.83, "incline": 0.79, "uneven": 0.71}
RESULT = "result"


def calibration(what: str) -> str:
    return f"calibration input ({what})"


@dataclass(frozen=True)
class Claim:
    key: str
    section: str  #: where in the thesis
    thesis: str  #: the thesis's words or figure
    source: str  #: "result" or "calibration input (...)"
    ours: Callable[[Results], str]  #: our figure over the seeds, as text
    holds: Callable[[Results, int], bool]  #: on the i-th seed
    why: str = ""  #: when it differs: why, in one line

    @property
    def is_calibration(self) -> bool:
        return self.source != RESULT


@dataclass(frozen=True)
class Verdict:
    claim: Claim
    seeds: Fraction
    ours: str

    @property
    def word(self) -> str:
        v = self.seeds.value
        return "holds" if v >= 0.8 else "differs" if v <= 0.2 else "mixed"


def judge(claims: tuple[Claim, ...], r: Results) -> list[Verdict]:
    n = len(r.seeds)
    return [Verdict(c, fraction([c.holds(r, i) for i in range(n)]), c.ours(r)) for c in claims]


# ---------------------------------------------------------------------------- helpers
def _approx(lo: float, hi: float | None = None) -> tuple[float, float]:
    return (0.9 * lo, 1.1 * hi) if hi is not None else (0.85 * lo, 1.15 * lo)


def _mean(values: list[float], scale: float = 1.0, digits: int = 1, unit: str = "") -> str:
    return mean_ci(values).format(scale, digits, unit)


def speeds(r: Results, t: str) -> list[float]:
    return [o.speed_m_min for o in r.walks[t]]


def quality(r: Results, t: str) -> list[float]:
    return [o.quality_tick for o in r.walks[t]]


def shares(r: Results, t: str, *codes: int) -> list[float]:
    return [o.share(*codes) for o in r.walks[t]]


def steady(o: Outcome) -> np.ndarray:
    return o.steps[WARM_UP_CYCLES:]


def auto_peaks(o: Outcome) -> list[int | None]:
    out: list[int | None] = []
    for leg in range(4):
        try:
            out.append(first_peak(autocorrelation(steady(o)[:, leg], 12), start=1))
        except AnalysisError:
            out.append(None)
    return out


def cross_peaks(o: Outcome) -> dict[tuple[str, str], int | None]:
    c = steady(o)
    out: dict[tuple[str, str], int | None] = {}
    for a, b in CROSS:
        try:
            out[a, b] = first_peak(
                cross_correlation(c[:, LEG_INDEX[a]], c[:, LEG_INDEX[b]], 6), 0, period=4)
        except AnalysisError:
            out[a, b] = None
    return out


def staircase(o: Outcome) -> float:
    return float(staircase_fraction(steady(o)).min()) if len(steady(o)) >= 2 else 0.0


def final_q(o: Outcome) -> float:
    assert o.q_iw is not None
    return float(o.q_iw[-1].max())


def _in(v: float, rng: tuple[float, float]) -> bool:
    return rng[0] <= v <= rng[1]


# ---------------------------------------------------------------------------- the claims
FLAT_SPEED = _approx(6.0, 7.0)
DECLINE_SPEED = _approx(10.0)
INCLINE_SPEED = _approx(3.0)
UNEVEN_SPEED = _approx(4.0, 5.0)
LIMIT_TOL = 0.10

CLAIMS: tuple[Claim, ...] = (
    Claim("flat-speed", "6.2.1", "flat ground: \"approximately 6 to 7 metres/minute\"",
          calibration("the hip swing range and the slip are set so that 500 ms gives 6-7 m/min"),
          lambda r: _mean(speeds(r, "flat"), digits=2, unit="m/min"),
          lambda r, i: _in(r.walks["flat"][i].speed_m_min, FLAT_SPEED),
          "the slip (5 % + 0.3 × foot speed ± 4 %) and legs that do not quite reach their "
          "positions spread the speed around 7 m/min"),
    Claim("staircase", "6.2.1", "\"for the majority of the time, each of the legs are following "
          "the ideal walking cycle\" (4 → 3 → 2 → 1)", RESULT,
          lambda r: "worst leg's share of 4→3→2→1 step transitions "
          + _mean([staircase(o) for o in r.correlation], 100, 0, "%"),
          lambda r, i: staircase(r.correlation[i]) > 0.5,
          "a stumble (an assist on every leg for a few steps) breaks the 4 → 3 → 2 → 1 "
          "transitions, which weighs more in a short run"),
    Claim("autocorrelation", "6.2.1, fig. 6.2-b", "\"a periodic peak occurs every 4 steps\"",
          RESULT,
          lambda r: "first peak at lag 4 on all four legs on "
          f"{sum(auto_peaks(o) == [4] * 4 for o in r.correlation)}/{len(r.seeds)} seeds",
          lambda r, i: auto_peaks(r.correlation[i]) == [4] * 4,
          "in a short run a stumble's assist codes shift the autocorrelation's first peak off lag"
          " 4"),
    Claim("cross-correlation", "6.2.1, fig. 6.2-c", "first peaks LF/RB 1, LF/RF 2, LF/LB 3, "
          "RB/RF 1, RB/LB 2, RF/LB 1", RESULT,
          lambda r: "all six lags as the thesis's on "
          f"{sum(cross_peaks(o) == CROSS for o in r.correlation)}/{len(r.seeds)} seeds",
          lambda r, i: cross_peaks(r.correlation[i]) == CROSS,
          "a stumble in which all four legs show assist codes adds a peak at lag 0 that can tie a"
          " lag of 3 (a run needs ≈ 200 cycles)"),
    Claim("interval-500", "6.1", "500 ms: \"the robot exhibited a 'stable' walking behaviour\"",
          calibration("the free γ speed and the push pace are set so that a swing and a "
                      "Backward unit fit 500 ms"),
          lambda r: "cycles judged IW at 500 ms "
          + _mean([o.iw_fraction for o in r.walks["flat"]], 100, 0, "%"),
          lambda r, i: r.walks["flat"][i].iw_fraction >= 0.5,
          "a cycle with any Balance, LegDown or Protect is not IW, and a stumble makes several in"
          " a row"),
    Claim("decline-balance", "6.2.2, fig. 6.3-a", "decline: \"more Balance behaviours (and some "
          "Leg Down behaviours)\" than flat ground", RESULT,
          lambda r: "Balance " + _mean(shares(r, "decline", BALANCE), 100, 1, "%") + " vs flat "
          + _mean(shares(r, "flat", BALANCE), 100, 1, "%") + " of leg-ticks",
          lambda r, i: r.walks["decline"][i].share(BALANCE) > r.walks["flat"][i].share(BALANCE)
          and r.walks["decline"][i].share(LEGDOWN) > 0,
          "the decline's Balance comes from the static tilt when the attitude swings: a short run"
          " may see little of it"),
    Claim("decline-speed", "6.2.2", "decline: \"slightly faster (approximately 10 "
          "metres/minute)\"", RESULT,
          lambda r: _mean(speeds(r, "decline"), digits=2, unit="m/min"),
          lambda r, i: _in(r.walks["decline"][i].speed_m_min, DECLINE_SPEED),
          "the paced Backward keeps the stride downhill (only the body runs ahead of its "
          "feet): the thesis's \"larger step stride\" is not modelled"),
    Claim("decline-faster", "6.2.2", "decline faster than flat ground", RESULT,
          lambda r: "ratio " + _mean([d.speed_m_min / f.speed_m_min for d, f in
                                      zip(r.walks["decline"], r.walks["flat"], strict=True)],
                                     digits=2),
          lambda r, i: r.walks["decline"][i].speed_m_min > r.walks["flat"][i].speed_m_min,
          "the body runs ahead of its feet downhill by only ≈ 15 %, within the spread of a short "
          "run"),
    Claim("incline-stand", "6.2.2, fig. 6.3-b", "incline: \"more Stand behaviours … compared to "
          "… flat ground and decline\"",
          calibration("the stall rule gait.stall_move was moved until the loaded uphill "
                      "pushes stood"),
          lambda r: "Stand " + _mean(shares(r, "incline", STAND), 100, 1, "%") + " vs flat "
          + _mean(shares(r, "flat", STAND), 100, 1, "%") + ", decline "
          + _mean(shares(r, "decline", STAND), 100, 1, "%"),
          lambda r, i: r.walks["incline"][i].share(STAND)
          > max(r.walks["flat"][i].share(STAND), r.walks["decline"][i].share(STAND)),
          "the uphill Stand comes from the stall rule catching the loaded back legs: a short run "
          "may catch few"),
    Claim("incline-speed", "6.2.2", "incline: \"much slower (approximately 3 metres/minute)\"",
          RESULT, lambda r: _mean(speeds(r, "incline"), digits=2, unit="m/min"),
          lambda r, i: _in(r.walks["incline"][i].speed_m_min, INCLINE_SPEED),
          "the loaded back legs stall uphill and stand (the stall rule), slower than 3 m/min"),
    Claim("uneven-legdown", "6.2.2, fig. 6.3-c", "uneven ground: \"more Leg Down behaviours were "
          "activated when compared with … the other terrains\"", RESULT,
          lambda r: "LegDown " + _mean(shares(r, "uneven", LEGDOWN), 100, 1, "%") + " vs "
          + ", ".join(f"{t} " + _mean(shares(r, t, LEGDOWN), 100, 1, "%")
                      for t in ("flat", "decline", "incline")),
          lambda r, i: all(r.walks["uneven"][i].share(LEGDOWN) > r.walks[t][i].share(LEGDOWN)
                           for t in ("flat", "decline", "incline")),
          "the incline's back swings tip the body with a foot in the air (LegDown) about as "
          "often as a 31 mm book does"),
    Claim("uneven-speed", "6.2.2", "uneven ground: \"approximately 4 to 5 metres/minute\", "
          "between flat ground and the incline", RESULT,
          lambda r: _mean(speeds(r, "uneven"), digits=2, unit="m/min"),
          lambda r, i: _in(r.walks["uneven"][i].speed_m_min, UNEVEN_SPEED),
          "the modelled floor is walked almost as easily as flat ground: Balance and LegDown "
          "recover a foot on a 31 mm object within a few ticks"),
    Claim("flat-best", "6.2.2, table 6.2", "flat ground is walked best of the four terrains",
          RESULT, lambda r: _mean(quality(r, "flat"), 100, 1, "%"),
          lambda r, i: all(r.walks["flat"][i].quality_tick > r.walks[t][i].quality_tick
                           for t in ("decline", "incline", "uneven")),
          "flat ground loses ≈ 14 points to the legs waiting for the PSS, the decline only a few "
          "more: a stumble can swap them"),
    Claim("decline-over-incline", "table 6.2", "decline 83 % > incline 79 %",
          calibration("the push pace gait.push_rate was introduced until the decline no "
                      "longer lost to Stand"),
          lambda r: f"decline − incline {_mean([d - c for d, c in zip(quality(r, 'decline'), quality(r, 'incline'), strict=True)], 100, 1, 'points')}",  # noqa: E501
          lambda r, i: r.walks["decline"][i].quality_tick > r.walks["incline"][i].quality_tick,
          "the incline's loss is Stand and Balance from the back legs; a short or unlucky decline"
          " run can lose as much"),
    Claim("incline-over-uneven", "table 6.2", "incline 79 % > uneven ground 71 %", RESULT,
          lambda r: f"incline − uneven {_mean([c - u for c, u in zip(quality(r, 'incline'), quality(r, 'uneven'), strict=True)], 100, 1, 'points')}",  # noqa: E501
          lambda r, i: r.walks["incline"][i].quality_tick > r.walks["uneven"][i].quality_tick,
          "documented deviation (owner's decision): uphill the back legs stall (Stand) and "
          "swing with the COG outside their support (Balance); the modelled uneven floor is "
          "easier than the thesis's"),
    *(
        Claim(f"p-{t}", "table 6.2", f"{t}: {100 * THESIS_P[t]:.0f} % (one run of 100 cycles)",
              RESULT, lambda r, t=t: _mean(quality(r, t), 100, 1, "%"),  # type: ignore[misc]
              lambda r, i, t=t: abs(r.walks[t][i].quality_tick - THESIS_P[t]) <= 0.05,  # type: ignore[misc]
              why)
        for t, why in (
            ("flat", "the legs stand out the rest of the interval after a paced unit (≈ 440 "
                     "of 500 ms)"),
            ("decline", "the decline is walked within a few points of the thesis's 83 %; a short "
                        "run spreads it"),
            ("incline", "the loaded back legs stall and stand, and their swings tip the body "
                        "back onto the 5° switch"),
            ("uneven", "the modelled floor is easier than the thesis's books under the carpet"),
        )
    ),
    Claim("too-short", "4.4, 5.3", "too short an interval leaves steps unfinished (assisting "
          "behaviours step in)",
          calibration("the stage timings and free speeds are derived from the 500 ms interval"),
          lambda r: _sweep_text(r, 300, (BALANCE, LEGDOWN, PROTECT), "assists"),
          lambda r, i: _sweep_share(r, 300, i, BALANCE, LEGDOWN, PROTECT)
          > _sweep_share(r, 450, i, BALANCE, LEGDOWN, PROTECT),
          'at 300 ms the swings are cut short, but in a short run few of them end in a stumble'),
    Claim("too-long", "4.4, 5.3", "too long an interval makes the legs stand",
          calibration("the push pace is set so that a unit fills ≈ 440 ms"),
          lambda r: _sweep_text(r, 600, (STAND,), "Stand"),
          lambda r, i: _sweep_share(r, 600, i, STAND) > _sweep_share(r, 450, i, STAND),
          "at 600 ms the legs stand out the interval after a paced unit (≈ 440 ms); only a run of"
          " a few cycles can miss it"),
    Claim("owci-flat", "6.3.1, fig. 6.4-a", "flat ground: action 3, \"OWCI … 495 ms ± 7.5 ms\"",
          RESULT,
          lambda r: "learned " + _mean([o.wci_ms for o in r.learn["flat"]], digits=0, unit="ms")
          + f"; 495 ms on {sum(o.wci_ms == 495 for o in r.learn['flat'])}/{len(r.seeds)}",
          lambda r, i: r.learn["flat"][i].wci_ms == 495,
          "Q(IW, a) is flat (≈ +1) across 480-555 ms: every interval that fits the Forward "
          "and leaves little Stand is ideal, and the greedy choice among them is noise"),
    Claim("owci-same", "6.3.2", "\"the robot has the same OWCI for all terrains\"", RESULT,
          lambda r: "; ".join(f"{t} " + _mean([o.wci_ms for o in r.learn[t]], digits=0)
                              for t in r.learn) + " ms",
          lambda r, i: len({r.learn[t][i].wci_ms for t in r.learn}) == 1,
          "no incline cycle is IW (a Balance in every cycle), so Q(IW, ·) stays 0 and its greedy "
          "action is the first, 465 ms; elsewhere the IW actions tie within noise"),
    Claim("about-200", "6.3.1", "\"could actually find its optimal policy in about 200 "
          "learning steps\"", RESULT,
          lambda r: "greedy interval settles for good after "
          + _mean([float(o.settle_step or 0) for o in r.learn["flat"]], digits=0, unit="steps"),
          lambda r, i: 133 <= (r.learn["flat"][i].settle_step or 0) <= 300,
          "on most seeds the greedy interval locks in within ≈ 20 steps: the first interval "
          "sampled that gives IW cycles climbs toward +1.1 while the other, equally good ones are"
          " each explored 3 % of the steps; on a few seeds one of them overtakes it after step "
          "1000. Settling early here is committing among ties, not finding one optimum"),
    Claim("learning-order", "6.3.2", "learning quality (the optimal Q value) decreases flat > "
          "decline > incline > uneven", RESULT,
          lambda r: ", ".join(f"{t} " + _mean([final_q(o) for o in r.learn[t]], digits=2)
                              for t in r.learn),
          lambda r, i: final_q(r.learn["flat"][i]) > final_q(r.learn["decline"][i])
          > final_q(r.learn["incline"][i]) > final_q(r.learn["uneven"][i]),
          "the final max Q(IW, a) is ≈ +1 wherever some interval gives IW cycles and 0 where "
          "none does (the incline): the uneven ground's IW cycles rank it above the decline"),
    Claim("limit-incline", "6.2.2", "\"a maximum incline of 5.1 degrees\"",
          calibration("robot.SLOPE_LOAD = 5.3 is set so that the stance legs stall near 5°"),
          lambda r: _limit_text(r, "incline"),
          lambda r, i: _limit_ok(r, "incline", i, 5.1),
          "the stalled legs still creep up a little past the limit on some seeds, or stop a "
          "little before it"),
    Claim("limit-decline", "6.2.2", "\"walk down a decline of up to 8.3 degrees, being limited "
          "by … the balance sensor\"", RESULT,
          lambda r: _limit_text(r, "decline"),
          lambda r, i: _limit_ok(r, "decline", i, 8.3),
          "past ≈ 7.5° Balance and Protect hold ≈ 80 % of the leg-ticks (P ≈ 10 %), as the "
          "thesis's \"limited by the balance sensor\", but the robot still creeps down at ≥ 0.65 "
          "m/min to ≈ 9°; progress is not monotone in the slope near the limit (falls come and "
          "go), so a bracket is one of several crossings"),
    Claim("limit-obstacles", "6.2.2", "\"obstacles of a maximum height of 65 mm\"",
          calibration("the foot lift (α β from 0.6 to 0.3) is set to 68 mm"),
          lambda r: _limit_text(r, "obstacles"),
          lambda r, i: _limit_ok(r, "obstacles", i, 65.0),
          "few of the sparse course's obstacles lie in a foot's path and a swinging foot that "
          "meets a face is carried on through it, so higher obstacles are often walked; progress "
          "is not monotone in the height (falls come and go), so a bracket is one of several "
          "crossings"),
)


def _sweep_share(r: Results, wci: int, i: int, *codes: int) -> float:
    return r.sweep[wci][i].share(*codes) if wci in r.sweep else float("nan")


def _sweep_text(r: Results, wci: int, codes: tuple[int, ...], what: str) -> str:
    if wci not in r.sweep or 450 not in r.sweep:
        return "not run"
    a = [o.share(*codes) for o in r.sweep[wci]]
    b = [o.share(*codes) for o in r.sweep[450]]
    return f"{what} at {wci} ms " + _mean(a, 100, 1, "%") + " vs 450 ms " + _mean(b, 100, 1, "%")


def _limit_text(r: Results, name: str) -> str:
    bs = r.limits[name]
    unit = bs[0].limit.unit if bs else ""
    at_top = sum(b.top_walked for b in bs)
    res = max((b.resolution for b in bs), default=0.0)
    txt = _mean([b.estimate for b in bs], digits=1, unit=unit) + f" (± {res:.2g} per seed)"
    return txt + (f"; walked at the top of the range on {at_top}" if at_top else "")


def _limit_ok(r: Results, name: str, i: int, thesis: float) -> bool:
    b = r.limits[name][i]
    return not b.top_walked and abs(b.estimate - thesis) <= LIMIT_TOL * thesis
