"""Pot calibration, joint by joint: drive each cylinder slowly to both ends and check the pot.

:class:`CalibrationProgram` stands in for the walking controller in ``fourphase calibrate``.
For each of the 16 cylinders, on the operator's go (``operator("go")``, or at once with
``auto_go``):

1. **rest**: every valve safe, ``rest_ms`` of samples: the pot's noise at rest;
2. **extend**: the cylinder's valve EXTEND at a low duty until the pot stops moving (its
   range over the last ``settle_ms`` within ``settle_counts``) or ``timeout_ms``: the raw
   count at full extension;
3. **contract**: the same the other way: the raw count at full contraction;
4. **return**: EXTEND again until the pot is back near where it started, so every joint
   is left about where it was.

The checks (:func:`check`): a range of at least ``min_range`` counts, noise at rest at most
``max_noise``, a sweep that moved one way (``min_monotonic`` of the moving steps), the ends
off the A/D rails, and each end reached before the timeout.  :func:`write_robot` puts the
results into the robot description (raw_min = contracted, raw_max = extended, so a pot
mounted the other way round gives raw_max < raw_min) and :func:`drift` compares them with
an earlier calibration.  Sans-I/O and deterministic: time is the samples' ``t_us``.
"""

from __future__ import annotations

import itertools
import re
import statistics
import tomllib
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from firmware_proto.messages import N_VALVES, State, Valve, ValveMode
from gateway.exceptions import RobotDescriptionError
from gateway.jog import JogResult
from gateway.robot import CYLINDERS, RobotDescription, parse_robot

__all__ = ["CalibrationProgram", "JointResult", "check", "drift", "write_robot"]

ADC_MAX = 1023
SAFE = tuple(Valve(ValveMode.LOCK, 0) for _ in range(N_VALVES))


@dataclass
class JointResult:
    """What one cylinder's pot did."""

    leg: str
    cylinder: str
    valve: int
    adc: int
    skipped: bool = False
    rest: list[int] = field(default_factory=list)
    extended: int | None = None
    contracted: int | None = None
    extend_s: float = 0.0
    contract_s: float = 0.0
    monotonic: float = 1.0  #: the worse of the two sweeps
    timed_out: list[str] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    checked: bool = False  #: measured to the end and checked (not cut short by a stop)

    @property
    def name(self) -> str:
        return f"{self.leg} {self.cylinder}"

    @property
    def noise(self) -> float:
        return statistics.pstdev(self.rest) if len(self.rest) > 1 else 0.0

    @property
    def ok(self) -> bool:
        return (self.checked and not self.skipped and not self.problems
                and self.extended is not None)

    def to_dict(self) -> dict[str, Any]:
        return {"joint": self.name, "valve": self.valve, "adc": self.adc,
                "skipped": self.skipped, "extended": self.extended,
                "contracted": self.contracted, "noise": round(self.noise, 2),
                "monotonic": round(self.monotonic, 3), "problems": list(self.problems),
                "ok": self.ok}


@dataclass(frozen=True)
class Limits:
    min_range: int = 150  #: counts between the two ends
    max_noise: float = 3.0  #: counts, standard deviation at rest
    min_monotonic: float = 0.9  #: of the steps that moved, the share in the sweep's direction
    rail_margin: int = 2  #: an end this close to 0 or 1023 is at the rail


def check(r: JointResult, limits: Limits = Limits()) -> list[str]:
    """The problems with one joint's measurements (empty: it makes sense)."""
    out: list[str] = []
    for what in r.timed_out:
        out.append(f"did not reach its {what} end before the timeout (air on? blocked?)")
    if r.extended is None or r.contracted is None:
        return out or ["not measured"]
    span = abs(r.extended - r.contracted)
    if span < limits.min_range:
        out.append(f"range {span} counts < {limits.min_range}: is the pot connected and "
                   "the cylinder moving?")
    if r.noise > limits.max_noise:
        out.append(f"noisy at rest: {r.noise:.1f} counts (limit {limits.max_noise:g})")
    if r.monotonic < limits.min_monotonic:
        out.append(f"not monotonic: only {100 * r.monotonic:.0f} % of the moves went one way "
                   "(a loose or worn pot?)")
    for end, v in (("extended", r.extended), ("contracted", r.contracted)):
        if v <= limits.rail_margin or v >= ADC_MAX - limits.rail_margin:
            out.append(f"the {end} end reads {v}, at the A/D rail: the pot's travel is "
                       "beyond its range (check its mounting)")
    return out


def _monotonic(samples: list[int], noise: float, end: int, settle: int) -> float:
    """Of the steps that moved more than the noise, the share in the sweep's direction;
    the plateau at the end (within the settle band) is left out."""
    band = settle + 3 * noise
    moving = [v for v in samples if abs(v - end) > band]
    if len(moving) < 2:
        return 1.0
    sign = 1 if end >= moving[0] else -1
    thresh = max(1.5, 4.3 * noise)  # three standard deviations of a difference of two samples
    moved = with_dir = 0
    for a, b in itertools.pairwise(moving):
        d = b - a
        if abs(d) > thresh:
            moved += 1
            with_dir += (d > 0) == (sign > 0)
    return with_dir / moved if moved else 1.0


class CalibrationProgram:
    """See the module docstring.

    Parameters
    ----------
    robot
        Which valve drives which cylinder, which A/D reads it.
    auto_go
        Start each joint without waiting for the operator (``--yes``).
    tell
        Called with each line worth printing (a prompt, a joint's result).
    """

    def __init__(self, robot: RobotDescription, *, auto_go: bool = False, duty: int = 35,
                 rest_ms: int = 300, settle_ms: int = 400, settle_counts: int = 3,
                 timeout_ms: int = 8000, limits: Limits = Limits(),
                 tell: Callable[[str], None] | None = None,
                 only: set[str] | None = None) -> None:
        self.robot = robot
        self.auto_go = auto_go
        self.duty = duty
        self.rest_us, self.settle_us = rest_ms * 1000, settle_ms * 1000
        self.settle_counts = settle_counts
        self.timeout_us = timeout_ms * 1000
        self.limits = limits
        self.tell = tell or (lambda _line: None)
        self.results: list[JointResult] = []
        for leg in robot.legs:
            for name, cyl in zip(CYLINDERS, leg.cylinders, strict=True):
                if only is None or f"{leg.name}.{name}" in only:
                    self.results.append(JointResult(leg.name, name, cyl.valve, cyl.adc))
        self.index = 0
        self.phase = "wait"
        self.finished = not self.results
        self._go = auto_go
        self._skip = False
        self._t0 = 0
        self._window: deque[tuple[int, int]] = deque()
        self._sweep: list[int] = []
        self._start_raw = 0
        self._announced = False

    # ------------------------------------------------------------------ the operator
    def operator(self, action: str) -> None:
        """``go``: start the joint that waits; ``skip``: leave it as it is."""
        if self.phase != "wait":
            return
        if action == "go":
            self._go = True
        elif action == "skip":
            self._skip = True

    @property
    def current(self) -> JointResult | None:
        return self.results[self.index] if self.index < len(self.results) else None

    # ------------------------------------------------------------------ the step
    def step(self, state: State) -> JogResult:
        r = self.current
        if r is None:
            self.finished = True
            return JogResult(SAFE)
        t = state.t_us
        raw = state.adc[r.adc]
        if self.phase == "wait":
            if not self._announced:
                self._announced = True
                self.tell(f"[{self.index + 1}/{len(self.results)}] {r.name} (valve {r.valve}, "
                          f"A/D {r.adc}, now {raw}): "
                          + ("driving it to both ends" if self.auto_go else
                             "Enter = drive it slowly to both ends, s = skip, space = e-stop"))
            if self._skip:
                r.skipped = True
                self.tell(f"    {r.name}: skipped, its calibration is left as it was")
                self._next()
            elif self._go:
                self._begin("rest", t)
            return JogResult(SAFE)
        if self.phase == "rest":
            r.rest.append(raw)
            if t - self._t0 >= self.rest_us:
                self._start_raw = round(statistics.fmean(r.rest))
                self._begin("extend", t)
            return JogResult(SAFE)
        if self.phase in ("extend", "contract"):
            self._sweep.append(raw)
            w = self._window
            w.append((t, raw))
            while w and t - w[0][0] > self.settle_us:
                w.popleft()
            moving_for = t - self._t0
            values = [v for _, v in w]
            settled = (moving_for >= self.settle_us
                       and max(values) - min(values) <= self.settle_counts + 3 * r.noise)
            if settled or moving_for >= self.timeout_us:
                end = round(statistics.fmean(values[-5:]))
                mono = _monotonic(self._sweep, r.noise, end, self.settle_counts)
                r.monotonic = min(r.monotonic, mono)
                if not settled:
                    r.timed_out.append(self.phase[:-1] + "ed")
                if self.phase == "extend":
                    r.extended, r.extend_s = end, moving_for / 1e6
                    self._begin("contract", t)
                else:
                    r.contracted, r.contract_s = end, moving_for / 1e6
                    self._begin("return", t)
                return JogResult(SAFE)
            mode = ValveMode.EXTEND if self.phase == "extend" else ValveMode.CONTRACT
            return self._drive(r, mode)
        # return: back toward where it started, closed loop on the pot
        assert self.phase == "return"
        target = self._start_raw
        ext, con = r.extended, r.contracted
        assert ext is not None and con is not None
        toward_ext = (target - raw) * (ext - con) > 0
        if abs(raw - target) <= max(8, self.settle_counts) or t - self._t0 >= self.timeout_us:
            self._finish_joint(r)
            return JogResult(SAFE)
        return self._drive(r, ValveMode.EXTEND if toward_ext else ValveMode.CONTRACT)

    def _drive(self, r: JointResult, mode: ValveMode) -> JogResult:
        cmd = list(SAFE)
        cmd[r.valve] = Valve(mode, self.duty)
        return JogResult(tuple(cmd))

    def _begin(self, phase: str, t: int) -> None:
        self.phase = phase
        self._t0 = t
        self._window.clear()
        self._sweep = []

    def _finish_joint(self, r: JointResult) -> None:
        r.problems = check(r, self.limits)
        r.checked = True
        if r.ok:
            ext, con = r.extended or 0, r.contracted or 0
            sense = "reversed" if ext < con else "direct"
            self.tell(f"    {r.name}: contracted {con}, extended {ext} (range {abs(ext - con)}, "
                      f"noise {r.noise:.1f}, {sense}): ok")
        else:
            self.tell(f"    {r.name}: PROBLEM: " + "; ".join(r.problems))
        self._next()

    def _next(self) -> None:
        self.index += 1
        self.phase = "wait"
        self._go = self.auto_go
        self._skip = False
        self._announced = False
        if self.index >= len(self.results):
            self.finished = True

    # ------------------------------------------------------------------ the console
    def status(self) -> dict[str, Any]:
        r = self.current
        return {"program": "calibrate", "index": self.index, "of": len(self.results),
                "joint": None if r is None else r.name, "phase": self.phase,
                "finished": self.finished, "results": [x.to_dict() for x in self.results
                                                       if x.extended is not None or x.skipped]}


# ---------------------------------------------------------------------- the robot file
_CYL_RE = r"(?m)^(\s*{cyl}\s*=\s*\{{[^}}\n]*?raw_min\s*=\s*)(-?\d+)(\s*,\s*raw_max\s*=\s*)(-?\d+)"


def write_robot(text: str, results: list[JointResult]) -> tuple[str, RobotDescription]:
    """``text`` (a robot TOML) with every good joint's raw_min/raw_max replaced; comments
    and layout are kept.  Returns the new text and its parsed description (validated).

    Raises
    ------
    RobotDescriptionError
        If a cylinder's line cannot be found or the result does not validate.
    """
    sections = list(re.finditer(r"(?m)^\[legs\.(\w+)\]\s*$", text))
    out = text
    for r in results:
        if not r.ok:
            continue
        assert r.extended is not None and r.contracted is not None
        sec = next((m for m in sections if m.group(1) == r.leg), None)
        if sec is None:
            raise RobotDescriptionError(f"no [legs.{r.leg}] table in the robot file",
                                        f"legs.{r.leg}")
        start = sec.end()
        nxt = next((m.start() for m in sections if m.start() > start), len(out))
        body = out[start:nxt]
        pattern = re.compile(_CYL_RE.format(cyl=r.cylinder))
        lo, hi = r.contracted, r.extended

        def put(m: re.Match[str], lo: int = lo, hi: int = hi) -> str:
            return f"{m.group(1)}{lo}{m.group(3)}{hi}"

        new_body, n = pattern.subn(put, body, 1)
        if n != 1:
            raise RobotDescriptionError(
                f"legs.{r.leg}.{r.cylinder}: no inline table with raw_min and raw_max",
                f"legs.{r.leg}.{r.cylinder}")
        out = out[:start] + new_body + out[nxt:]
        sections = list(re.finditer(r"(?m)^\[legs\.(\w+)\]\s*$", out))
    try:
        robot = parse_robot(tomllib.loads(out))
    except tomllib.TOMLDecodeError as exc:
        raise RobotDescriptionError(f"the calibrated robot file is not TOML: {exc}") from exc
    return out, robot


def drift(old: RobotDescription, results: list[JointResult]) -> list[dict[str, Any]]:
    """Per measured joint: the earlier calibration, the new one, and the change."""
    rows = []
    for r in results:
        if r.extended is None or r.contracted is None:
            continue
        cyl = old.leg(r.leg).cylinders[CYLINDERS.index(r.cylinder)]
        span = abs(cyl.raw_max - cyl.raw_min) or 1
        d_min, d_max = r.contracted - cyl.raw_min, r.extended - cyl.raw_max
        rows.append({"joint": r.name, "old": (cyl.raw_min, cyl.raw_max),
                     "new": (r.contracted, r.extended), "d_min": d_min, "d_max": d_max,
                     "percent": round(100 * max(abs(d_min), abs(d_max)) / span, 1)})
    return rows
