"""``fourphase replay FILE``: read a session back, re-run it bit-exactly, plot it."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

from replay.exceptions import ReplayError
from replay.plots import behaviour_plot
from replay.reader import load_session
from replay.rerun import rerun


def register(sub: Any) -> None:
    p = sub.add_parser("replay", help="read an MCAP session back, re-run and verify it, plot it",
                       description=__doc__)
    p.add_argument("file", type=Path, help="session .mcap file")
    p.add_argument("--plot", type=Path, default=None, help="write the behaviour plot here (.png)")
    p.add_argument("--no-rerun", action="store_true", help="only read and summarise")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    try:
        session = load_session(args.file)
    except ReplayError as exc:
        print(f"fourphase replay: {exc}", file=sys.stderr)
        return 2
    states, cmds = session.states, session.cmds
    answered = session.answered_states
    print(f"{session.path}: {len(states)} STATE ({len(answered)} answered), {len(cmds)} CMD, "
          f"{len(session.observations)} observations, metadata {sorted(session.metadata)}")
    if session.truncated:
        print(f"  warning: truncated session: {session.problem}")
    events = session.topic("/events")
    for _, e in events[:10]:
        print(f"  event [{e['level']}] {e['text'][:100]}")
    code = 0
    if not args.no_rerun:
        try:
            report = rerun(session)
        except ReplayError as exc:
            print(f"fourphase replay: {exc}", file=sys.stderr)
            return 2
        verdict = "bit-exact" if report.exact else f"MISMATCH at step {report.first_mismatch}"
        print(f"  re-run: {report.steps} steps, commands equal {report.commands_equal}, "
              f"observations equal {report.observations_equal}: {verdict}")
        code = 0 if report.exact else 1
    if args.plot is not None:
        obs = session.observations
        if not obs:
            print("fourphase replay: no observations to plot", file=sys.stderr)
            return 2
        t0 = answered[0]["t_us"]
        t = np.array([s["t_us"] - t0 for s in answered[: len(obs)]]) / 1e6
        codes = np.array([[leg["code"] for leg in o["legs"]] for o in obs[: len(t)]])
        path = behaviour_plot(t, codes, args.plot, title=str(session.path.name))
        print(f"  behaviour plot: {path}")
    return code
