"""Thesis chapter 6 as a set of runs over seeds, and its results grouped for the report.

:class:`Plan` says what runs (per seed):

* the four terrains of 6.2 at the empirical 500 ms interval (``walk_cycles``, 100 as in
  table 6.2) and a longer flat walk for the correlations of figures 6.2-b/c;
* the 2000-step Sarsa run of 6.3 on each terrain (the per-terrain OWCI, thesis 6.3.2), and
  on flat ground Sarsa(λ) and coarse-to-fine refinement beside one-step Sarsa (on the first
  ``learner_seeds`` seeds, 10: the plan's costliest runs);
* the interval sweep: flat ground at each WCI of ``sweep_ms``;
* three limit searches by bisection (thesis 6.2.2: incline 5.1°, decline 8.3°, obstacles
  65 mm), on ``slope:DEG`` and ``obstacles:MM``.

**The walking criterion of the limit searches**, fixed before any search ran: a terrain is
*walked* when, over ``limit_cycles`` CPP cycles at the 500 ms interval, the robot advances
at :data:`WALKS_M_MIN` or more (a tenth of the thesis's flat-ground 6-7 m/min) and falls
at most :data:`WALKS_MAX_FALLS` time.  Each search first tries the top of its range (if
that is walked the limit is reported as at least that), then halves the bracket
``bisection_steps`` times, assuming what is walked at one value is walked at every lower
one; the limit is the bracket's middle, to ± half its width.  (Near the limits progress is
not monotone in the value: falls come and go; a bracket is then one crossing of several.)

:func:`collect` groups the outcomes by part and seed, sorted, whatever order they came in.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

from replay.experiment.tasks import Outcome, Task

__all__ = [
    "DEVELOPMENT_SEEDS",
    "LEARNER_VARIANTS",
    "LIMITS",
    "TERRAINS",
    "VERIFICATION_SEEDS",
    "WALKS_MAX_FALLS",
    "WALKS_M_MIN",
    "Bisection",
    "Limit",
    "Plan",
    "Results",
    "collect",
]

TERRAINS = ("flat", "decline", "incline", "uneven")
#: the seeds the model's and controller's constants were developed and tuned on (the docs'
#: and the old scenario tests' seeds 1-10): never used to verify
DEVELOPMENT_SEEDS: tuple[int, ...] = tuple(range(1, 11))
#: the seeds that verify: none of them was looked at while a constant was chosen
VERIFICATION_SEEDS: tuple[int, ...] = tuple(range(101, 201))
WALKS_M_MIN = 0.65  #: the limit searches' walking criterion: speed (m/min) ...
WALKS_MAX_FALLS = 1  #: ... and falls in the run
#: (name, learner overrides) compared for learning speed on flat ground
LEARNER_VARIANTS: tuple[tuple[str, tuple[tuple[str, float | bool], ...]], ...] = (
    ("one-step Sarsa", ()),
    ("Sarsa(λ), λ = 0.9", (("trace_lambda", 0.9),)),
    ("coarse-to-fine refinement", (("refine", True),)),
)


@dataclass(frozen=True)
class Limit:
    """One limit search: a terrain family, its range, the thesis's figure."""

    name: str
    spec: str  #: terrain specification with ``{}`` for the value
    lo: float  #: assumed walked (flat ground)
    hi: float  #: the top of the search
    thesis: float
    unit: str
    digits: int  #: the value's decimals in the specification

    def terrain(self, value: float) -> str:
        return self.spec.format(round(value, self.digits))


LIMITS: tuple[Limit, ...] = (
    Limit("incline", "slope:{}", 0.0, 12.0, 5.1, "°", 2),
    Limit("decline", "slope:-{}", 0.0, 15.0, 8.3, "°", 2),
    Limit("obstacles", "obstacles:{}", 0.0, 150.0, 65.0, "mm", 1),
)


def walks(o: Outcome) -> bool:
    """The limit searches' walking criterion (module docstring)."""
    return o.speed_m_min >= WALKS_M_MIN and o.falls <= WALKS_MAX_FALLS


@dataclass
class Bisection:
    """The state of one limit search on one seed: the bracket [lo, hi] and steps left."""

    limit: Limit
    seed: int
    lo: float
    hi: float
    steps_left: int
    top_walked: bool = False
    probes: list[tuple[float, bool]] = field(default_factory=list)

    @property
    def estimate(self) -> float:
        return self.hi if self.top_walked else 0.5 * (self.lo + self.hi)

    @property
    def resolution(self) -> float:
        return 0.0 if self.top_walked else 0.5 * (self.hi - self.lo)


@dataclass(frozen=True)
class Plan:
    """What the experiment runs; :meth:`quick` is the short CI version."""

    seeds: tuple[int, ...]
    walk_cycles: int = 100
    corr_cycles: int = 200
    learn_steps: int = 2000
    sweep_ms: tuple[int, ...] = (300, 350, 400, 450, 500, 550, 600)
    limit_cycles: int = 100
    bisection_steps: int = 5
    #: seeds of the Sarsa(λ) and refinement runs beside one-step Sarsa (the first
    #: ``learner_seeds`` of ``seeds``; each is a 2000-step run, the plan's costliest part)
    learner_seeds: int = 10
    quick: bool = False

    @classmethod
    def thesis(cls, n_seeds: int) -> Plan:
        return cls(seeds=VERIFICATION_SEEDS[:n_seeds])

    @classmethod
    def short(cls, n_seeds: int = 2) -> Plan:
        return cls(seeds=VERIFICATION_SEEDS[:n_seeds], walk_cycles=40, corr_cycles=60,
                   learn_steps=150, sweep_ms=(300, 450, 600), limit_cycles=30,
                   bisection_steps=3, quick=True)

    def tasks(self) -> list[Task]:
        """Every run that does not wait on another (the limit searches' first probes too)."""
        out: list[Task] = []
        for s in self.seeds:
            out += [Task("terrain", t, s, self.walk_cycles) for t in TERRAINS]
            out.append(Task("correlation", "flat", s, self.corr_cycles))
            out += [Task("sweep", "flat", s, self.walk_cycles, wci_ms=w)
                    for w in self.sweep_ms if w != 500]
            out += [Task("learn", t, s, self.learn_steps, learn=True) for t in TERRAINS]
            if s in self.seeds[: self.learner_seeds]:
                out += [Task("learner", "flat", s, self.learn_steps, learn=True,
                             learner=opts, label=name) for name, opts in LEARNER_VARIANTS[1:]]
        return out + [self._probe(b, b.hi) for b in self.bisections()]

    def bisections(self) -> list[Bisection]:
        return [Bisection(lim, s, lim.lo, lim.hi, self.bisection_steps)
                for lim in LIMITS for s in self.seeds]

    def _probe(self, b: Bisection, value: float) -> Task:
        return Task(f"limit:{b.limit.name}", b.limit.terrain(value), b.seed, self.limit_cycles,
                    label=repr(round(value, b.limit.digits)))


class LimitSearch:
    """The follow-up of the limit searches: each probe's outcome asks for the next probe."""

    def __init__(self, plan: Plan) -> None:
        self.plan = plan
        self.state = {(b.limit.name, b.seed): b for b in plan.bisections()}

    def __call__(self, o: Outcome) -> Sequence[Task]:
        if not o.task.group.startswith("limit:"):
            return ()
        b = self.state[o.task.group.split(":", 1)[1], o.task.seed]
        value = float(o.task.label)
        ok = walks(o)
        b.probes.append((value, ok))
        if value == b.hi and len(b.probes) == 1:  # the top of the range
            if ok:
                b.top_walked = True
                return ()
        elif ok:
            b.lo = value
        else:
            b.hi = value
        if b.steps_left == 0:
            return ()
        b.steps_left -= 1
        return (self.plan._probe(b, 0.5 * (b.lo + b.hi)),)


@dataclass
class Results:
    """The outcomes by part, each list sorted by seed (then by interval / variant)."""

    plan: Plan
    walks: dict[str, list[Outcome]]
    correlation: list[Outcome]
    sweep: dict[int, list[Outcome]]
    learn: dict[str, list[Outcome]]
    learners: dict[str, list[Outcome]]
    limits: dict[str, list[Bisection]]
    probes: list[Outcome]
    wall_s: float = 0.0
    where: str = ""

    @property
    def seeds(self) -> tuple[int, ...]:
        return self.plan.seeds

    def all_outcomes(self) -> list[Outcome]:
        """Every run, in a fixed order (part, terrain, seed, interval, label)."""
        out = [o for v in self.walks.values() for o in v] + self.correlation
        out += [o for w in sorted(self.sweep) if w != 500 for o in self.sweep[w]]
        out += [o for v in self.learn.values() for o in v]
        out += [o for k, v in self.learners.items() if k != LEARNER_VARIANTS[0][0] for o in v]
        out += self.probes
        return out


def _by_seed(outs: list[Outcome]) -> list[Outcome]:
    return sorted(outs, key=lambda o: o.task.seed)


def collect(plan: Plan, outcomes: list[Outcome], search: LimitSearch) -> Results:
    """Group the outcomes of :meth:`Plan.tasks` and the searches' probes."""
    def part(group: str, terrain: str | None = None) -> list[Outcome]:
        return _by_seed([o for o in outcomes if o.task.group == group
                         and (terrain is None or o.task.terrain == terrain)])

    walks_ = {t: part("terrain", t) for t in TERRAINS}
    sweep = {w: _by_seed([o for o in outcomes if o.task.group == "sweep"
                          and o.task.wci_ms == w]) for w in plan.sweep_ms if w != 500}
    if 500 in plan.sweep_ms:
        sweep[500] = walks_["flat"]
    learn = {t: part("learn", t) for t in TERRAINS}
    learners = {LEARNER_VARIANTS[0][0]: learn["flat"][: plan.learner_seeds]}
    for name, _ in LEARNER_VARIANTS[1:]:
        learners[name] = _by_seed([o for o in outcomes if o.task.group == "learner"
                                   and o.task.label == name])
    limits = {lim.name: sorted((b for b in search.state.values() if b.limit is lim),
                               key=lambda b: b.seed) for lim in LIMITS}
    probes = sorted((o for o in outcomes if o.task.group.startswith("limit:")),
                    key=lambda o: (o.task.group, o.task.seed, float(o.task.label)))
    return Results(plan, walks_, part("correlation"), dict(sorted(sweep.items())), learn,
                   learners, limits, probes)
