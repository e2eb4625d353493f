"""Benchmark of the faithful replay (x real time) and of ``fourphase check`` (examples/s).

Sessions are recorded first by the real programs (and cached in ``--cache``):
``fourphase run`` on the built-in simulated robot at 200 Hz (the runner's full format, raw
link bytes included) for ``--seconds``, and a 10 s one for ``check``; plus a 200 s
``fourphase sim`` session (no raw bytes).  Then, side by side in one run:

- the replay of each session, ``--repeats`` times, with the wire check in a second
  process (``jobs=2``, the default of ``fourphase replay``) and in one (``jobs=1``): wall
  time, x real time (session seconds / wall seconds), median, min and max;
- the cost per controller step of each stage (read the MCAP, build the trace, re-run and
  compare, check the wire) and, as the floor, a bare controller stepping the same states;
- ``check``: every property, ``--examples`` perturbed examples each, on the 10 s session:
  perturbed examples per second (median of ``--repeats``);
- the profile of one replay (``--no-profile`` to skip).

    .venv/bin/python bench/bench_replay.py [--seconds 30] [--repeats 5] [--examples 100]

The machine is shared: read the medians, and compare figures measured in the same run.
Target (issue 14): replay >= 200x real time for a 200 Hz session.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from gateway.controller import Controller
from replay.check import check_trace
from replay.reader import load_session
from replay.rerun import replay_file, rerun
from replay.trace import trace_from_session
from replay.verify import verify_wire


def fourphase(*args: str) -> None:
    out = subprocess.run([sys.executable, "-m", "gateway.cli", *args], capture_output=True,
                         text=True, check=False)
    if out.returncode != 0:
        raise SystemExit(out.stdout + out.stderr)


def record(cache: Path, seconds: float, fresh: bool) -> dict[str, Path]:
    cache.mkdir(parents=True, exist_ok=True)
    want = {
        f"run {seconds:g} s": (cache / f"run-{seconds:g}.mcap",
                               ["run", "--port", "hilsim://robot?terrain=uneven&seed=1",
                                "--duration", str(seconds), "--no-rt", "--quiet",
                                "--reconnect", "0"]),
        "run 10 s": (cache / "run-10.mcap", ["run", "--port", "hilsim://robot?terrain=flat&seed=1",
                                              "--duration", "10", "--no-rt", "--quiet",
                                              "--reconnect", "0"]),
        "sim 200 s": (cache / "sim-200.mcap", ["sim", "--terrain", "uneven", "--duration",
                                               "200", "--seed", "1"]),
    }
    out = {}
    for name, (path, cmd) in want.items():
        if fresh or not path.exists():
            path.unlink(missing_ok=True)
            print(f"recording {name} -> {path}", flush=True)
            fourphase(*cmd, "--log", str(path))
        out[name] = path
    return out


def seconds_of(path: Path) -> float:
    s = load_session(path)
    ts = [t for t, _ in s.raw["/state"]]
    answered = s.count("/cmd")
    del s
    return max((ts[-1] - ts[0]) / 1e9, answered / 200)


def stats(xs: list[float]) -> str:
    return (f"median {statistics.median(xs):7.1f}  min {min(xs):7.1f}  max {max(xs):7.1f}")


def bench_replay(name: str, path: Path, repeats: int) -> None:
    dur = seconds_of(path)
    for jobs in (2, 1):
        walls = []
        steps = 0
        for _ in range(repeats):
            t = time.perf_counter()
            _, rep = replay_file(path, jobs=jobs)
            walls.append(time.perf_counter() - t)
            steps = rep.steps
            assert rep.first is None, rep.first.line()
        xs = [dur / w for w in walls]
        print(f"{name:<10} jobs={jobs}  {steps:6d} steps  {dur:6.1f} s of session  wall "
              f"median {statistics.median(walls):6.3f} s  x real time {stats(xs)}", flush=True)


def stages(name: str, path: Path, repeats: int) -> None:
    rows: dict[str, list[float]] = {k: [] for k in ("read MCAP", "build trace",
                                                    "re-run + compare", "check wire",
                                                    "bare controller")}
    n = 1
    for _ in range(repeats):
        t0 = time.perf_counter()
        s = load_session(path)
        t1 = time.perf_counter()
        tr, rb = trace_from_session(s)
        t2 = time.perf_counter()
        rep = rerun(s, trace=tr, recorded=rb)
        t3 = time.perf_counter()
        verify_wire(s)
        t4 = time.perf_counter()
        n = max(1, rep.steps)
        states = [b.states[r.answered] for b, r in zip(tr.batches, rb, strict=True)
                  if r.answered is not None]
        ctrl = Controller(tr.config.robot, wci_ms=tr.config.wci_ms, learn=tr.config.learn,
                          seed=tr.config.seed)
        t5 = time.perf_counter()
        for st in states:
            ctrl.step(st)
        t6 = time.perf_counter()
        for k, v in zip(rows, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t6 - t5), strict=True):
            rows[k].append(v / n * 1e6)
    print(f"{name}: cost per controller step (µs), {repeats} runs")
    for k, costs in rows.items():
        print(f"  {k:<18} {stats(costs)}")
    total = [sum(x) for x in zip(*[rows[k] for k in list(rows)[:4]], strict=True)]
    print(f"  {'all, one process':<18} {stats(total)}  -> "
          f"{1e6 / 200 / statistics.median(total):.0f}x real time at 200 Hz")
    floor = statistics.median(rows["bare controller"])
    print(f"  the controller alone bounds replay at {1e6 / 200 / floor:.0f}x real time")


def bench_check(path: Path, examples: int, repeats: int) -> None:
    base, _ = trace_from_session(load_session(path))
    rates = []
    runs_rates = []
    for r in range(repeats):
        n = [0]

        def tick(_p: str, _ph: str, n: list[int] = n) -> None:
            n[0] += 1

        t = time.perf_counter()
        verdicts = check_trace(base, examples=examples, seed=r, progress=tick)
        wall = time.perf_counter() - t
        rates.append(n[0] / wall)
        runs_rates.append(sum(v.examples for v in verdicts) / wall)
        assert all(v.holds for v in verdicts), [v.failure.message for v in verdicts
                                                if v.failure]
    print(f"check on a 10 s session ({len(base.batches)} batches), 11 properties x "
          f"{examples} examples, {repeats} runs: {stats(rates)} examples/s")


def profile(path: Path) -> None:
    pr = cProfile.Profile()
    pr.enable()
    replay_file(path, jobs=1)
    pr.disable()
    buf = io.StringIO()
    pstats.Stats(pr, stream=buf).sort_stats("tottime").print_stats(22)
    print(buf.getvalue())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=30.0, help="length of the run session")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--examples", type=int, default=100)
    ap.add_argument("--cache", type=Path, default=Path("/tmp/fourphase-bench"))
    ap.add_argument("--fresh", action="store_true", help="record the sessions again")
    ap.add_argument("--no-profile", action="store_true")
    args = ap.parse_args()
    sessions = record(args.cache, args.seconds, args.fresh)
    long_run = sessions[f"run {args.seconds:g} s"]
    for name in (f"run {args.seconds:g} s", "sim 200 s"):
        bench_replay(name, sessions[name], args.repeats)
    stages(f"run {args.seconds:g} s", long_run, args.repeats)
    stages("sim 200 s", sessions["sim 200 s"], max(1, args.repeats // 2))
    bench_check(sessions["run 10 s"], args.examples, min(3, args.repeats))
    if not args.no_profile:
        print(f"profile of one replay (jobs=1) of {long_run.name}:")
        profile(long_run)
    return 0


if __name__ == "__main__":
    sys.exit(main())
