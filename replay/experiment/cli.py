"""``fourphase experiment thesis``: thesis chapter 6 over many seeds, beside the thesis.

``fourphase experiment thesis [--seeds N] [--out DIR] [--workers K | --dask ADDRESS]
[--seed-set verification|development] [--quick] [--fresh] [--no-progress]``

Runs :class:`~replay.experiment.plan.Plan` (``--quick``: the short version, in under a
minute, for CI) on a local process pool (``--workers``, default: every core) or on the
Dask scheduler at ``ADDRESS``, and writes ``DIR/report.md`` (figures in ``DIR/figures/``)
and the self-contained ``DIR/report.html`` (every run's figures and digest in
``DIR/results.json``).  Each run is kept in ``DIR/runs/`` the moment it
finishes (:mod:`replay.experiment.store`): after a stop, the same command goes on from
them.  Every bad option is reported in one line, without a traceback, with exit code 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import signal
import sys
import threading
import time
from pathlib import Path
from types import FrameType
from typing import Any

from gateway.paths import place_problem
from replay.exceptions import ExperimentError
from replay.experiment.plan import (
    DEVELOPMENT_SEEDS,
    VERIFICATION_SEEDS,
    LimitSearch,
    Plan,
    Results,
    collect,
)
from replay.experiment.report import Report, build, write
from replay.experiment.runner import Runner, make_runner, parse_dask_address
from replay.experiment.store import RunStore

__all__ = ["main", "register", "run_thesis"]


def _folder(text: str) -> Path:
    # an empty --out (an unset "$DIR") would be Path(""), i.e. the current folder
    if not text.strip():
        raise argparse.ArgumentTypeError("expected a folder, got an empty name")
    return Path(text)


def register(subparsers: Any) -> None:
    """Add the ``experiment`` sub-command to the ``fourphase`` parser."""
    p = subparsers.add_parser(
        "experiment", help="run the thesis's experiments in simulation, over many seeds",
        description="Run an experiment of the thesis in simulation and write its report.",
    )
    sub = p.add_subparsers(dest="experiment", metavar="EXPERIMENT")
    t = sub.add_parser(
        "thesis", help="chapter 6: terrains, learning, intervals, limits, beside the thesis",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    t.add_argument("--seeds", type=int, default=None, metavar="N",
                   help=f"verification seeds to run (1..{len(VERIFICATION_SEEDS)}; default "
                        "20, with --quick 2)")
    t.add_argument("--out", type=_folder, default=Path("experiment-thesis"), metavar="DIR",
                   help="folder for report.md, report.html and figures/ (default "
                        "./experiment-thesis)")
    where = t.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, default=None, metavar="K",
                       help="local worker processes (default: every core)")
    where.add_argument("--dask", default=None, metavar="ADDRESS",
                       help="run on the Dask scheduler at ADDRESS (tcp://host:port)")
    t.add_argument("--seed-set", choices=("verification", "development"),
                   default="verification",
                   help="verification seeds 101.. (default; no constant was tuned on them) or "
                        "the development seeds 1-10 the constants were tuned on")
    t.add_argument("--quick", action="store_true",
                   help="short runs and few seeds (under a minute; the CI's run)")
    t.add_argument("--fresh", action="store_true",
                   help="run everything again: discard the finished runs kept in DIR/runs")
    t.add_argument("--no-progress", action="store_true", help="no progress bar")
    t.set_defaults(func=main)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def run_thesis(plan: Plan, runner: Runner, *, progress: bool | None = None,
               store: RunStore | None = None) -> Results:
    """Every run of ``plan`` on ``runner``, grouped (the limit searches included); the runs
    ``store`` holds are not run again, and every run is kept in it as it finishes."""
    search = LimitSearch(plan)
    t0 = time.monotonic()
    outcomes = runner.run(plan.tasks(), search, progress=progress, desc="chapter 6",
                          store=store)
    results = collect(plan, outcomes, search)
    results.wall_s = time.monotonic() - t0
    results.where = runner.name
    return results


def _unwritable(path: Path, exc: OSError) -> ExperimentError:
    return ExperimentError(f"cannot write the report to --out {path}: {exc.strerror or exc}")


def _check_out(path: Path) -> None:
    """Refuse an ``--out`` that cannot hold the report, creating nothing (so that the
    scheduler can be reached first and a refusal leaves no folder behind)."""
    if path.exists() and not path.is_dir():
        raise ExperimentError(f"--out {path} is a file, not a folder: give a folder for the "
                              "report (it is made if missing)")
    problem = place_problem(path, folder=True)
    if problem is not None:
        raise ExperimentError(f"cannot write the report to --out {path}: {problem}")


def _out_folder(path: Path) -> Path:
    """Make ``--out`` and write in it (what :func:`_check_out` could not know for sure)."""
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / ".fourphase-write-test"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise _unwritable(path, exc) from None
    return path


def thesis(args: argparse.Namespace) -> Report:
    pool = DEVELOPMENT_SEEDS if args.seed_set == "development" else VERIFICATION_SEEDS
    n = args.seeds if args.seeds is not None else min(len(pool), 2 if args.quick else 20)
    if not 1 <= n <= len(pool):
        raise ExperimentError(f"--seeds must be within 1..{len(pool)} ({args.seed_set} seeds "
                              f"{pool[0]}-{pool[-1]}), got {n}")
    if args.workers is not None and args.workers < 1:
        raise ExperimentError(f"--workers must be at least 1, got {args.workers}")
    if args.dask is not None:
        parse_dask_address(args.dask)  # (a malformed address must not leave --out behind)
    try:  # early, as before the runs; but made only once the runner is there
        _check_out(args.out)
    except OSError as exc:  # (a folder on the way that may not be looked into)
        raise _unwritable(args.out, exc) from None
    plan = Plan.short(n) if args.quick else Plan.thesis(n)
    plan = dataclasses.replace(plan, seeds=pool[:n])
    out = args.out
    store: RunStore | None = None
    try:
        # the scheduler first: one that cannot be reached must not leave --out behind
        with make_runner(args.workers, args.dask) as runner:
            out = _out_folder(args.out)
            try:
                store = RunStore(out / "runs", fresh=args.fresh)
            except OSError as exc:
                raise _unwritable(out, exc) from None
            if store.stored:
                print(f"{store.stored} finished runs kept in {store.folder}: those of this "
                      "code are not run again (--fresh runs everything)", flush=True)
            results = run_thesis(plan, runner, progress=False if args.no_progress else None,
                                 store=store)
    except BaseException:
        if store is not None and (store.kept or store.reused):
            print(f"fourphase experiment thesis: {store.kept + store.reused} finished runs are "
                  f"kept in {store.folder}; the same command goes on from them",
                  file=sys.stderr)
        raise
    try:  # (the folder was writable at the start; the disk may have filled since)
        report = build(results, out)
        md, page = write(report, out)
    except OSError as exc:
        raise _unwritable(out, exc) from None
    words = [v.word for v in report.verdicts]
    reused = f", {store.reused} of them kept from before" if store.reused else ""
    print(f"chapter 6 on {len(plan.seeds)} seeds: {len(results.all_outcomes())} runs on "
          f"{results.where} in {results.wall_s:.1f} s{reused}")
    if store.unusable:
        print(f"({store.unusable} kept runs were of other code or unreadable: run again)")
    print(f"observations: {words.count('holds')} hold, {words.count('mixed')} mixed, "
          f"{words.count('differs')} differ (of {len(words)}); digest {report.digest[:16]}")
    print(f"report: {md} and {page}")
    return report


class _Stopped(BaseException):
    """SIGTERM or SIGHUP, raised where the main thread is, so that it unwinds as after
    Ctrl-C: the runner's ``with`` releases the workers (by default SIGTERM would end this
    process at once and leave its pool's processes behind, waiting for work for good)."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


def _stop(signum: int, _frame: FrameType | None) -> None:
    raise _Stopped(signum)


def main(args: argparse.Namespace) -> int:
    """Run ``fourphase experiment thesis``; the exit code (128 + N after signal N)."""
    sigs = (signal.SIGTERM, signal.SIGHUP)
    here = threading.current_thread() is threading.main_thread()
    old = {sig: signal.signal(sig, _stop) for sig in sigs} if here else {}
    try:
        thesis(args)
    except ExperimentError as exc:
        print(f"fourphase experiment thesis: {exc}", file=sys.stderr)
        return 2
    except _Stopped as stop:
        print(f"fourphase experiment thesis: stopped by {signal.Signals(stop.signum).name}",
              file=sys.stderr)
        return 128 + stop.signum
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
    return 0
