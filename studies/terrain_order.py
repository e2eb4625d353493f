"""Can the model walk the incline better than uneven ground and keep the rest of chapter 6?

Thesis table 6.2 orders the walking quality flat 92 % > decline 83 % > incline 79 % >
uneven ground 71 %.  The model walks the incline worse than the uneven ground
(``docs/kinematic-model.md``, "What still does not hold").  This study asks whether that is
a matter of the constants: it draws configurations of the model's and the controller's
constants at random within ranges around their derivations, walks each configuration on
the four terrains (100 cycles, seeds 1-3, the scenario tests' runs), and checks

* the **target**: incline >= uneven ground on every seed (the strict xfail
  ``test_the_incline_is_walked_better_than_uneven_ground``), and
* the **other observations** of chapter 6 that ``tests/scenarios/test_walking_scenarios.py``
  asserts (flat speed 5.8-7.5 m/min, flat best, the decline faster and balancing more, the
  decline better than the incline, the incline much slower and standing more, the most
  LegDown on uneven ground, ...), each on every seed.

It prints one line per configuration as it completes, then a summary: how many
configurations keep every other observation, the best incline - uneven gap among them, and
which observations the configurations that reach the target break::

    .venv/bin/python studies/terrain_order.py --configs 200 --seed 1 --plot order.png
    .venv/bin/python studies/terrain_order.py --baseline     # the model as derived
    .venv/bin/python studies/terrain_order.py --floor --configs 100   # the uneven floor instead

``--floor`` keeps the model and controller as derived and varies the uneven floor's layout
(object heights, edge drape, density, lane width, sizes), which the thesis describes only
as "books and irregular articles ... under the carpet", at most 31 mm high.

A configuration is a task of the experiment's runner (``replay.experiment``) with its
constants: the worker sets the module constants for that one run and restores them
afterwards (the model reads them at run time), and the gait keys go through a modified
robot description.  Each configuration takes 12 runs (≈ 3-4 s on 2 cores).
"""

from __future__ import annotations

import argparse
import csv
import random
import sys
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

from replay.experiment.runner import make_runner
from replay.experiment.tasks import Outcome as ExperimentOutcome
from replay.experiment.tasks import Task, execute

TERRAINS = ("flat", "decline", "incline", "uneven")
SEEDS = (1, 2, 3)
CYCLES = 100

#: (where, name, low, high): a module of hil.model, or "gait" for a robot-description key.
PARAMETERS: tuple[tuple[str, str, float, float], ...] = (
    ("robot", "STANCE_FRICTION", 0.28, 0.40),
    ("robot", "SLOPE_LOAD", 4.5, 8.0),
    ("robot", "SLOPE_SHARING", 0.0, 1.0),
    ("robot", "LATERAL_FRICTION", 0.15, 0.45),
    ("robot", "WEIGHT_LOAD", 0.7, 1.0),
    ("cylinders", "CREEP_PER_LOAD", 0.03, 0.15),
    ("body", "BODY_TAU_S", 0.07, 0.15),
    ("body", "CONTACT_TOL_M", 0.006, 0.011),
    ("body", "SNAP_TAN", 0.01, 0.04),
    ("body", "SLIP_PER_SLOPE", 1.0, 2.5),
    ("sensors", "HYSTERESIS_DEG", 1.0, 2.0),
    ("sensors", "ACCEL_GAIN", 0.6, 1.4),
    ("sensors", "IMPACT_GAIN", 0.05, 0.15),
    ("sensors", "BEAD_TAU_S", 0.10, 0.25),
    ("gait", "push_rate", 0.64, 0.80),
    ("gait", "stall_move", 0.03, 0.10),
)

#: The uneven floor's layout (``--floor``): the thesis gives only "books and irregular
#: articles under the carpet", at most 31 mm high.  Integer bounds draw integers.
FLOOR_PARAMETERS: tuple[tuple[str, str, float, float], ...] = (
    ("terrain", "_HEIGHT_MIN_FRACTION", 0.3, 1.0),
    ("terrain", "_EDGE_M", 0.005, 0.04),
    ("terrain", "_UNEVEN_MIN_PER_CELL", 2, 8),
    ("terrain", "_UNEVEN_EXTRA_PER_CELL", 0, 4),
    ("terrain", "_UNEVEN_STRIP_M", 0.3, 0.6),
    ("terrain", "_SIDE_MIN_M", 0.05, 0.20),
    ("terrain", "_SIDE_SPAN_M", 0.02, 0.20),
)

Config = dict[str, float]  #: "where.name" -> value


@dataclass(frozen=True)
class Outcome:
    """One run's figures: quality and speed, and behaviour shares of all leg-ticks (0..1)."""

    quality: float
    speed: float
    stand: float
    balance: float
    legdown: float
    falls: int


def _task(config: Config, terrain: str, seed: int, index: int = 0) -> Task:
    return Task("terrain-order", terrain, seed, CYCLES, label=str(index),
                constants=tuple(config.items()))


def _outcome(o: ExperimentOutcome) -> Outcome:
    return Outcome(o.quality_tick, o.speed_m_min, o.share(5), o.share(6), o.share(7), o.falls)


def walk(config: Config, terrain: str, seed: int) -> Outcome:
    """Run one terrain and seed under ``config``, leaving every constant as it was."""
    return _outcome(execute(_task(config, terrain, seed)))


Runs = dict[tuple[str, int], Outcome]

#: The other observations, as the scenario tests assert them, per seed.
OBSERVATIONS: dict[str, Callable[[Runs, int], bool]] = {
    "flat speed 5.8-7.5 m/min, no fall": lambda r, s: (
        5.8 <= r["flat", s].speed <= 7.5 and r["flat", s].falls == 0
    ),
    "flat walked best": lambda r, s: all(
        r[t, s].quality < r["flat", s].quality for t in ("decline", "incline", "uneven")
    ),
    "decline faster than flat": lambda r, s: r["decline", s].speed > 1.05 * r["flat", s].speed,
    "decline balances more": lambda r, s: r["decline", s].balance > 5 * r["flat", s].balance,
    "decline better than incline": lambda r, s: r["decline", s].quality > r["incline", s].quality,
    "incline much slower": lambda r, s: r["incline", s].speed < 0.6 * r["flat", s].speed,
    "incline stands more": lambda r, s: r["incline", s].stand > 1.15 * r["flat", s].stand,
    "uneven most LegDown": lambda r, s: all(
        r["uneven", s].legdown > r[t, s].legdown for t in ("flat", "decline", "incline")
    ),
    "uneven worse and slower": lambda r, s: (
        r["uneven", s].quality < r["flat", s].quality and r["uneven", s].speed < r["flat", s].speed
    ),
    "assists on decline and uneven": lambda r, s: all(
        r[t, s].balance + r[t, s].legdown > 2 * (r["flat", s].balance + r["flat", s].legdown)
        for t in ("decline", "uneven")
    ),
}


@dataclass(frozen=True)
class Verdict:
    """A configuration's incline - uneven gaps (points, per seed) and its broken observations."""

    gaps: tuple[float, ...]
    broken: tuple[str, ...]
    #: incline speed / flat speed, mean over the seeds (thesis ≈ 3 / 6.5)
    incline_speed_ratio: float

    @property
    def reaches_target(self) -> bool:
        return min(self.gaps) >= 0.0


def judge(runs: Runs) -> Verdict:
    gaps = tuple(100 * (runs["incline", s].quality - runs["uneven", s].quality) for s in SEEDS)
    broken = tuple(name for name, ok in OBSERVATIONS.items() if not all(ok(runs, s) for s in SEEDS))
    ratio = sum(runs["incline", s].speed / runs["flat", s].speed for s in SEEDS) / len(SEEDS)
    return Verdict(gaps, broken, ratio)


#: the observations an incline walked too well breaks (they are drawn apart in the plot)
INCLINE_OBSERVATIONS = ("incline much slower", "incline stands more")


def plot(verdicts: list[Verdict], path: Path, n_parameters: int = len(PARAMETERS)) -> None:
    """Scatter the configurations: incline - uneven gap against the incline's speed ratio.

    The thesis's robot sits at +8 points and ≈ 0.46; the target is the right of the
    vertical line, the scenario tests' incline speed bound is the horizontal one.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 5.5))
    groups: tuple[tuple[str, str, str, Callable[[Verdict], bool]], ...] = (
        ("every other observation holds", "tab:green", "o",
         lambda v: not v.broken),
        ("only the incline's slowness / Stand broken", "tab:orange", "s",
         lambda v: bool(v.broken) and set(v.broken) <= set(INCLINE_OBSERVATIONS)),
        ("other observations broken", "tab:gray", "x",
         lambda v: bool(set(v.broken) - set(INCLINE_OBSERVATIONS))),
    )
    for label, colour, marker, keep in groups:
        pts = [v for v in verdicts if keep(v)]
        ax.scatter([min(v.gaps) for v in pts], [v.incline_speed_ratio for v in pts],
                   c=colour, marker=marker, s=28, label=f"{label} ({len(pts)})")
    ax.axvline(0.0, color="k", lw=0.8)
    ax.axhline(0.6, color="k", lw=0.8, ls="--")
    ax.scatter([8.0], [3.0 / 6.5], marker="*", s=220, c="tab:red", label="thesis (6.2.2)")
    ax.set_xlabel("incline − uneven walking quality, worst of seeds 1–3 (points)")
    ax.set_ylabel("incline speed / flat speed (mean of seeds)")
    ax.set_title(f"{len(verdicts)} configurations of {n_parameters} constants")
    ax.legend(loc="upper left", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def draw(
    rng: random.Random, parameters: tuple[tuple[str, str, float, float], ...] = PARAMETERS
) -> Config:
    """One configuration: each parameter uniform within its range (integers for int bounds)."""
    out: Config = {}
    for w, n, lo, hi in parameters:
        if isinstance(lo, int) and isinstance(hi, int):
            out[f"{w}.{n}"] = rng.randint(lo, hi)
        else:
            out[f"{w}.{n}"] = round(rng.uniform(lo, hi), 4)
    return out


def study(configs: list[Config], workers: int, out: TextIO = sys.stdout) -> list[Verdict]:
    """Walk every configuration on the four terrains and seeds; print progress and verdicts.

    The runs go through the experiment's runner (``replay.experiment.runner``, a local pool
    of ``workers`` processes), each a task with its constants; the verdicts are printed in
    the order of the configurations once all their runs are in.
    """
    tasks = [_task(c, t, s, i) for i, c in enumerate(configs) for t in TERRAINS for s in SEEDS]
    per = len(TERRAINS) * len(SEEDS)
    got: dict[int, dict[tuple[str, int], Outcome]] = {}
    verdicts: dict[int, Verdict] = {}
    t0 = time.monotonic()
    done = 0

    def follow(o: ExperimentOutcome) -> tuple[Task, ...]:
        nonlocal done
        i = int(o.task.label)
        runs = got.setdefault(i, {})
        runs[o.task.terrain, o.task.seed] = _outcome(o)
        if len(runs) == per:
            v = verdicts[i] = judge(runs)
            done += 1
            gaps = " ".join(f"{g:+5.1f}" for g in v.gaps)
            print(f"[{done}/{len(configs)} {time.monotonic() - t0:5.0f} s] config {i + 1}: "
                  f"incline - uneven {gaps} | broken: {', '.join(v.broken) or 'none'}",
                  file=out, flush=True)
        return ()

    with make_runner(workers) as runner:
        runner.run(tasks, follow, progress=False)
    assert len(verdicts) == len(configs)
    return [verdicts[i] for i in range(len(configs))]


def summarise(verdicts: list[Verdict], out: TextIO = sys.stdout) -> None:
    keep = [v for v in verdicts if not v.broken]
    reach = [v for v in verdicts if v.reaches_target]
    print(f"\n{len(verdicts)} configurations", file=out)
    print(f"  keep every other observation: {len(keep)}", file=out)
    if keep:
        best = max(keep, key=lambda v: min(v.gaps))
        print(f"    best incline - uneven among them: {min(best.gaps):+.1f} points "
              f"(seeds {' '.join(f'{g:+.1f}' for g in best.gaps)})", file=out)
    print(f"  reach incline >= uneven on every seed: {len(reach)}", file=out)
    print(f"    of which keep every other observation: {sum(not v.broken for v in reach)}",
          file=out)
    tally = Counter(name for v in reach for name in v.broken)
    for name, n in tally.most_common():
        print(f"    break '{name}': {n}", file=out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--configs", type=int, default=200, help="configurations to draw")
    ap.add_argument("--seed", type=int, default=1, help="seed of the draw")
    ap.add_argument("--workers", type=int, default=2, help="worker processes")
    ap.add_argument("--baseline", action="store_true", help="only the model as derived")
    ap.add_argument(
        "--floor", action="store_true",
        help="vary the uneven floor's layout instead of the model's and controller's constants",
    )
    ap.add_argument("--csv", type=Path, help="write each configuration and its verdict here")
    ap.add_argument("--plot", type=Path, help="write the scatter of the verdicts (PNG/SVG/PDF)")
    args = ap.parse_args(argv)
    if args.configs < 1 or args.workers < 1:
        ap.error("--configs and --workers must be at least 1")
    rng = random.Random(args.seed)
    parameters = FLOOR_PARAMETERS if args.floor else PARAMETERS
    configs = [{}] if args.baseline else [draw(rng, parameters) for _ in range(args.configs)]
    verdicts = study(configs, args.workers)
    summarise(verdicts)
    if args.plot:
        plot(verdicts, args.plot, len(parameters))
        print(f"wrote {args.plot}")
    if args.csv:
        keys = [f"{w}.{n}" for w, n, _, _ in parameters]
        with args.csv.open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow([*keys, *(f"gap_seed{s}" for s in SEEDS), "incline_speed_ratio",
                        "broken"])
            for c, v in zip(configs, verdicts, strict=True):
                w.writerow([*(c.get(k, "") for k in keys), *(f"{g:.2f}" for g in v.gaps),
                            f"{v.incline_speed_ratio:.3f}", "; ".join(v.broken)])
        print(f"wrote {args.csv}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
