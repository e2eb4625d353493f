"""One run of an experiment: what to walk (:class:`Task`) and what came of it (:class:`Outcome`).

A task is plain, picklable data, so that the same task runs in this process, in a worker of
a local process pool or on a Dask worker on another machine, and gives the same outcome bit
for bit (its :attr:`Outcome.digest` is :meth:`hil.closed_loop.RunResult.digest`).  The
outcome keeps what the report needs and not the per-tick arrays: the figures of the run,
one behaviour code per leg per phase step, a few steady cycles per tick for the behaviour
plots, and, when learning, the Q(IW, a) learning curve.

Walking quality, three readings of the thesis's P = Σ(Forward + Backward) / Σ(all):

* **per tick**: over every leg-tick (the controller's :func:`walking_quality`);
* **per phase step, priority**: one code per leg per CPP cycle, the assisting behaviour if
  one ran in the step (:func:`hil.analysis.cycle_codes`);
* **per phase step, sampled**: the code each leg shows at one instant of the step, a
  fraction φ of the interval after the CPP fired (:data:`SAMPLING_PHASES`).
"""

from __future__ import annotations

import importlib
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from types import ModuleType

import numpy as np
import numpy.typing as npt

from gateway.robot import RobotDescription, load_robot
from hil.analysis import cycle_codes
from hil.closed_loop import RunResult, run

__all__ = [
    "CONSTANT_PLACES",
    "SAMPLING_PHASES",
    "Outcome",
    "Task",
    "execute",
    "sampled_cycle_codes",
    "settling_step",
]

#: instants within a phase step (fraction of the interval after the firing) at which the
#: per-step reading samples each leg's code
SAMPLING_PHASES: tuple[float, ...] = (0.05, 0.15, 0.25, 0.35, 0.45, 0.55, 0.65, 0.75, 0.85, 0.95)
#: cycles skipped at the start of the per-tick excerpt (the robot finding its feet)
EXCERPT_FROM_CYCLE = 12
EXCERPT_CYCLES = 20
#: where a constant of :attr:`Task.constants` lives: "robot.SLOPE_LOAD" is
#: ``hil.model.robot.SLOPE_LOAD``; "gait.push_rate" is a key of the robot description
CONSTANT_PLACES = {
    "robot": "hil.model.robot",
    "body": "hil.model.body",
    "cylinders": "hil.model.cylinders",
    "sensors": "hil.model.sensors",
    "terrain": "hil.terrain",
}


@dataclass(frozen=True)
class Task:
    """One closed-loop run: terrain, seed, length, interval or learning, learner options.

    ``group`` names the part of the experiment it belongs to (e.g. ``"terrain"``,
    ``"sweep"``, ``"limit:incline"``, ``"learn"``); ``learner`` overrides keys of the robot
    description's ``[learner]`` table (e.g. ``(("trace_lambda", 0.9),)``).
    """

    group: str
    terrain: str
    seed: int
    cycles: int
    wci_ms: int | None = None
    learn: bool = False
    learner: tuple[tuple[str, float | bool], ...] = ()
    label: str = ""
    #: model constants ("robot.SLOPE_LOAD") or gait keys ("gait.push_rate") changed for this
    #: run only (studies of the constants, ``studies/terrain_order.py``); () for the model as
    #: derived
    constants: tuple[tuple[str, float], ...] = ()

    def describe(self) -> str:
        what = "learning" if self.learn else f"WCI {self.wci_ms or 500} ms"
        opts = "".join(f", {k}={v}" for k, v in self.learner)
        return f"{self.group}: {self.terrain}, seed {self.seed}, {self.cycles} cycles, {what}{opts}"


@dataclass(frozen=True)
class Outcome:
    """What came of a task (shapes in the field comments; all arrays are small)."""

    task: Task
    digest: str  #: RunResult.digest: equal digests, bit-identical runs
    n_ticks: int
    tick_hz: int
    cycles: int
    distance_m: float
    falls: int
    wci_ms: int  #: the fixed interval, or the learned one (greedy IW action)
    shares: tuple[float, ...]  #: fraction of all leg-ticks per table 6.1 code, shape (9,)
    #: per leg (LF RF LB RB), fraction of its ticks per code, shape (4, 9)
    leg_shares: tuple[tuple[float, ...], ...]
    quality_tick: float
    quality_priority: float
    quality_sampled: tuple[float, ...]  #: per SAMPLING_PHASES, shape (len(SAMPLING_PHASES),)
    steps: npt.NDArray[np.int8]  #: one code per leg per phase step, shape (n_cycles, 4)
    excerpt: npt.NDArray[np.int8]  #: per tick, EXCERPT_CYCLES steady cycles, shape (n, 4)
    iw_fraction: float  #: fraction of the cycles judged IW
    q_iw: npt.NDArray[np.float64] | None = None  #: Q(IW, a) per step, shape (steps, n_a)
    actions: npt.NDArray[np.int32] | None = None  #: WCI (ms) of each column, same shape
    settle_step: int | None = None  #: learning step after which the greedy WCI stays put
    extra: dict[str, float] = field(default_factory=dict)

    @property
    def speed_m_min(self) -> float:
        return 60.0 * self.distance_m * self.tick_hz / self.n_ticks if self.n_ticks else 0.0

    def share(self, *codes: int) -> float:
        """Fraction of all leg-ticks in the given table 6.1 codes."""
        return sum(self.shares[c] for c in codes)


def sampled_cycle_codes(
    codes: npt.ArrayLike, fired: npt.ArrayLike, phase: float
) -> npt.NDArray[np.int8]:
    """Each leg's code at one instant of every complete CPP cycle, shape (n_cycles, 4).

    ``phase`` in [0, 1) is where in the cycle: the tick ``start + floor(phase · length)``.
    """
    c = np.asarray(codes)
    starts = np.flatnonzero(np.asarray(fired, dtype=bool))
    if len(starts) < 2:
        return np.zeros((0, 4), dtype=np.int8)
    lengths = np.diff(starts)
    at = starts[:-1] + np.floor(phase * lengths).astype(np.intp)
    return c[at].astype(np.int8)


def _walking(steps: npt.NDArray[np.int8]) -> float:
    return float(np.count_nonzero((steps >= 1) & (steps <= 4)) / steps.size) if steps.size else 0.0


def settling_step(greedy_ms: npt.ArrayLike) -> int:
    """The learning step (1-based) from which the greedy interval never changes again.

    ``greedy_ms`` is the greedy IW interval after each step, shape (n_steps,).
    """
    g = np.asarray(greedy_ms)
    if g.size == 0:
        raise ValueError("no learning steps")
    changed = np.flatnonzero(g != g[-1])
    return 1 if changed.size == 0 else int(changed[-1]) + 2


@contextmanager
def constants_applied(constants: tuple[tuple[str, float], ...]) -> Iterator[RobotDescription]:
    """Set the module constants for the duration (restored after, whatever happens); yield
    the robot description with the gait keys changed.

    Raises
    ------
    KeyError
        A constant in an unknown place or one its module does not have (nothing is left
        changed).
    """
    saved: list[tuple[ModuleType, str, object]] = []
    gait: dict[str, float] = {}
    try:
        for key, value in constants:
            where, name = key.split(".")
            if where == "gait":
                gait[name] = value
                continue
            if where not in CONSTANT_PLACES:
                raise KeyError(f"unknown place {where!r} of a constant: {sorted(CONSTANT_PLACES)}")
            module = importlib.import_module(CONSTANT_PLACES[where])
            if not hasattr(module, name):
                raise KeyError(f"{CONSTANT_PLACES[where]} has no constant {name}")
            saved.append((module, name, getattr(module, name)))
            setattr(module, name, value)
        yield load_robot().replace(gait=gait) if gait else load_robot()
    finally:
        for mod, const, old in reversed(saved):
            setattr(mod, const, old)


def execute(task: Task) -> Outcome:
    """Run one task in this process (what every worker calls)."""
    with constants_applied(task.constants) as robot:
        if task.learner:
            robot = robot.replace(learner=dict(task.learner))
        r: RunResult = run(task.terrain, cycles=task.cycles, wci_ms=task.wci_ms,
                           learn=task.learn, seed=task.seed, robot=robot)
    steps = cycle_codes(r.codes, r.fired)
    counts = np.bincount(r.codes.astype(np.intp).ravel(), minlength=9)
    total = max(1, r.codes.size)
    fires = np.flatnonzero(r.fired)
    lo = fires[EXCERPT_FROM_CYCLE] if len(fires) > EXCERPT_FROM_CYCLE else 0
    hi = fires[EXCERPT_FROM_CYCLE + EXCERPT_CYCLES] if len(
        fires) > EXCERPT_FROM_CYCLE + EXCERPT_CYCLES else r.n_ticks
    states = r.cycle_states
    settle = None
    if r.learning and r.q_iw_trace is not None and len(r.q_iw_trace):
        settle = settling_step(r.greedy_wci_trace())
    return Outcome(
        task=task,
        digest=r.digest(),
        n_ticks=r.n_ticks,
        tick_hz=r.tick_hz,
        cycles=r.cycles,
        distance_m=r.distance_m,
        falls=r.falls,
        wci_ms=r.wci_ms,
        shares=tuple(float(c) / total for c in counts),
        leg_shares=tuple(
            tuple(float(c) / max(1, r.n_ticks) for c in np.bincount(
                r.codes[:, leg].astype(np.intp), minlength=9))
            for leg in range(4)
        ),
        quality_tick=r.walking_quality,
        quality_priority=_walking(steps),
        quality_sampled=tuple(
            _walking(sampled_cycle_codes(r.codes, r.fired, ph)) for ph in SAMPLING_PHASES
        ),
        steps=steps,
        excerpt=r.codes[lo:hi].copy(),
        iw_fraction=states.count(0) / len(states) if states else 0.0,
        q_iw=r.q_iw_trace,
        actions=r.actions_trace,
        settle_step=settle,
    )
