"""The diagnostics behind the walking quality: stability margins, switch causes, slides."""

from __future__ import annotations

import math
import random
from functools import cache

import pytest

from gateway.cli import main as fourphase
from hil.closed_loop import run
from hil.diagnostics import Diagnosis, Diagnostics, diagnose
from hil.model.body import Body, triangle_margin

SQUARE_X = [0.3, 0.3, -0.3, -0.3]  # LF RF LB RB
SQUARE_Y = [0.14, -0.14, 0.14, -0.14]


def test_a_point_inside_a_triangle_has_its_distance_to_the_nearest_edge_as_margin() -> None:
    xs, ys = [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]
    assert triangle_margin(xs, ys, 0.2, 0.1) == pytest.approx(0.1)
    # the same triangle wound the other way gives the same margin
    assert triangle_margin(xs[::-1], ys[::-1], 0.2, 0.1) == pytest.approx(0.1)


def test_a_point_outside_a_triangle_has_a_negative_margin() -> None:
    assert triangle_margin([0.0, 1.0, 0.0], [0.0, 0.0, 1.0], 0.5, -0.25) == pytest.approx(-0.25)
    assert triangle_margin([0.0, 1.0, 0.0], [0.0, 0.0, 1.0], 1.0, 1.0) == pytest.approx(
        -math.sqrt(0.5)
    )


def test_three_feet_in_a_line_make_no_triangle() -> None:
    with pytest.raises(ValueError, match="in line"):
        triangle_margin([0.0, 1.0, 2.0], [0.0, 0.0, 0.0], 0.5, 0.5)


def test_the_body_has_a_stability_margin_only_while_exactly_three_feet_touch() -> None:
    body = Body(lambda x, y: 0.0, 0.0, random.Random(0))
    square = [(SQUARE_X[i], SQUARE_Y[i], -0.5) for i in range(4)]
    body.step(square, (0.0, 0.0), 0.005)
    assert body.stability_margin() is None  # four feet down
    lifted = [*square[:2], (SQUARE_X[2], SQUARE_Y[2], -0.45), square[3]]  # LB up 5 cm
    body.step(lifted, (0.05, -0.05), 0.005)  # COG toward RF: the body rests on LF RF RB
    assert body.contact == [True, True, False, True]
    margin = body.stability_margin()
    assert margin is not None
    # the COG (0.05, -0.05) lies inside LF-RF-RB; its nearest edge is the LF-RB diagonal
    ex, ey = SQUARE_X[3] - SQUARE_X[0], SQUARE_Y[3] - SQUARE_Y[0]
    expected = abs(ex * (-0.05 - SQUARE_Y[0]) - ey * (0.05 - SQUARE_X[0])) / math.hypot(ex, ey)
    assert margin == pytest.approx(expected, abs=2e-3)  # (the tilt moves it a little)


def test_a_report_needs_collected_ticks() -> None:
    with pytest.raises(ValueError, match="no ticks"):
        Diagnostics().report()


def test_a_report_counts_every_tick_and_the_walking_quality_of_the_run() -> None:
    diag = Diagnostics()
    result = run("flat", cycles=8, seed=1, on_step=diag)
    report = diag.report()
    assert report.ticks == result.n_ticks and report.terrain == "flat"
    assert report.walking_quality == result.walking_quality
    for leg, counts in zip(report.legs, result.counts().values(), strict=True):
        assert leg.shares == pytest.approx({k: v / result.n_ticks for k, v in counts.items()})


@cache
def diagnosed(terrain: str) -> Diagnosis:
    return diagnose(terrain, cycles=60, seed=1)


@pytest.mark.scenario
def test_on_flat_ground_every_swing_keeps_the_centre_of_gravity_inside_its_support() -> None:
    flat = diagnosed("flat")
    for leg in flat.legs:
        assert leg.margin_mm is not None and leg.margin_mm[1] > 10.0, leg.name
        assert leg.swing_ticks > 500
    assert sum(s.closures for s in flat.switches) < 10
    assert abs(flat.pitch_deg[1]) < 2.0


@pytest.mark.scenario
def test_uphill_the_back_legs_swing_with_the_centre_of_gravity_outside_their_support() -> None:
    # docs/kinematic-model.md, "What still does not hold": the incline's Balance comes
    # from the back legs' swings, which tip the body back onto the 5° back switch.
    incline = diagnosed("incline")
    for name in ("LB", "RB"):
        margin = incline.leg(name).margin_mm
        assert margin is not None and margin[1] < 0.0, name
    for name in ("LF", "RF"):
        margin = incline.leg(name).margin_mm
        assert margin is not None and margin[1] > 10.0, name
    back = incline.switch("back")
    assert back.closures > 40 and back.causes["tilt"] > 0.9 * back.closures
    assert incline.switch("front").closures == 0


@pytest.mark.scenario
def test_downhill_the_front_switch_closes_on_the_tilt_and_the_back_one_stays_open() -> None:
    decline = diagnosed("decline")
    front = decline.switch("front")
    assert front.closures > 5 and front.causes["tilt"] > 0.9 * front.closures
    assert decline.switch("back").closures <= 2


def test_fourphase_sim_diagnose_prints_the_report(capsys: pytest.CaptureFixture[str]) -> None:
    assert fourphase(["sim", "--duration", "4", "--seed", "1", "--diagnose"]) == 0
    out = capsys.readouterr().out
    assert "walking quality" in out and "diagnosis (flat" in out
    assert "swing margin" in out and "5° switch" in out
    assert out.count("\nLF ") == 2  # the summary's row and the diagnosis's
