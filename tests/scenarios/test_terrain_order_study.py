"""The terrain-order study (studies/terrain_order.py) measures the model it says it does."""

from __future__ import annotations

import random
from pathlib import Path

import pytest

import hil.model.body as body_module
import hil.model.robot as robot_module
import hil.terrain as terrain_module
from hil.closed_loop import run
from studies.terrain_order import (
    FLOOR_PARAMETERS,
    SEEDS,
    TERRAINS,
    Outcome,
    draw,
    judge,
    plot,
    walk,
)

pytestmark = pytest.mark.scenario


def test_the_baseline_configuration_is_the_model_as_derived() -> None:
    direct = run("incline", cycles=100, seed=2)
    o = walk({}, "incline", 2)
    assert o.quality == direct.walking_quality
    assert o.speed == direct.speed_m_min


def test_a_configuration_reaches_the_model_and_the_controller_and_is_then_undone() -> None:
    before = (robot_module.SLOPE_SHARING, body_module.SNAP_TAN)
    baseline = walk({}, "flat", 1)
    # a slower push pace fills the interval: the legs stand less (measured 13 % -> 6 %)
    slower = walk({"gait.push_rate": 0.68}, "flat", 1)
    assert slower.stand < 0.6 * baseline.stand
    # the slope load shared evenly lets the loaded back legs keep pushing uphill
    shared = walk({"robot.SLOPE_SHARING": 1.0, "body.SNAP_TAN": 0.03}, "incline", 1)
    assert shared.speed > 1.3 * walk({}, "incline", 1).speed
    assert before == (robot_module.SLOPE_SHARING, body_module.SNAP_TAN)


def test_a_constant_that_does_not_exist_is_refused_and_nothing_is_left_changed() -> None:
    before = robot_module.SLOPE_LOAD
    with pytest.raises(KeyError, match="NO_SUCH"):
        walk({"robot.SLOPE_LOAD": 9.0, "robot.NO_SUCH": 1.0}, "flat", 1)
    assert before == robot_module.SLOPE_LOAD


def _runs(**changes: dict[str, float]) -> dict[tuple[str, int], Outcome]:
    # thesis-like figures: flat best and fastest but slower than the decline, ...
    base = {
        "flat": dict(quality=0.90, speed=7.0, stand=0.10, balance=0.01, legdown=0.01, falls=0),
        "decline": dict(quality=0.83, speed=8.0, stand=0.10, balance=0.08, legdown=0.01, falls=0),
        "incline": dict(quality=0.79, speed=3.0, stand=0.20, balance=0.03, legdown=0.02, falls=0),
        "uneven": dict(quality=0.71, speed=4.5, stand=0.10, balance=0.06, legdown=0.05, falls=0),
    }
    for terrain, fields in changes.items():
        base[terrain].update(fields)
    return {(t, s): Outcome(**base[t]) for t in TERRAINS for s in SEEDS}  # type: ignore[arg-type]


def test_the_thesis_figures_reach_the_target_and_keep_every_observation() -> None:
    v = judge(_runs())
    assert v.reaches_target
    assert v.broken == ()
    assert v.gaps == pytest.approx((8.0, 8.0, 8.0))


def test_an_incline_walked_well_but_fast_reaches_the_target_and_breaks_its_slowness() -> None:
    v = judge(_runs(incline={"speed": 5.0, "stand": 0.08}))
    assert v.reaches_target
    assert v.broken == ("incline much slower", "incline stands more")


def test_the_verdicts_are_plotted_against_the_incline_speed_ratio(tmp_path: Path) -> None:
    thesis_like, too_fast = judge(_runs()), judge(_runs(incline={"speed": 5.0}))
    assert thesis_like.incline_speed_ratio == pytest.approx(3.0 / 7.0)
    assert too_fast.incline_speed_ratio == pytest.approx(5.0 / 7.0)
    out = tmp_path / "order.png"
    plot([thesis_like, too_fast], out)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_floor_configuration_changes_only_the_uneven_ground_and_is_then_undone() -> None:
    config = draw(random.Random(3), FLOOR_PARAMETERS)
    assert isinstance(config["terrain._UNEVEN_MIN_PER_CELL"], int)
    before = terrain_module._HEIGHT_MIN_FRACTION
    # every object the full 31 mm, in a denser floor: harder to walk
    harsh = {"terrain._HEIGHT_MIN_FRACTION": 1.0, "terrain._UNEVEN_MIN_PER_CELL": 7}
    assert walk(harsh, "uneven", 1).quality < walk({}, "uneven", 1).quality - 0.03
    assert walk(harsh, "flat", 1) == walk({}, "flat", 1)
    assert before == terrain_module._HEIGHT_MIN_FRACTION


def test_a_constant_in_an_unknown_place_is_refused() -> None:
    with pytest.raises(KeyError, match="unknown place"):
        walk({"gateway.SOMETHING": 1.0}, "flat", 1)
