"""Regenerate the session corpus in ``tests/data/`` (one command, a few MB).

    .venv/bin/python -m replay.corpus [--out tests/data] [--seconds 5]

Every session is recorded by the real programs, as a user would:

- ``sim-<terrain>.mcap``: ``fourphase sim --terrain T`` on flat, incline, decline and
  uneven ground (the in-process closed loop; no raw link bytes);
- ``sim-learn.mcap``: ``fourphase sim --learn`` (the Sarsa learner picks the WCI);
- ``run-hilsim.mcap``: ``fourphase run`` against the built-in simulated robot over its
  ``hilsim://`` serial URL (the runner's full format, raw bytes on ``/link/rx``/``/link/tx``);
- ``run-simavr.mcap``: ``fourphase run`` against the real firmware in simavr, the
  kinematic stub behind its A/D and coils (needs avr-gcc and simavr);
- ``regressions/*.mcap``: for every faulty system of :mod:`replay.faults`, the shrunk
  failure ``fourphase check`` finds for it; the suite keeps them as regression cases.

Each session is recorded to a temporary file beside it (``.NAME.partial``) and replaces
the old one only once it is complete (the program succeeded and the file reads back whole,
neither truncated nor damaged); a recording that fails leaves the old session as it was.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

TERRAINS = ("flat", "incline", "decline", "uneven")


def _fourphase(*args: str, timeout: float = 300) -> None:
    cmd = [sys.executable, "-m", "gateway.cli", *args]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False)
    if out.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({out.returncode}):\n{out.stdout}{out.stderr}")


@contextmanager
def replacing(path: Path) -> Iterator[Path]:
    """A temporary file beside ``path`` to record into: it replaces ``path`` once it is a
    complete session, and is removed whatever happens (``path`` is then left as it was)."""
    from replay.exceptions import SessionFileError
    from replay.reader import load_session

    tmp = path.with_name(f".{path.name}.partial")
    tmp.unlink(missing_ok=True)
    try:
        try:
            yield tmp
            session = load_session(tmp)
            if session.truncated or session.damaged:
                raise SystemExit(f"{tmp} is incomplete: {session.problem}")
        except SessionFileError as exc:
            raise SystemExit(str(exc)) from None
        except SystemExit as exc:
            raise SystemExit(f"{exc.code}\ncorpus: {path} is left as it was") from None
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def record_sim(out: Path, seconds: float) -> list[Path]:
    paths = []
    for i, terrain in enumerate(TERRAINS):
        p = out / f"sim-{terrain}.mcap"
        with replacing(p) as tmp:
            _fourphase("sim", "--terrain", terrain, "--duration", str(seconds), "--seed",
                       str(i + 1), "--log", str(tmp))
        paths.append(p)
    p = out / "sim-learn.mcap"
    with replacing(p) as tmp:
        _fourphase("sim", "--learn", "--duration", str(2 * seconds), "--seed", "3", "--log",
                   str(tmp))
    return [*paths, p]


def record_run(out: Path, seconds: float) -> Path:
    p = out / "run-hilsim.mcap"
    with replacing(p) as tmp:
        _fourphase("run", "--port", "hilsim://robot?terrain=flat&seed=2", "--duration",
                   str(seconds), "--log", str(tmp), "--no-rt", "--quiet", "--reconnect", "0")
    return p


def record_simavr(out: Path, seconds: float) -> Path | None:
    from gateway.robot import load_robot
    from hil.model.robot import RobotModel
    from hil.simavr import SimavrBoard, tools_missing

    missing = tools_missing()
    if missing:
        print(f"corpus: skipping the simavr session (missing {', '.join(missing)})")
        return None
    p = out / "run-simavr.mcap"
    model = RobotModel(load_robot(), "flat", seed=1)
    with replacing(p) as tmp, SimavrBoard(plant=model, drive_window_ms=20) as board:
        _fourphase("run", "--port", board.url, "--duration", str(seconds), "--log", str(tmp),
                   "--no-rt", "--quiet", "--reconnect", "0")
    return p


def record_regressions(out: Path, source: Path) -> list[Path]:
    from replay.check import check_trace, write_failure
    from replay.faults import CAUGHT_BY, FAULTS
    from replay.properties import by_name
    from replay.reader import load_session
    from replay.trace import trace_from_session

    folder = out / "regressions"
    folder.mkdir(parents=True, exist_ok=True)
    base, _ = trace_from_session(load_session(source))
    learn, _ = trace_from_session(load_session(out / "sim-learn.mcap"))
    paths = []
    for name, system in FAULTS.items():
        trace = learn if name in ("fault:wci_unbounded", "fault:q_diverges") else base
        for seed in range(10):
            (verdict,) = check_trace(trace, source=source.name, properties=by_name(
                [CAUGHT_BY[name]]), examples=200, seed=seed, system=system, max_len=400)
            if verdict.failure is not None:
                p = folder / f"{name.split(':')[1]}.mcap"
                with replacing(p) as tmp:
                    write_failure(verdict.failure, tmp, source=source.name, seed=seed)
                paths.append(p)
                break
        else:
            raise SystemExit(f"{name}: {CAUGHT_BY[name]} did not catch it in 10 seeds")
    return paths


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m replay.corpus", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("tests/data"))
    ap.add_argument("--seconds", type=float, default=5.0, help="length of each session")
    args = ap.parse_args(argv)
    if not args.seconds > 0:
        ap.error(f"--seconds must be more than 0, got {args.seconds}")
    try:
        args.out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        ap.error(f"--out {args.out}: cannot be a folder ({exc.strerror or exc})")
    with tempfile.TemporaryDirectory():
        made = record_sim(args.out, args.seconds)
        run = record_run(args.out, args.seconds)
        made.append(run)
        sim = record_simavr(args.out, args.seconds)
        if sim is not None:
            made.append(sim)
        made.extend(record_regressions(args.out, run))
    total = sum(p.stat().st_size for p in made)
    for p in made:
        print(f"{p}  {p.stat().st_size / 1024:.0f} KiB")
    print(f"corpus: {len(made)} sessions, {total / 1e6:.1f} MB in {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
