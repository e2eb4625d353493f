"""Why a simulated walk loses walking quality: the model-side measurements behind the codes.

The behaviour codes say *which* assisting behaviours ran; these figures say what in the
model set them off, so that a change to the model or the controller can be judged by its
mechanism rather than by the walking quality alone (``docs/kinematic-model.md``, "What
still does not hold", was worked out with them):

* **the static stability margin of each leg's swing** - the distance of the centre of
  gravity inside the triangle of the three other feet while that leg is the only one in
  the air during its Forward; negative means the body tips toward the lifted foot;
* **the tilt-switch closures** per side (5° switches), each put down to the largest of the
  three terms the mercury sees: the body's tilt, its acceleration ("movement
  activation"), or the jolt of a landing;
* **the body's pitch and roll** (5th, 50th and 95th percentiles, relative to gravity);
* per leg, **the Forwards that ended with the foot still in the air** (the finish timed
  out and Backward@3 sets the foot down), and **the net slide of its stance foot** along
  the walking direction (a stance foot that the other legs drag forward, or that slides
  back under a push the body does not follow).

:class:`Diagnostics` is an ``on_step`` callback for :func:`hil.closed_loop.run`;
:func:`diagnose` runs a walk with it.  ``fourphase sim --diagnose`` prints the report.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gateway.controller import StepResult, walking_quality
from gateway.robot import LEG_NAMES, RobotDescription
from hil.closed_loop import CODE_NAMES, RunResult, SimState, run
from hil.model.robot import RobotModel
from hil.model.sensors import IMPACT_GAIN
from hil.terrain import Terrain

__all__ = ["Diagnosis", "Diagnostics", "LegDiagnosis", "SwitchDiagnosis", "diagnose"]

_FORWARD = 4
_ENDS_FORWARD = (1, 2, 3, 5)  #: codes that follow a Forward that ran to its end
SIDES = ("front", "back", "left", "right")
CAUSES = ("tilt", "acceleration", "landing")
_BIT5 = (0, 2, 4, 6)  #: bit of each side's 5° switch in the tilt state (sensor order)


@dataclass(frozen=True)
class LegDiagnosis:
    """One leg's figures.  Margins in mm as (5th, 50th, 95th) percentiles."""

    name: str
    forwards: int  #: Forwards that ran to their end
    finished_in_air: int  #: ... of which the foot was still in the air at the end
    swing_ticks: int  #: ticks this leg was the only one in the air, in its Forward
    margin_mm: tuple[float, float, float] | None  #: static margin over those ticks
    slide_m: float  #: net slide of the stance foot along the walking direction (+ forward)
    shares: dict[str, float]  #: fraction of the ticks in each behaviour


@dataclass(frozen=True)
class SwitchDiagnosis:
    """The 5° switch of one side: how often it closed and what closed it."""

    side: str
    closures: int
    on_fraction: float  #: fraction of the ticks it was closed
    causes: dict[str, int]  #: closures by the largest term at the closing tick


@dataclass(frozen=True)
class Diagnosis:
    """The figures of one walk (see the module docstring)."""

    terrain: str
    ticks: int
    walking_quality: float
    pitch_deg: tuple[float, float, float]
    roll_deg: tuple[float, float, float]
    legs: tuple[LegDiagnosis, ...]
    switches: tuple[SwitchDiagnosis, ...]

    def leg(self, name: str) -> LegDiagnosis:
        """The figures of leg ``name`` (LF RF LB RB)."""
        return self.legs[LEG_NAMES.index(name)]

    def switch(self, side: str) -> SwitchDiagnosis:
        """The figures of the 5° switch of ``side`` (front back left right)."""
        return self.switches[SIDES.index(side)]

    def format(self) -> str:
        """A human-readable report."""
        p, r = self.pitch_deg, self.roll_deg
        lines = [
            f"diagnosis ({self.terrain}, {self.ticks} ticks, walking quality "
            f"{100 * self.walking_quality:.1f} %)",
            f"body pitch p5/p50/p95 {p[0]:+.2f} / {p[1]:+.2f} / {p[2]:+.2f}°, "
            f"roll {r[0]:+.2f} / {r[1]:+.2f} / {r[2]:+.2f}°",
            "leg  swing margin mm (p5/p50/p95, ticks)   Forwards ending in the air"
            "   stance-foot slide m",
        ]
        for g in self.legs:
            m = g.margin_mm
            margin = (f"{m[0]:+5.0f} / {m[1]:+5.0f} / {m[2]:+5.0f} ({g.swing_ticks:5d})"
                      if m is not None else f"{'-':>27}")
            lines.append(f"{g.name:<4} {margin}          {g.finished_in_air:3d} of "
                         f"{g.forwards:3d}              {g.slide_m:+6.2f}")
        lines.append("5° switch  closures  closed   by tilt / acceleration / landing")
        for s in self.switches:
            c = s.causes
            lines.append(f"{s.side:<10} {s.closures:8d}  {100 * s.on_fraction:5.1f} %   "
                         f"{c['tilt']:4d} / {c['acceleration']:4d} / {c['landing']:4d}")
        return "\n".join(lines)


class Diagnostics:
    """Collects the figures tick by tick: pass it as ``on_step`` to the closed loop."""

    def __init__(self) -> None:
        self._codes: list[tuple[int, int, int, int]] = []
        self._pitch: list[float] = []
        self._roll: list[float] = []
        self._margins: list[list[float]] = [[], [], [], []]
        self._forwards = [0, 0, 0, 0]
        self._in_air = [0, 0, 0, 0]
        self._slide = [0.0, 0.0, 0.0, 0.0]
        self._foot_x: list[float | None] = [None, None, None, None]
        self._prev_codes = (0, 0, 0, 0)
        self._prev_tilt = 0
        self._closures = [[0, 0, 0] for _ in SIDES]
        self._closed_ticks = [0, 0, 0, 0]
        self.terrain = ""

    def __call__(self, state: SimState, res: StepResult, model: RobotModel) -> None:
        body = model.body
        if not self._codes:
            self.terrain = model.terrain.name
        lf, rf, lb, rb = res.observation.legs
        codes = (lf.code, rf.code, lb.code, rb.code)
        self._codes.append(codes)
        pitch = math.atan(body.a)
        roll = math.atan(body.b)
        self._pitch.append(math.degrees(pitch))
        self._roll.append(math.degrees(roll))
        contact = body.contact
        air = [i for i in range(4) if not contact[i]]
        if len(air) == 1 and codes[air[0]] == _FORWARD:
            margin = model.stability_margin()
            if margin is not None:
                self._margins[air[0]].append(1000.0 * margin)
        prev = self._prev_codes
        feet = model.feet
        for i in range(4):
            if prev[i] == _FORWARD and codes[i] in _ENDS_FORWARD:
                self._forwards[i] += 1
                self._in_air[i] += not contact[i]
            x = body.x + feet[i][0]
            last = self._foot_x[i]
            if contact[i] and last is not None:
                self._slide[i] += x - last
            self._foot_x[i] = x if contact[i] else None
        self._prev_codes = codes
        # The 5° switches: a closure is put down to the largest term of the apparent tilt.
        tilt = model.tilt.state
        acc_back, acc_right = model.tilt.acceleration_tilt()
        jolt = IMPACT_GAIN * body.impact
        terms = (
            (-pitch, -acc_back, -jolt * body.impact_a),  # front side lower
            (pitch, acc_back, jolt * body.impact_a),  # back side lower
            (-roll, -acc_right, -jolt * body.impact_b),  # left side lower
            (roll, acc_right, jolt * body.impact_b),  # right side lower
        )
        for k, bit in enumerate(_BIT5):
            on = tilt >> bit & 1
            if on:
                self._closed_ticks[k] += 1
                if not self._prev_tilt >> bit & 1:
                    t = terms[k]
                    self._closures[k][max(range(3), key=t.__getitem__)] += 1
        self._prev_tilt = tilt

    def report(self, result: RunResult | None = None) -> Diagnosis:
        """The figures collected so far (``result``: the run's, for its walking quality)."""
        n = len(self._codes)
        if n == 0:
            raise ValueError("no ticks collected: pass the Diagnostics as on_step to run()")
        codes = np.array(self._codes, dtype=np.int8)

        def pct(values: list[float]) -> tuple[float, float, float]:
            p5, p50, p95 = np.percentile(values, [5, 50, 95])
            return float(p5), float(p50), float(p95)

        legs = []
        for i, name in enumerate(LEG_NAMES):
            col = np.bincount(codes[:, i].astype(np.intp), minlength=9)
            legs.append(LegDiagnosis(
                name=name,
                forwards=self._forwards[i],
                finished_in_air=self._in_air[i],
                swing_ticks=len(self._margins[i]),
                margin_mm=pct(self._margins[i]) if self._margins[i] else None,
                slide_m=self._slide[i],
                shares={CODE_NAMES[c]: float(col[c]) / n for c in range(9) if col[c]},
            ))
        switches = tuple(
            SwitchDiagnosis(side, sum(self._closures[k]), self._closed_ticks[k] / n,
                            dict(zip(CAUSES, self._closures[k], strict=True)))
            for k, side in enumerate(SIDES)
        )
        quality = result.walking_quality if result is not None else walking_quality(codes)
        return Diagnosis(self.terrain, n, quality, pct(self._pitch), pct(self._roll),
                         tuple(legs), switches)


def diagnose(
    terrain: Terrain | str = "flat",
    *,
    cycles: int = 100,
    seed: int = 0,
    wci_ms: int | None = None,
    robot: RobotDescription | None = None,
) -> Diagnosis:
    """Walk ``cycles`` CPP cycles in process (:func:`hil.closed_loop.run`) and diagnose it."""
    diag = Diagnostics()
    result = run(terrain, cycles=cycles, seed=seed, wci_ms=wci_ms, robot=robot, on_step=diag)
    return diag.report(result)
