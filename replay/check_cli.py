"""``fourphase check SESSION.mcap…``: every property over perturbations of your own sessions.

For each session, each named invariant (``replay.properties``) is tried on the recorded
trace and on ``--examples`` perturbed traces derived from it (dropped, duplicated,
reordered and late STATEs, ``sample_seq`` jumps, pot noise, stuck and saturated A/D, tilt
switch chatter and stuck switches, a foot contact lost or stuck, the device reporting
LATE, STALE or SAFE, link-loss windows); a failing example is shrunk to a short trace and
written to ``--out`` as a session file that ``fourphase replay`` re-runs and re-checks.
The same ``--seed`` draws the same examples.

Exit codes: 0 every property holds on every session; 1 some property fails (the table and
the session files say which, where); 2 a session cannot be used (the others are still
checked, and a failing property's 1 comes first) or an option is wrong; 128 + N after signal N
(130 for Ctrl-C): the checks finished so far are listed and their failures written.
"""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path
from typing import Any

from gateway.paths import place_problem
from gateway.signals import StopSignals
from replay.check import Verdict, iter_check, session_trace, write_failure
from replay.divergence import EXIT_BAD_FILE
from replay.engine import REAL
from replay.exceptions import ReplayError
from replay.faults import system_named
from replay.properties import PROPERTIES, by_name

__all__ = ["main", "register", "session_files"]


def register(sub: Any) -> None:
    p = sub.add_parser("check", help="check every property on perturbations of recorded sessions",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("sessions", nargs="+", type=Path, metavar="SESSION.mcap",
                   help="session files (or folders of them)")
    p.add_argument("--examples", type=int, default=100, metavar="N",
                   help="perturbed examples per property and session (default 100)")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="seed of the examples")
    p.add_argument("--out", type=Path, default=Path("check-failures"), metavar="DIR",
                   help="where shrunk failures are written (default check-failures/)")
    p.add_argument("--property", action="append", default=None, metavar="NAME",
                   choices=[q.name for q in PROPERTIES],
                   help="check only this property (repeatable; default all)")
    p.add_argument("--max-ops", type=int, default=4, metavar="K",
                   help="at most K perturbations composed per example (default 4)")
    p.add_argument("--system", default=REAL.name, help=argparse.SUPPRESS)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=main)


def session_files(paths: list[Path]) -> list[Path]:
    """The files named, folders expanded to the ``*.mcap`` files in them (sorted)."""
    out: list[Path] = []
    for p in paths:
        out.extend(sorted(p.rglob("*.mcap")) if p.is_dir() else [p])
    return out


def out_problem(out: Path) -> str | None:
    """Why shrunk failures could not be written under ``out`` (None if they can): said
    before the search, not after it."""
    problem = place_problem(out, folder=True)
    if problem is None:
        return None
    return f"--out {problem}" if problem.startswith(f"{out} ") else f"--out {out}: {problem}"


def _err(text: str) -> None:
    print(f"fourphase check: {text}", file=sys.stderr)


def main(args: argparse.Namespace) -> int:
    if args.examples < 1 or args.max_ops < 0:
        _err("--examples must be at least 1 and --max-ops at least 0")
        return EXIT_BAD_FILE
    try:
        system = system_named(args.system)
        props = by_name(args.property)
    except KeyError as exc:
        _err(str(exc.args[0]))
        return EXIT_BAD_FILE
    problem = out_problem(args.out)
    if problem is not None:
        _err(problem)
        return EXIT_BAD_FILE
    files = session_files(args.sessions)
    if not files:
        _err("no session files found in " + ", ".join(map(str, args.sessions)))
        return EXIT_BAD_FILE
    traces = []
    unusable: list[str] = []
    for f in files:
        try:
            trace, note = session_trace(f)
        except ReplayError as exc:
            _err(str(exc))
            unusable.append(str(f))
            continue
        if note is not None:
            print(f"note: {note}", file=sys.stderr)
        if not trace.batches:
            _err(f"{f}: no STATE batch to perturb")
            unusable.append(str(f))
            continue
        traces.append((f, trace))
    bar = None
    if not args.no_progress and traces:
        from tqdm import tqdm

        # not a terminal (a CI log): a line every 30 s, not ten a second
        bar = tqdm(total=len(traces) * len(props) * args.examples, unit="ex",
                   desc="check", file=sys.stderr, dynamic_ncols=True, leave=True,
                   mininterval=0.1 if sys.stderr.isatty() else 30.0)
    # A stop signal is a request the search acts on at its next example: the default
    # KeyboardInterrupt is raised wherever Python happens to be, and inside a garbage
    # collector callback (Hypothesis keeps one) it is printed as "Exception ignored" and
    # lost (the check ran on to the end and exited 0).  A second signal interrupts at once.
    stops = StopSignals()
    running = [""]

    def progress(prop: str, phase: str) -> None:
        if stops.signal is not None:
            raise KeyboardInterrupt
        running[0] = prop
        if bar is not None:
            if phase == "shrink" and bar.n >= bar.total:
                bar.total += 1
            bar.set_postfix_str(f"{prop} ({phase})", refresh=False)
            bar.update(1)

    verdicts: list[Verdict] = []
    interrupted = None
    with stops:
        try:
            for f, trace in traces:
                try:
                    for v in iter_check(trace, source=str(f), properties=props,
                                        examples=args.examples, seed=args.seed, system=system,
                                        max_ops=args.max_ops, progress=progress):
                        verdicts.append(v)
                except ReplayError as exc:
                    _err(str(exc))
                    unusable.append(str(f))
        except KeyboardInterrupt:
            interrupted = f"{running[0]} on {f}"
        finally:
            if bar is not None:
                bar.close()
    code = _table(verdicts, args, complete=not unusable and interrupted is None)
    if interrupted is not None:
        sig = stops.signal or signal.SIGINT
        how = "interrupted (Ctrl-C)" if sig == signal.SIGINT else stops.text()
        _err(f"{how} during {interrupted}: {len(verdicts)} of "
             f"{len(traces) * len(props)} checks done (listed above), the rest not run")
        return 128 + sig
    if unusable:
        _err(f"{len(unusable)} of {len(files)} session files could not be used (not checked): "
             + ", ".join(unusable))
        return code or EXIT_BAD_FILE
    return code


def _table(verdicts: list[Verdict], args: argparse.Namespace, complete: bool = True) -> int:
    if not verdicts:
        return 0
    width = max(len(v.prop) for v in verdicts)
    failed = [v for v in verdicts if v.failure is not None]
    by_source: dict[str, list[Verdict]] = {}
    for v in verdicts:
        by_source.setdefault(v.source, []).append(v)
    for source, vs in by_source.items():
        print(f"\n{source}")
        print(f"  {'property':<{width}}  {'examples':>8}  verdict")
        for v in vs:
            print(f"  {v.prop:<{width}}  {v.examples:>8}  {v.word}")
    if failed:
        print(f"\n{len(failed)} failure(s), each shrunk and written as a session:")
        unwritten = None
        for v in failed:
            assert v.failure is not None
            print(f"  {v.prop}: {v.failure.message}")
            print(f"    example: {v.failure.example.describe()}")
            name = f"{Path(v.source).stem}-{v.prop}-seed{args.seed}.mcap"
            try:
                args.out.mkdir(parents=True, exist_ok=True)
                path = write_failure(v.failure, args.out / name, source=v.source,
                                     seed=args.seed)
            except OSError as exc:
                unwritten = exc.strerror or str(exc)
                print(f"    session: NOT WRITTEN ({unwritten}): {args.out / name}")
                continue
            print(f"    session: {path}  (fourphase replay {path})")
        if unwritten is not None:
            _err(f"cannot write the shrunk failures in {args.out} ({unwritten}); the same "
                 f"--seed {args.seed} finds them again")
        return 1
    print(f"\nevery property holds ({len(verdicts)} checks, seed {args.seed})"
          if complete else f"\nevery property checked holds ({len(verdicts)} checks, seed "
          f"{args.seed})")
    return 0
