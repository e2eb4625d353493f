"""Benchmark: the in-process closed loop (controller + kinematic stub) at a 200 Hz tick.

Run::

    .venv/bin/python bench/bench_closed_loop.py                  # this tree
    .venv/bin/python bench/bench_closed_loop.py --against 0cfae9b --rounds 7

Prints ticks/s and the multiple of real time of 60 robot-seconds on flat ground (median,
min, max over the rounds), the wall time of the thesis's 2000-step learning run, and a
cProfile top-15 of one run.  Target: >= 150x real time (>= 30 000 ticks/s).

With ``--against REF`` the same measurement runs on the tree of git revision REF (exported
with ``git archive`` into a temporary folder) and on this tree, **alternately**, each round
in a fresh process, and the ratio new/old of every pair is reported: on a shared, noisy
machine only figures measured side by side compare.  It also checks that both trees walk
the benchmark's runs bit for bit alike (``RunResult.digest``).
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import pstats
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TICK_HZ = 200
ROOT = Path(__file__).resolve().parent.parent

#: one round, run in a fresh interpreter: ticks/s of a 60 s flat run and its digest
#: (the digest is computed here, as RunResult.digest does, so that older trees compare too)
_ROUND = """
import hashlib, json, time
import numpy as np
from hil.closed_loop import run
run("flat", duration_s=2.0, seed=0)
t0 = time.perf_counter()
r = run("flat", duration_s=60.0, seed={seed})
dt = time.perf_counter() - t0
h = hashlib.sha256(np.ascontiguousarray(r.codes, dtype=np.int8).tobytes())
h.update(np.asarray(r.fired, dtype=bool).tobytes())
h.update(repr((r.distance_m, r.falls, r.cycle_states)).encode())
print(json.dumps({{"rate": r.n_ticks / dt, "digest": h.hexdigest()}}))
"""


def _round(pythonpath: Path, seed: int) -> tuple[float, str]:
    out = subprocess.run(
        [sys.executable, "-c", _ROUND.format(seed=seed)],
        env={"PYTHONPATH": str(pythonpath), "PATH": "/usr/bin:/bin"},
        check=True, capture_output=True, text=True, cwd=pythonpath,
    ).stdout
    d = json.loads(out.strip().splitlines()[-1])
    return float(d["rate"]), str(d["digest"])


def against(ref: str, rounds: int) -> None:
    """Alternate rounds of ``ref`` and this tree; print medians and the paired ratios."""
    with tempfile.TemporaryDirectory(prefix="fourphase-bench-") as tmp:
        old_tree = Path(tmp)
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", ref],
                                 check=True, capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", str(old_tree)], input=archive, check=True)
        old: list[float] = []
        new: list[float] = []
        for i in range(rounds):
            seed = i % 5
            # alternate which goes first, so that neither always gets the warmer machine
            order = ((old_tree, old), (ROOT, new)) if i % 2 == 0 else ((ROOT, new), (old_tree, old))
            digests = []
            for tree, sink in order:
                rate, dig = _round(tree, seed)
                sink.append(rate)
                digests.append(dig)
            same = "same run" if digests[0] == digests[1] else "DIFFERENT RUN"
            print(f"round {i + 1}/{rounds} seed {seed}: old {old[-1]:,.0f} new {new[-1]:,.0f} "
                  f"ticks/s, ratio {new[-1] / old[-1]:.2f} ({same})", flush=True)
            if digests[0] != digests[1]:
                raise SystemExit("the two trees walk differently: behaviour changed")
    ratios = [n / o for n, o in zip(new, old, strict=True)]
    mo, mn = statistics.median(old), statistics.median(new)
    print(f"old ({ref}): median {mo:,.0f} ticks/s = {mo / TICK_HZ:.0f}x real time "
          f"(min {min(old):,.0f}, max {max(old):,.0f})")
    print(f"new (this tree): median {mn:,.0f} ticks/s = {mn / TICK_HZ:.0f}x real time "
          f"(min {min(new):,.0f}, max {max(new):,.0f})")
    print(f"paired ratio new/old: median {statistics.median(ratios):.2f} "
          f"(min {min(ratios):.2f}, max {max(ratios):.2f}) over {rounds} rounds")


def this_tree(rounds: int) -> None:
    # this tree's modules, not an installed (editable) copy of another worktree's
    sys.path.insert(0, str(ROOT))
    from hil.closed_loop import run

    run("flat", duration_s=5.0, seed=0)  # warm up imports and caches
    rates = []
    for i in range(rounds):
        t0 = time.perf_counter()
        r = run("flat", duration_s=60.0, seed=i % 5)
        dt = time.perf_counter() - t0
        rates.append(r.n_ticks / dt)
    med = statistics.median(rates)
    print(f"closed loop, flat, 60 s robot time x{rounds}: median {med:,.0f} ticks/s "
          f"= {med / TICK_HZ:.0f}x real time (min {min(rates):,.0f}, max {max(rates):,.0f})")
    t0 = time.perf_counter()
    r = run("uneven", duration_s=60.0, seed=0)
    dt = time.perf_counter() - t0
    print(f"closed loop, uneven: {r.n_ticks / dt:,.0f} ticks/s = {r.n_ticks / dt / TICK_HZ:.0f}x")
    t0 = time.perf_counter()
    r = run("flat", cycles=2000, learn=True, seed=0)
    dt = time.perf_counter() - t0
    print(f"2000-step learning run: {dt:.1f} s wall for {r.duration_s / 60:.1f} robot-minutes "
          f"({r.n_ticks / dt:,.0f} ticks/s), learned WCI {r.wci_ms} ms")
    prof = cProfile.Profile()
    prof.enable()
    run("flat", duration_s=30.0, seed=1)
    prof.disable()
    out = io.StringIO()
    pstats.Stats(prof, stream=out).sort_stats("tottime").print_stats(15)
    print(out.getvalue())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--against", metavar="REF", help="git revision to compare with, side by side")
    ap.add_argument("--rounds", type=int, default=5, help="measurements (pairs with --against)")
    args = ap.parse_args()
    if args.rounds < 1:
        ap.error("--rounds must be at least 1")
    if args.against:
        against(args.against, args.rounds)
    else:
        this_tree(args.rounds)


if __name__ == "__main__":
    main()
