"""The robot description: channels, calibration, gait geometry, timings (a validated TOML file).

``load_robot()`` reads the packaged thesis robot (``gateway/robots/peng2006.toml``);
``load_robot(path)`` reads another file; ``parse_robot(mapping)`` validates an already parsed
mapping.  Every problem raises :class:`~gateway.exceptions.RobotDescriptionError` naming the
offending key: an unknown key, a missing key, a value of the wrong type, a value out of
range, or a valve channel / A/D channel / digital-input bit used twice.

The conventions (stroke fractions, swing positions, tilt switches) are documented at the top
of the TOML file; this module only enforces and exposes them.
"""

from __future__ import annotations

import copy
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from gateway.exceptions import RobotDescriptionError
from gateway.limits import SEED_MAX, wci_problem, wci_range_ms

__all__ = [
    "LEGAL_PSS",
    "LEG_NAMES",
    "CppDescription",
    "CylinderDescription",
    "DutyDescription",
    "GaitDescription",
    "InputsDescription",
    "LearnerDescription",
    "LegDescription",
    "RobotDescription",
    "TimeoutsDescription",
    "load_robot",
    "parse_robot",
]

LEG_NAMES: tuple[str, ...] = ("LF", "RF", "LB", "RB")  #: order of ``RobotDescription.legs``
CYLINDERS: tuple[str, ...] = ("alpha", "beta", "gamma", "delta")
N_VALVES = 16
N_ADC = 16
N_DI = 12

#: The four phase signal sets the CPP cycles through (digits LF LB RF RB, each 0→3→2→1→0).
LEGAL_PSS: tuple[str, ...] = ("0321", "3210", "2103", "1032")


@dataclass(frozen=True, slots=True)
class CylinderDescription:
    """One cylinder: the valve channel driving it and the pot that measures its stroke."""

    valve: int
    adc: int
    raw_min: int  #: A/D count at stroke fraction 0 (fully contracted)
    raw_max: int  #: A/D count at stroke fraction 1 (fully extended); may be < raw_min

    def to_fraction(self, raw: int) -> float:
        """Stroke fraction 0..1 of a raw A/D count (clamped to the calibrated range)."""
        s = (raw - self.raw_min) / (self.raw_max - self.raw_min)
        return 0.0 if s < 0.0 else 1.0 if s > 1.0 else s

    def to_raw(self, fraction: float) -> int:
        """Raw A/D count of a stroke fraction (clamped to 0..1 first, rounded to a count)."""
        f = 0.0 if fraction < 0.0 else 1.0 if fraction > 1.0 else fraction
        return round(self.raw_min + f * (self.raw_max - self.raw_min))


@dataclass(frozen=True, slots=True)
class LegDescription:
    """One leg: whether it is a front leg, its side, its foot switch and its four cylinders."""

    name: str
    front: bool
    side: str  #: ``"left"`` or ``"right"``
    foot_di: int  #: bit of STATE.di that is 1 while the foot presses on the ground
    alpha: CylinderDescription
    beta: CylinderDescription
    gamma: CylinderDescription
    delta: CylinderDescription
    swing_min: float  #: γ stroke fraction (front leg) at position a (copied from [gait])
    swing_max: float  #: γ stroke fraction (front leg) at position d (copied from [gait])

    @property
    def cylinders(self) -> tuple[CylinderDescription, ...]:
        """(α, β, γ, δ)."""
        return (self.alpha, self.beta, self.gamma, self.delta)

    def swing_to_gamma(self, p: float) -> float:
        """γ stroke fraction at swing position ``p`` (0 = a, rearmost; 1 = d, foremost).

        A front leg swings forward by extending γ, a back leg by contracting it.
        """
        s = self.swing_min + p * (self.swing_max - self.swing_min)
        return s if self.front else 1.0 - s

    def gamma_to_swing(self, s: float) -> float:
        """Inverse of :meth:`swing_to_gamma` (not clamped: beyond a/d gives < 0 / > 1)."""
        g = s if self.front else 1.0 - s
        return (g - self.swing_min) / (self.swing_max - self.swing_min)


@dataclass(frozen=True, slots=True)
class DutyDescription:
    full: int  #: percent, "full duty"
    half: int  #: percent, every other actuation


@dataclass(frozen=True, slots=True)
class GaitDescription:
    a: float
    b: float
    c: float
    d: float
    swing_min: float
    swing_max: float
    tolerance: float  #: a swing position / stroke target counts as reached within this
    lift: float  #: α/β stroke of a lifted leg (swing stage)
    stance: float  #: α/β stroke of the neutral standing leg
    delta_neutral: float  #: δ stroke of the neutral posture
    safe_swing: float  #: swing position p of the Protect "safe" posture
    stall_move: float  #: a push driven ``timeouts.stall`` moving the swing less than this stalled
    push_rate: float  #: swing fraction per second a Backward push is paced to (closed loop)

    @property
    def positions(self) -> tuple[float, float, float, float]:
        """(a, b, c, d)."""
        return (self.a, self.b, self.c, self.d)


@dataclass(frozen=True, slots=True)
class TimeoutsDescription:
    """Stage timeouts in ms (quantised to ticks by the controller)."""

    stand: int
    forward_prepare: int
    forward_swing: int
    forward_finish: int
    backward: int
    balance: int
    legdown: int
    protect: int
    recover: int  #: a 5° tilt lasting longer than this triggers Protect ("not recovered")
    stall: int  #: a Backward push that has not moved ``gait.stall_move`` in this long gives up


@dataclass(frozen=True, slots=True)
class CppDescription:
    wci_ms: int
    initial_pss: str


@dataclass(frozen=True, slots=True)
class LearnerDescription:
    enabled: bool
    seed: int
    alpha: float
    gamma: float
    epsilon: float
    wci_base_ms: int
    wci_step_ms: int
    n_actions: int
    steps: int
    trace_lambda: float
    refine: bool
    refine_every: int  #: learning steps per level of the coarse-to-fine action grid
    refine_min_step_ms: int  #: the finest grid spacing refinement goes down to
    iw_quality: float  #: least walking quality P of a cycle that counts as ideal walking

    def action_ms(self, i: int) -> int:
        """WCI of action index ``i`` (0-based): ``wci_base_ms + (i + 1) * wci_step_ms``."""
        return self.wci_base_ms + (i + 1) * self.wci_step_ms


@dataclass(frozen=True, slots=True)
class InputsDescription:
    """Digital-input bit numbers of the eight tilt switches."""

    tilt_front_5: int
    tilt_front_10: int
    tilt_back_5: int
    tilt_back_10: int
    tilt_left_5: int
    tilt_left_10: int
    tilt_right_5: int
    tilt_right_10: int


@dataclass(frozen=True, slots=True)
class RobotDescription:
    name: str
    tick_hz: int
    adc_bits: int
    duty: DutyDescription
    gait: GaitDescription
    timeouts: TimeoutsDescription
    cpp: CppDescription
    learner: LearnerDescription
    inputs: InputsDescription
    legs: tuple[LegDescription, ...]  #: LF, RF, LB, RB
    source: Mapping[str, Any] = field(repr=False, compare=False)  #: the validated mapping

    def wci_problem(self, ms: int) -> str | None:
        """Why ``ms`` cannot be this robot's walking cycle interval, or None."""
        return wci_problem(ms, self.tick_hz)

    def ticks(self, ms: int | float) -> int:
        """A duration in ms quantised to whole ticks at ``tick_hz`` (at least 1)."""
        return max(1, round(ms * self.tick_hz / 1000))

    def leg(self, name: str) -> LegDescription:
        for leg in self.legs:
            if leg.name == name:
                return leg
        raise KeyError(f"no leg {name!r}; legs are {', '.join(LEG_NAMES)}")

    def replace(self, **sections: Mapping[str, Any]) -> RobotDescription:
        """A copy with some keys overridden, validated like a file.

        Each keyword is a section of the file with the keys to change, e.g.
        ``robot.replace(cpp={"wci_ms": 480}, learner={"enabled": True})`` or
        ``robot.replace(legs={"LF": {"foot_di": 8}})``.
        """
        merged: dict[str, Any] = copy.deepcopy(dict(self.source))
        for section, changes in sections.items():
            _merge(merged, section, changes)
        return parse_robot(merged)


def _merge(target: dict[str, Any], key: str, changes: Any) -> None:
    if isinstance(changes, Mapping) and isinstance(target.get(key), dict):
        for k, v in changes.items():
            _merge(target[key], k, v)
    else:
        target[key] = changes


# ---------------------------------------------------------------------------------------
# Validation

_INT = "an integer"
_FLOAT = "a number"


class _Table:
    """A TOML table being read: tracks which keys were consumed to report unknown ones."""

    def __init__(self, data: Any, path: str) -> None:
        if not isinstance(data, Mapping):
            raise RobotDescriptionError(
                f"{path or 'robot description'}: expected a table, got {type(data).__name__}",
                path,
            )
        self.data = data
        self.path = path
        self.used: set[str] = set()

    def key(self, name: str) -> str:
        return f"{self.path}.{name}" if self.path else name

    def raw(self, name: str) -> Any:
        if name not in self.data:
            raise RobotDescriptionError(f"missing key {self.key(name)!r}", self.key(name))
        self.used.add(name)
        return self.data[name]

    def table(self, name: str) -> _Table:
        return _Table(self.raw(name), self.key(name))

    def get_int(self, name: str, lo: int, hi: int) -> int:
        v = self.raw(name)
        if isinstance(v, bool) or not isinstance(v, int):
            raise self._type(name, v, _INT)
        return int(self._range(name, v, lo, hi))

    def get_float(self, name: str, lo: float, hi: float) -> float:
        v = self.raw(name)
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise self._type(name, v, _FLOAT)
        return float(self._range(name, v, lo, hi))

    def get_bool(self, name: str) -> bool:
        v = self.raw(name)
        if not isinstance(v, bool):
            raise self._type(name, v, "true or false")
        return v

    def get_str(self, name: str, choices: tuple[str, ...] | None = None) -> str:
        v = self.raw(name)
        if not isinstance(v, str):
            raise self._type(name, v, "a string")
        if choices is not None and v not in choices:
            raise RobotDescriptionError(
                f"{self.key(name)} = {v!r} is not one of {', '.join(map(repr, choices))}",
                self.key(name),
            )
        if not v:
            raise RobotDescriptionError(f"{self.key(name)} must not be empty", self.key(name))
        return v

    def done(self) -> None:
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            raise RobotDescriptionError(
                f"unknown key {self.key(unknown[0])!r}"
                + (f" (and {len(unknown) - 1} more)" if len(unknown) > 1 else ""),
                self.key(unknown[0]),
            )

    def _type(self, name: str, v: Any, want: str) -> RobotDescriptionError:
        return RobotDescriptionError(
            f"{self.key(name)} must be {want}, got {type(v).__name__} {v!r}", self.key(name)
        )

    def _range(self, name: str, v: Any, lo: Any, hi: Any) -> Any:
        if not lo <= v <= hi:
            raise RobotDescriptionError(
                f"{self.key(name)} = {v!r} is out of range {lo}..{hi}", self.key(name)
            )
        return v


def _order(t: _Table, names: tuple[str, ...], values: tuple[float, ...]) -> None:
    for i in range(len(names) - 1):
        if not values[i] < values[i + 1]:
            raise RobotDescriptionError(
                f"{t.key(names[i])} = {values[i]} must be less than "
                f"{t.key(names[i + 1])} = {values[i + 1]}",
                t.key(names[i + 1]),
            )


class _Unique:
    """Reports the second use of a channel / bit, naming both keys."""

    def __init__(self, what: str) -> None:
        self.what = what
        self.seen: dict[int, str] = {}

    def add(self, value: int, key: str) -> None:
        if value in self.seen:
            raise RobotDescriptionError(
                f"{key}: {self.what} {value} is already used by {self.seen[value]}", key
            )
        self.seen[value] = key


def parse_robot(data: Mapping[str, Any]) -> RobotDescription:
    """Validate a parsed robot description mapping and build the :class:`RobotDescription`."""
    top = _Table(data, "")
    r = top.table("robot")
    name = r.get_str("name")
    tick_hz = r.get_int("tick_hz", 1, 10_000)
    adc_bits = r.get_int("adc_bits", 8, 16)
    r.done()
    raw_hi = (1 << adc_bits) - 1

    t = top.table("duty")
    duty = DutyDescription(full=t.get_int("full", 1, 100), half=t.get_int("half", 1, 100))
    t.done()
    if duty.half > duty.full:
        raise RobotDescriptionError(
            f"duty.half = {duty.half} must not exceed duty.full = {duty.full}", "duty.half"
        )

    t = top.table("gait")
    gait = GaitDescription(
        a=t.get_float("a", 0.0, 1.0),
        b=t.get_float("b", 0.0, 1.0),
        c=t.get_float("c", 0.0, 1.0),
        d=t.get_float("d", 0.0, 1.0),
        swing_min=t.get_float("swing_min", 0.0, 1.0),
        swing_max=t.get_float("swing_max", 0.0, 1.0),
        tolerance=t.get_float("tolerance", 0.001, 0.2),
        lift=t.get_float("lift", 0.0, 1.0),
        stance=t.get_float("stance", 0.0, 1.0),
        delta_neutral=t.get_float("delta_neutral", 0.0, 1.0),
        safe_swing=t.get_float("safe_swing", 0.0, 1.0),
        stall_move=t.get_float("stall_move", 0.001, 0.2),
        push_rate=t.get_float("push_rate", 0.05, 10.0),
    )
    t.done()
    _order(t, ("a", "b", "c", "d"), gait.positions)
    _order(t, ("swing_min", "swing_max"), (gait.swing_min, gait.swing_max))
    _order(t, ("lift", "stance"), (gait.lift, gait.stance))

    t = top.table("timeouts")
    timeouts = TimeoutsDescription(
        **{
            k: t.get_int(k, 1, 60_000)
            for k in (
                "stand",
                "forward_prepare",
                "forward_swing",
                "forward_finish",
                "backward",
                "balance",
                "legdown",
                "protect",
                "recover",
                "stall",
            )
        }
    )
    t.done()

    wci_lo, wci_hi = wci_range_ms(tick_hz)
    t = top.table("cpp")
    cpp = CppDescription(
        wci_ms=t.get_int("wci_ms", wci_lo, wci_hi),
        initial_pss=t.get_str("initial_pss", LEGAL_PSS),
    )
    t.done()

    t = top.table("learner")
    learner = LearnerDescription(
        enabled=t.get_bool("enabled"),
        seed=t.get_int("seed", 0, SEED_MAX),
        alpha=t.get_float("alpha", 0.0, 1.0),
        gamma=t.get_float("gamma", 0.0, 1.0),
        epsilon=t.get_float("epsilon", 0.0, 1.0),
        wci_base_ms=t.get_int("wci_base_ms", 1, 60_000),
        wci_step_ms=t.get_int("wci_step_ms", 1, 60_000),
        n_actions=t.get_int("n_actions", 1, 1000),
        steps=t.get_int("steps", 1, 10_000_000),
        trace_lambda=t.get_float("trace_lambda", 0.0, 1.0),
        refine=t.get_bool("refine"),
        refine_every=t.get_int("refine_every", 1, 10_000_000),
        refine_min_step_ms=t.get_int("refine_min_step_ms", 1, 60_000),
        iw_quality=t.get_float("iw_quality", 0.0, 1.0),
    )
    t.done()
    if learner.action_ms(learner.n_actions - 1) > wci_hi:
        raise RobotDescriptionError(
            f"learner: the largest action wci_base_ms + n_actions * wci_step_ms exceeds "
            f"{wci_hi} ms",
            "learner.n_actions",
        )
    if learner.action_ms(0) < wci_lo:
        raise RobotDescriptionError(
            f"learner: the smallest action wci_base_ms + wci_step_ms is shorter than one "
            f"control tick ({wci_lo} ms at tick_hz {tick_hz})",
            "learner.wci_base_ms",
        )

    di_bits = _Unique("digital-input bit")
    t = top.table("inputs")
    names = tuple(
        f"tilt_{side}_{deg}" for side in ("front", "back", "left", "right") for deg in (5, 10)
    )
    bits = {}
    for n in names:
        bits[n] = t.get_int(n, 0, N_DI - 1)
        di_bits.add(bits[n], t.key(n))
    inputs = InputsDescription(**bits)
    t.done()

    valves = _Unique("valve channel")
    adcs = _Unique("A/D channel")
    legs_t = top.table("legs")
    legs = []
    for leg_name in LEG_NAMES:
        lt = legs_t.table(leg_name)
        front = lt.get_bool("front")
        side = lt.get_str("side", ("left", "right"))
        foot = lt.get_int("foot_di", 0, N_DI - 1)
        di_bits.add(foot, lt.key("foot_di"))
        cyls = []
        for cyl in CYLINDERS:
            ct = lt.table(cyl)
            c = CylinderDescription(
                valve=ct.get_int("valve", 0, N_VALVES - 1),
                adc=ct.get_int("adc", 0, N_ADC - 1),
                raw_min=ct.get_int("raw_min", 0, raw_hi),
                raw_max=ct.get_int("raw_max", 0, raw_hi),
            )
            ct.done()
            if c.raw_min == c.raw_max:
                raise RobotDescriptionError(
                    f"{ct.key('raw_max')} = {c.raw_max} equals raw_min: the pot has no range",
                    ct.key("raw_max"),
                )
            valves.add(c.valve, ct.key("valve"))
            adcs.add(c.adc, ct.key("adc"))
            cyls.append(c)
        lt.done()
        expect_front = leg_name.endswith("F")
        expect_side = "left" if leg_name.startswith("L") else "right"
        if front != expect_front:
            raise RobotDescriptionError(
                f"{lt.key('front')} = {str(front).lower()} contradicts the leg name {leg_name}",
                lt.key("front"),
            )
        if side != expect_side:
            raise RobotDescriptionError(
                f"{lt.key('side')} = {side!r} contradicts the leg name {leg_name}",
                lt.key("side"),
            )
        legs.append(
            LegDescription(
                name=leg_name,
                front=front,
                side=side,
                foot_di=foot,
                alpha=cyls[0],
                beta=cyls[1],
                gamma=cyls[2],
                delta=cyls[3],
                swing_min=gait.swing_min,
                swing_max=gait.swing_max,
            )
        )
    legs_t.done()
    top.done()
    return RobotDescription(
        name=name,
        tick_hz=tick_hz,
        adc_bits=adc_bits,
        duty=duty,
        gait=gait,
        timeouts=timeouts,
        cpp=cpp,
        learner=learner,
        inputs=inputs,
        legs=tuple(legs),
        source=copy.deepcopy(dict(data)),
    )


def load_robot(path: str | Path | None = None) -> RobotDescription:
    """Read and validate a robot description; ``None`` = the packaged thesis robot."""
    try:
        if path is None:
            text = (resources.files("gateway") / "robots" / "peng2006.toml").read_text("utf-8")
            where = "gateway/robots/peng2006.toml"
        else:
            text = Path(path).read_text("utf-8")
            where = str(path)
    except OSError as exc:
        raise RobotDescriptionError(f"cannot read robot description {path}: {exc}") from exc
    except UnicodeDecodeError as exc:
        raise RobotDescriptionError(f"{path}: not a TOML text file (not UTF-8: {exc})") from exc
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise RobotDescriptionError(f"{where}: not valid TOML: {exc}") from exc
    try:
        return parse_robot(data)
    except RobotDescriptionError as exc:
        raise RobotDescriptionError(f"{where}: {exc}", exc.key) from exc
