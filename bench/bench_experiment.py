"""Benchmark: ``fourphase experiment thesis`` wall time, and its speed-up on Dask workers.

Run::

    .venv/bin/python bench/bench_experiment.py --seeds 20            # the 20-seed run
    .venv/bin/python bench/bench_experiment.py --quick --rounds 3    # the CI's quick run
    .venv/bin/python bench/bench_experiment.py --dask-scaling        # 1, 2, 4 Dask workers

The first runs the whole chapter-6 plan on the default local pool (every core) and prints
its wall time (target: <= 10 min for 20 seeds on the 2-core machine) and where the report
went.  The second starts a ``distributed.LocalCluster`` on loopback with 1, 2 and 4 worker
processes (one thread each), runs the same plan (``--scaling-seeds``, default 2 seeds) on
each, alternating the order over ``--rounds`` rounds, and prints every wall time, the median
per worker count and the speed-up against one worker.  It checks that every cluster gave
the same digest of all runs: the figures do not depend on where a run ran.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from replay.experiment.cli import run_thesis
from replay.experiment.plan import Plan
from replay.experiment.report import build, write
from replay.experiment.runner import DaskRunner, make_runner


def quick(rounds: int) -> None:
    """The quick run (target: under a minute), ``rounds`` times: every wall time, the median."""
    walls = []
    for i in range(rounds):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.monotonic()
            with make_runner() as runner:
                results = run_thesis(Plan.short(), runner, progress=False)
            write(build(results, Path(tmp)), Path(tmp))
            walls.append(time.monotonic() - t0)
        print(f"round {i + 1}/{rounds}: experiment thesis --quick {walls[-1]:.1f} s", flush=True)
    print(f"--quick: median {statistics.median(walls):.1f} s (min {min(walls):.1f}, max "
          f"{max(walls):.1f}) over {rounds} rounds, report included")


def full(seeds: int, out: Path | None) -> None:
    plan = Plan.thesis(seeds)
    folder = out or Path(tempfile.mkdtemp(prefix="fourphase-thesis-"))
    t0 = time.monotonic()
    with make_runner() as runner:
        results = run_thesis(plan, runner)
    report = build(results, folder)
    write(report, folder)
    wall = time.monotonic() - t0
    words = [v.word for v in report.verdicts]
    print(f"experiment thesis --seeds {seeds}: {wall:.0f} s wall ({wall / 60:.1f} min) on "
          f"{results.where}, {len(results.all_outcomes())} runs (runs {results.wall_s:.0f} s, "
          f"report {wall - results.wall_s:.0f} s); {words.count('holds')} hold, "
          f"{words.count('mixed')} mixed, {words.count('differs')} differ; digest "
          f"{report.digest[:16]}; report in {folder}")


def scaling(seeds: int, rounds: int, counts: tuple[int, ...]) -> None:
    from distributed import LocalCluster

    plan = Plan.thesis(seeds)
    walls: dict[int, list[float]] = {n: [] for n in counts}
    digests: set[str] = set()
    for r in range(rounds):
        order = counts if r % 2 == 0 else tuple(reversed(counts))
        for n in order:
            with LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                              host="127.0.0.1", dashboard_address=None) as cluster:  # type: ignore[no-untyped-call]
                with DaskRunner(cluster.scheduler_address) as runner:
                    t0 = time.monotonic()
                    results = run_thesis(plan, runner, progress=False)
                    wall = time.monotonic() - t0
                with tempfile.TemporaryDirectory() as tmp:
                    digests.add(build(results, Path(tmp)).digest)
            walls[n].append(wall)
            print(f"round {r + 1}/{rounds}: {n} Dask worker(s): {wall:.1f} s "
                  f"({len(results.all_outcomes())} runs)", flush=True)
    base = statistics.median(walls[counts[0]])
    for n in counts:
        med = statistics.median(walls[n])
        print(f"{n} worker(s): median {med:.1f} s (min {min(walls[n]):.1f}, max "
              f"{max(walls[n]):.1f}), speed-up {base / med:.2f}x against {counts[0]}")
    print("digest of all runs: " + ("the same on every cluster" if len(digests) == 1
                                    else f"DIFFERENT: {sorted(digests)}"))
    if len(digests) != 1:
        raise SystemExit("the figures depend on where the runs ran")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=20, help="seeds of the full run")
    ap.add_argument("--out", type=Path, help="write the full run's report here")
    ap.add_argument("--dask-scaling", action="store_true", help="the 1 / 2 / 4 worker speed-up")
    ap.add_argument("--quick", action="store_true", help="time the quick run")
    ap.add_argument("--scaling-seeds", type=int, default=2, help="seeds of each scaling run")
    ap.add_argument("--rounds", type=int, default=1, help="scaling rounds (order alternates)")
    args = ap.parse_args()
    if args.seeds < 1 or args.scaling_seeds < 1 or args.rounds < 1:
        ap.error("--seeds, --scaling-seeds and --rounds must be at least 1")
    if args.dask_scaling:
        scaling(args.scaling_seeds, args.rounds, (1, 2, 4))
    elif args.quick:
        quick(args.rounds)
    else:
        full(args.seeds, args.out)


if __name__ == "__main__":
    main()
