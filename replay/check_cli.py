"""``fourphase check SESSION.mcap…``: every property over perturbations of your own sessions.

For each session, each named invariant (``replay.properties``) is tried on the recorded
trace and on ``--examples`` perturbed traces derived from it (dropped, duplicated,
reordered and late STATEs, ``sample_seq`` jumps, pot noise, stuck and saturated A/D, tilt
switch chatter and stuck switches, a foot contact lost or stuck, the device reporting
LATE, STALE or SAFE, link-loss windows); a failing example is shrunk to a short trace and
written to ``--out`` as a session file that ``fourphase replay`` re-runs and re-checks.
The same ``--seed`` draws the same examples.

Exit codes: 0 every property holds on every session; 1 some property fails (the table and
the session files say which, where); 2 a session cannot be used or an option is wrong.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from replay.check import Verdict, check_trace, write_failure
from replay.divergence import EXIT_BAD_FILE
from replay.engine import REAL
from replay.exceptions import ReplayError
from replay.faults import system_named
from replay.properties import PROPERTIES, by_name
from replay.reader import load_session
from replay.trace import trace_from_session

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
    files = session_files(args.sessions)
    if not files:
        _err("no session files found in " + ", ".join(map(str, args.sessions)))
        return EXIT_BAD_FILE
    traces = []
    for f in files:
        try:
            trace, _ = trace_from_session(load_session(f))
        except ReplayError as exc:
            _err(str(exc))
            return EXIT_BAD_FILE
        if not trace.batches:
            _err(f"{f}: no STATE batch to perturb")
            return EXIT_BAD_FILE
        traces.append((f, trace))
    bar = None
    if not args.no_progress:
        from tqdm import tqdm

        bar = tqdm(total=len(traces) * len(props) * args.examples, unit="ex",
                   desc="check", file=sys.stderr, dynamic_ncols=True, leave=True)

    def progress(prop: str, phase: str) -> None:
        if bar is not None:
            if phase == "shrink" and bar.n >= bar.total:
                bar.total += 1
            bar.set_postfix_str(f"{prop} ({phase})", refresh=False)
            bar.update(1)

    verdicts: list[Verdict] = []
    try:
        for f, trace in traces:
            verdicts.extend(check_trace(trace, source=str(f), properties=props,
                                        examples=args.examples, seed=args.seed, system=system,
                                        max_ops=args.max_ops, progress=progress))
    except ReplayError as exc:
        _err(str(exc))
        return EXIT_BAD_FILE
    finally:
        if bar is not None:
            bar.close()
    return _table(verdicts, args)


def _table(verdicts: list[Verdict], args: argparse.Namespace) -> int:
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
        args.out.mkdir(parents=True, exist_ok=True)
        print(f"\n{len(failed)} failure(s), each shrunk and written as a session:")
        for v in failed:
            assert v.failure is not None
            name = f"{Path(v.source).stem}-{v.prop}-seed{args.seed}.mcap"
            path = write_failure(v.failure, args.out / name, source=v.source, seed=args.seed)
            print(f"  {v.prop}: {v.failure.message}")
            print(f"    example: {v.failure.example.describe()}")
            print(f"    session: {path}  (fourphase replay {path})")
        return 1
    print(f"\nevery property holds ({len(verdicts)} checks, seed {args.seed})")
    return 0
