"""``fourphase replay FILE``: check a session's inputs against the wire, re-run it, compare, plot.

Exit codes: 0 a faithful replay (every input equal to the wire's bytes, every decision,
command and observation reproduced bit for bit; of a truncated or damaged session, as far
as it was re-run: up to the cut or the first gap, which the verdict names); 2 the file
cannot be used (or a message stops the replay part way: it says what is wrong and how
much was usable); 3 an input differs from
the wire; 4 a decision of the runner differs; 5 a command; 6 an observation (the earliest
divergence decides); 7 ``--strict`` and the session was recorded by another code version
or robot description; 8 a session written by ``fourphase check`` whose property still fails.

``--plot`` does not change the replay's verdict or exit code: a plot that cannot be drawn
(a session without ``/observation``, records that lack what it needs, a write that fails)
is said on stderr and no plot is written; with ``--no-rerun`` the plot is all that is
asked, and such a failure exits 2.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

from replay.divergence import EXIT_BAD_FILE, EXIT_OK, EXIT_PROPERTY, EXIT_VERSION, KINDS
from replay.engine import REAL
from replay.exceptions import ReplayError
from replay.faults import system_named
from replay.plots import behaviour_plot, plot_path
from replay.reader import Session, load_session
from replay.rerun import ReplayReport, replay_file
from replay.trace import config_from_session
from replay.versions import provenance


def register(sub: Any) -> None:
    p = sub.add_parser("replay", help="check a session against the wire, re-run it, compare, plot",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("file", type=Path, help="session .mcap file")
    p.add_argument("--plot", type=Path, default=None,
                   help="write the behaviour plot to this file (.png, .svg, .pdf, ...; no "
                        "suffix: .png); a plot that cannot be drawn (e.g. no /observation) "
                        "is said on stderr and leaves the replay's exit code as it is "
                        "(with --no-rerun, where the plot is all that is asked: 2)")
    p.add_argument("--no-rerun", action="store_true", help="only read and summarise")
    p.add_argument("--strict", action="store_true",
                   help="refuse a session recorded by another code version or robot description")
    p.add_argument("--jobs", type=int, choices=(0, 1, 2), default=0,
                   help="2: check the inputs against the wire in a second process while this "
                        "one re-runs; 1: one process; 0 (default): 2 if a core is free")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress bar (it shows on a terminal for sessions of more than "
                        f"{PROGRESS_FROM} batches)")
    p.set_defaults(func=main)


#: batches from which a re-run shows its progress on a terminal (100 s at 200 Hz)
PROGRESS_FROM = 20_000


class _Progress:
    """A tqdm bar for the re-run, made at its first call (on a terminal only)."""

    def __init__(self) -> None:
        self.bar: Any = None

    def __call__(self, done: int, total: int) -> None:
        if self.bar is None:
            from tqdm import tqdm

            self.bar = tqdm(total=total, unit="batch", desc="re-run", file=sys.stderr,
                            dynamic_ncols=True, leave=False, disable=None)
        self.bar.update(done - self.bar.n)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _err(text: str) -> None:
    print(f"fourphase replay: {text}", file=sys.stderr)


def main(args: argparse.Namespace) -> int:
    if args.plot is not None:
        try:
            args.plot = plot_path(args.plot)
        except ValueError as exc:
            _err(f"--plot {exc}")
            return EXIT_BAD_FILE
    try:
        session = load_session(args.file)
    except ReplayError as exc:
        _err(str(exc))
        return EXIT_BAD_FILE
    try:
        return _main(args, session)
    except ReplayError as exc:
        _err(str(exc))
        return EXIT_BAD_FILE


def _main(args: argparse.Namespace, session: Session) -> int:
    n_state, n_cmd = session.count("/state"), session.count("/cmd")
    print(f"{session.path}: {session.describe()}")
    if session.truncated:
        print(f"  warning: truncated session: {session.problem}")
    elif session.damaged:
        print(f"  warning: damaged session: {session.problem}")
    config = config_from_session(session)
    prov = provenance(session, config)
    for line in prov:
        print(f"  {'error' if args.strict else 'note'}: {line}")
    if prov and args.strict:
        _err("--strict: not replaying a session recorded by other code or another robot")
        return EXIT_VERSION
    code = EXIT_OK
    if not args.no_rerun:
        system = REAL
        if _is_check_session(session):
            try:
                system = system_named(str(session.metadata["check"].get("system", REAL.name)))
            except KeyError as exc:
                _err(str(exc.args[0]))
                return EXIT_BAD_FILE
            print(f"  written by fourphase check: property "
                  f"{session.metadata['check'].get('property')} failed for system {system.name}"
                  f" ({system.description}); re-run with that system")
        show = (not args.no_progress and sys.stderr.isatty()
                and session.count("/state") > PROGRESS_FROM)
        bar = _Progress() if show else None
        try:
            _, rep = replay_file(args.file, jobs=args.jobs or auto_jobs(), session=session,
                                 system=system, progress=bar)
        finally:
            if bar is not None:
                bar.close()
        code = _report(rep, n_state, n_cmd)
        if code == EXIT_OK and _is_check_session(session):
            code = _recheck(session, rep)
    if args.plot is not None:
        why = _plot(session, args.plot)
        if why is not None:
            _err(f"no plot written: {why}" + (
                "" if args.no_rerun else f" (the exit code is the replay's: {code})"))
            if args.no_rerun:  # the plot was all that was asked for
                return EXIT_BAD_FILE
    return code


def _plot(session: Session, out: Path) -> str | None:
    """Draw the behaviour plot to ``out``; why it could not be drawn, or ``None``."""
    try:
        obs = session.observations
        if not obs:
            return (f"{session.path} has no /observation records, which hold the legs' "
                    "behaviours the plot shows")
        answered = session.answered_states
        t0 = answered[0]["t_us"]
        t = np.array([s["t_us"] - t0 for s in answered[: len(obs)]]) / 1e6
        codes = np.array([[leg["code"] for leg in o["legs"]] for o in obs[: len(t)]])
        path = behaviour_plot(t, codes, out, title=str(session.path.name))
    except ReplayError as exc:
        return str(exc)
    except (KeyError, IndexError, TypeError, ValueError) as exc:
        return (f"the /state or /observation records of {session.path} lack what the plot "
                f"needs ({type(exc).__name__}: {exc})")
    except OSError as exc:
        return f"cannot write {out}: {exc}"
    print(f"  behaviour plot: {path}")
    return None


#: what each compared channel holds, as the verdict names it
_OUTPUT_NAMES = (("/timing", "decisions"), ("/cmd", "commands"),
                 ("/observation", "observations"))


def _and(words: list[str]) -> str:
    return words[0] if len(words) == 1 else ", ".join(words[:-1]) + " and " + words[-1]


def _report(rep: ReplayReport, n_state: int, n_cmd: int) -> int:
    for note in rep.notes:
        print(f"  note: {note}")
    wire = rep.wire
    if wire is not None:
        for note in wire.notes:
            print(f"  note: {note}")
        if wire.states_checked or wire.cmds_checked:
            print(f"  inputs: {wire.states_checked} of {n_state} /state checked against "
                  f"/link/rx, {wire.cmds_checked} of {n_cmd} /cmd against /link/tx")
    if rep.unusable is not None:
        first = rep.first
        if first is not None:
            print(f"  FIRST DIVERGENCE (before that): {first.line()}")
        _err(f"{rep.unusable} (replay stopped there)")
        return EXIT_BAD_FILE
    compared = [c for c, on in rep.compared.items() if on]
    missing = [c for c, on in rep.compared.items() if not on]
    print(f"  re-run: {rep.steps} steps over {rep.batches} batches; compared "
          f"{', '.join(compared) or 'nothing'}" + (f" (not recorded: {', '.join(missing)})"
                                                   if missing else ""))
    first = rep.first
    if first is None:
        if rep.steps == 0:
            _err("nothing to re-run: no answered sample in the session")
            return EXIT_BAD_FILE
        checked = wire is not None and wire.states_checked > 0
        inputs = "inputs as on the wire" if checked else "inputs not checked against the wire"
        what = [name for channel, name in _OUTPUT_NAMES if rep.compared.get(channel)]
        if not what:
            print(f"  verdict: re-ran, nothing to compare ({inputs}; no /cmd, /observation "
                  "or /timing recorded)")
            return EXIT_OK
        upto = f" {rep.partial}" if rep.partial else ""
        print(f"  verdict: bit-exact{upto} ({inputs}; {_and(what)} reproduced)")
        return EXIT_OK
    print(f"  FIRST DIVERGENCE: {first.line()}")
    for kind in KINDS:
        d = rep.divergences.get(kind)
        if d is not None and d is not first:
            print(f"  also: {d.line()}")
    print(f"  verdict: {first.kind} divergence (exit code {first.exit_code})")
    return first.exit_code


def auto_jobs() -> int:
    """2 when a second core is idle enough to check the wire while this one re-runs."""
    import os

    cores = os.cpu_count() or 1
    try:
        load = os.getloadavg()[0]
    except OSError:
        load = 0.0
    return 2 if cores >= 2 and load < cores - 0.5 else 1


def _is_check_session(session: Session) -> bool:
    return "check" in session.metadata


def _recheck(session: Session, rep: ReplayReport) -> int:
    """A session written by ``fourphase check``: does its property still fail?"""
    from replay.check import recheck_session

    verdict = recheck_session(session)
    print(f"  {verdict.line()}")
    return EXIT_PROPERTY if verdict.fails else EXIT_OK
