"""Terrains of thesis 6.1: flat ground, incline, decline, uneven ground, and their parameters.

A terrain is a height field ``height(x, y)`` in metres over the world plane (``x`` the
walking direction, ``y`` to the left); the robot starts at ``x = 0`` walking toward ``+x``.

* ``flat``: the laboratory floor.
* ``incline``: a 3.5° slope up in the walking direction; ``decline``: 5.0° down.
* ``uneven``: flat floor strewn with books and irregular articles under the carpet, at
  most 31 mm high, 3-5 of them in every 0.5 m of a 1 m wide walking lane, so the feet
  meet them on most steps (thesis fig. 6.1-d); the layout is drawn from a seed, cell by
  cell, so any walking distance is covered and the same seed gives the same floor.
* ``slope:DEG`` (positive up, negative down) and ``obstacles:MM`` to search for the limits
  (thesis: incline 5.1°, decline 8.3°, obstacles 65 mm).  The obstacle course of the
  limit search is sparser, as the thesis's was (12 obstacles on a 3.5 m × 5.4 m floor):
  1-3 obstacles in every 0.5 m of a 2 m wide strip, which the feet meet now and then.

:func:`parse_terrain` turns a specification string into a terrain, with clear errors.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field

from hil.exceptions import TerrainSpecError

__all__ = [
    "DECLINE_DEG",
    "INCLINE_DEG",
    "UNEVEN_MAX_MM",
    "Obstacle",
    "Slope",
    "Terrain",
    "UnevenGround",
    "parse_terrain",
]

INCLINE_DEG = 3.5  #: thesis 6.1
DECLINE_DEG = 5.0  #: thesis 6.1
UNEVEN_MAX_MM = 31.0  #: thesis 6.1
MAX_SLOPE_DEG = 30.0  #: beyond this a "slope" is a wall for a 16 kg walker
MAX_OBSTACLE_MM = 200.0  #: higher than the robot's knees

_CELL_M = 0.5  #: obstacle layout cell (fore-aft) of the uneven ground
_STRIP_M = 1.0  #: obstacles of the limit search lie within |y| <= this of the walking line
_UNEVEN_MIN_PER_CELL = 3  #: objects per cell of the thesis's uneven ground: at least this
_UNEVEN_EXTRA_PER_CELL = 2  #: ... and up to this many more
_UNEVEN_STRIP_M = 0.5  #: ... within |y| <= this (the feet are 0.36 m apart)
_EDGE_M = 0.03  #: the carpet drapes over an obstacle edge over this width
_SIDE_MIN_M = 0.10  #: an object's sides are this long ...
_SIDE_SPAN_M = 0.20  #: ... up to this much longer
_HEIGHT_MIN_FRACTION = 0.3  #: an object is 30 %-100 % of the maximum height


class Terrain:
    """A height field.  Subclasses override :meth:`height`; ``name`` is its specification."""

    name: str = "flat"

    def height(self, x: float, y: float) -> float:
        """Ground height (m) at world position ``(x, y)``."""
        return 0.0

    def slope_deg(self) -> float:
        """The mean slope along the walking direction (degrees, positive uphill)."""
        return 0.0


@dataclass(frozen=True)
class Slope(Terrain):
    """A plane rising ``deg`` degrees in the walking direction (negative: a decline)."""

    deg: float
    name: str = field(default="", compare=False)
    _tan: float = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_tan", math.tan(math.radians(self.deg)))
        if not self.name:
            object.__setattr__(self, "name", f"slope:{self.deg:g}")

    def height(self, x: float, y: float) -> float:
        return x * self._tan

    def slope_deg(self) -> float:
        return self.deg


@dataclass(frozen=True, slots=True)
class Obstacle:
    """A flat-topped object under the carpet: a rectangle ``[x0, x1] × [y0, y1]`` of height h."""

    x0: float
    x1: float
    y0: float
    y1: float
    h: float

    def height(self, x: float, y: float) -> float:
        """Height of the carpet over this obstacle at (x, y) (0 away from it)."""
        dx = self.x0 - x if x < self.x0 else x - self.x1 if x > self.x1 else 0.0
        dy = self.y0 - y if y < self.y0 else y - self.y1 if y > self.y1 else 0.0
        d = dx if dx > dy else dy
        if d >= _EDGE_M:
            return 0.0
        return self.h * (1.0 - d / _EDGE_M)


class UnevenGround(Terrain):
    """Flat floor with obstacles of height up to ``max_mm`` laid out from ``seed``.

    Each 0.5 m cell along the walking direction holds ``per_cell`` (inclusive range)
    obstacles (books, boxes) of 0.10-0.30 m side, 30 %-100 % of the maximum height,
    within ``strip_m`` of the walking line.  The defaults are the limit search's course;
    ``parse_terrain("uneven")`` lays the denser floor of thesis 6.1.
    """

    def __init__(
        self,
        max_mm: float = UNEVEN_MAX_MM,
        seed: int = 0,
        name: str = "",
        per_cell: tuple[int, int] = (1, 3),
        strip_m: float = _STRIP_M,
    ) -> None:
        if not 0.0 < max_mm <= MAX_OBSTACLE_MM:
            raise TerrainSpecError(
                f"obstacle height must be in (0, {MAX_OBSTACLE_MM:g}] mm, got {max_mm:g}"
            )
        self.max_m = max_mm / 1000.0
        self.seed = seed
        self.name = name or f"obstacles:{max_mm:g}"
        if not 0 <= per_cell[0] <= per_cell[1] or not 0.3 <= strip_m <= 5.0:
            raise TerrainSpecError(
                f"obstacle layout needs 0 <= min <= max objects per cell and a 0.3-5 m strip, "
                f"got {per_cell} and {strip_m:g} m"
            )
        self.per_cell = per_cell
        self.strip_m = strip_m
        self._cells: dict[int, tuple[Obstacle, ...]] = {}
        #: each cell's obstacles as plain (x0, x1, y0, y1, h) tuples, for :meth:`height`
        self._boxes: dict[int, tuple[tuple[float, float, float, float, float], ...]] = {}

    def _cell(self, k: int) -> tuple[Obstacle, ...]:
        cell = self._cells.get(k)
        if cell is None:
            rng = random.Random(f"uneven:{self.seed}:{k}")
            obs = []
            strip = self.strip_m
            for _ in range(rng.randint(*self.per_cell)):
                w = rng.uniform(_SIDE_MIN_M, _SIDE_MIN_M + _SIDE_SPAN_M)
                d = rng.uniform(_SIDE_MIN_M, _SIDE_MIN_M + _SIDE_SPAN_M)
                x0 = k * _CELL_M + rng.uniform(0.0, _CELL_M - w)
                y0 = rng.uniform(-strip, strip - d)
                h = self.max_m * rng.uniform(_HEIGHT_MIN_FRACTION, 1.0)
                obs.append(Obstacle(x0, x0 + w, y0, y0 + d, h))
            cell = tuple(obs)
            self._cells[k] = cell
        return cell

    def obstacles(self, x0: float, x1: float) -> list[Obstacle]:
        """The obstacles whose cells overlap ``[x0, x1]`` (for plots and tests)."""
        return [o for k in range(math.floor(x0 / _CELL_M), math.floor(x1 / _CELL_M) + 1)
                for o in self._cell(k)]

    def height(self, x: float, y: float) -> float:
        k = math.floor(x / _CELL_M)
        h = 0.0
        edge = _EDGE_M
        boxes = self._boxes
        for kk in (k - 1, k, k + 1):
            cell = boxes.get(kk)
            if cell is None:
                cell = boxes[kk] = tuple((o.x0, o.x1, o.y0, o.y1, o.h) for o in self._cell(kk))
            for x0, x1, y0, y1, oh in cell:
                # Obstacle.height inline (the hot path of the uneven ground); an obstacle
                # farther than the carpet's drape along x gives 0.0, which never raises h
                dx = x0 - x if x < x0 else x - x1 if x > x1 else 0.0
                if dx >= edge:
                    continue
                dy = y0 - y if y < y0 else y - y1 if y > y1 else 0.0
                d = dx if dx > dy else dy
                if d >= edge:
                    continue
                v = oh * (1.0 - d / edge)
                if v > h:
                    h = v
        return h


def parse_terrain(spec: str, seed: int = 0) -> Terrain:
    """A terrain from its specification.

    Parameters
    ----------
    spec
        ``flat``, ``incline``, ``decline``, ``uneven``, ``slope:DEG`` or ``obstacles:MM``.
    seed
        Layout seed of the uneven ground (ignored by the others).

    Raises
    ------
    TerrainSpecError
        An unknown name, a missing or non-numeric parameter, or one out of range.
    """
    s = spec.strip().lower()
    if s == "flat":
        return Terrain()
    if s == "incline":
        return Slope(INCLINE_DEG, name="incline")
    if s == "decline":
        return Slope(-DECLINE_DEG, name="decline")
    if s == "uneven":
        return UnevenGround(
            UNEVEN_MAX_MM,
            seed,
            name="uneven",
            per_cell=(_UNEVEN_MIN_PER_CELL, _UNEVEN_MIN_PER_CELL + _UNEVEN_EXTRA_PER_CELL),
            strip_m=_UNEVEN_STRIP_M,
        )
    kind, sep, arg = s.partition(":")
    if sep and kind in ("slope", "obstacles"):
        try:
            value = float(arg)
        except ValueError:
            raise TerrainSpecError(
                f"terrain {spec!r}: {kind} needs a number after ':', got {arg!r}"
            ) from None
        if not math.isfinite(value):
            raise TerrainSpecError(f"terrain {spec!r}: {kind} must be finite")
        if kind == "slope":
            if abs(value) > MAX_SLOPE_DEG:
                raise TerrainSpecError(
                    f"terrain {spec!r}: slope must be within ±{MAX_SLOPE_DEG:g}°, got {value:g}"
                )
            return Slope(value)
        return UnevenGround(value, seed)
    raise TerrainSpecError(
        f"unknown terrain {spec!r}: expected flat, incline, decline, uneven, "
        "slope:DEG or obstacles:MM"
    )
