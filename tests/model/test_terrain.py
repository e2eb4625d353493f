"""Terrains and their specification strings."""

from __future__ import annotations

import math

import pytest

from hil.exceptions import TerrainSpecError
from hil.terrain import Slope, Terrain, UnevenGround, parse_terrain


def test_the_thesis_terrains_have_the_thesis_figures() -> None:
    assert parse_terrain("flat").height(3.0, 0.1) == 0.0
    inc = parse_terrain("incline")
    dec = parse_terrain("decline")
    assert inc.slope_deg() == 3.5 and dec.slope_deg() == -5.0
    assert inc.height(1.0, 0.0) == pytest.approx(math.tan(math.radians(3.5)))
    assert dec.height(1.0, 0.0) < 0.0
    assert isinstance(parse_terrain("uneven"), UnevenGround)


def test_uneven_ground_has_obstacles_up_to_31_mm_on_the_walking_line() -> None:
    g = parse_terrain("uneven", seed=2)
    heights = [g.height(x * 0.01, y * 0.05) for x in range(0, 600) for y in range(-4, 5)]
    assert max(heights) <= 0.031 + 1e-12
    assert max(heights) > 0.015
    assert sum(h > 0 for h in heights) > 0.05 * len(heights)


def test_the_uneven_floor_is_strewn_more_densely_than_the_limit_course() -> None:
    # thesis 6.1: books and articles under the carpet on the feet's path; the limit
    # search (thesis 6.2.2) had 12 obstacles on a 3.5 m x 5.4 m floor
    def covered(g: Terrain) -> float:
        pts = [(x * 0.01, y * 0.03) for x in range(0, 1000) for y in range(-6, 7)]
        return sum(g.height(x, y) > 0 for x, y in pts) / len(pts)

    for seed in (1, 2, 3):
        uneven, course = parse_terrain("uneven", seed), parse_terrain("obstacles:31", seed)
        assert covered(uneven) > 2 * covered(course)


def test_an_impossible_obstacle_layout_is_refused() -> None:
    with pytest.raises(TerrainSpecError, match="objects per cell"):
        UnevenGround(31, per_cell=(3, 1))
    with pytest.raises(TerrainSpecError, match="strip"):
        UnevenGround(31, strip_m=0.0)


def test_the_obstacle_layout_is_seeded() -> None:
    a = UnevenGround(31, seed=1).obstacles(0, 5)
    assert a == UnevenGround(31, seed=1).obstacles(0, 5)
    assert a != UnevenGround(31, seed=2).obstacles(0, 5)


def test_parametric_slopes_and_obstacles_search_the_limits() -> None:
    assert parse_terrain("slope:8.3") == Slope(8.3)
    assert parse_terrain("slope:-5").slope_deg() == -5.0
    g = parse_terrain("obstacles:65", seed=0)
    assert isinstance(g, UnevenGround) and g.max_m == pytest.approx(0.065)
    assert parse_terrain(" Flat ").name == "flat"
    assert type(parse_terrain("flat")) is Terrain


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("bumpy", "unknown terrain"),
        ("slope:", "needs a number"),
        ("slope:steep", "needs a number"),
        ("slope:45", "within"),
        ("slope:nan", "finite"),
        ("obstacles:0", "obstacle height"),
        ("obstacles:500", "obstacle height"),
        ("hills:3", "unknown terrain"),
    ],
)
def test_bad_terrain_specifications_are_refused_clearly(spec: str, message: str) -> None:
    with pytest.raises(TerrainSpecError, match=message):
        parse_terrain(spec)
