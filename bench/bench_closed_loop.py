"""Benchmark: the in-process closed loop (controller + kinematic stub) at a 200 Hz tick.

Run: ``.venv/bin/python bench/bench_closed_loop.py``.  Prints ticks/s and the multiple of
real time (median of 5 runs of 60 robot-seconds on flat ground), the wall time of the
thesis's 2000-step learning run, and a cProfile top-15 of one run.  Target: >= 100× real
time (>= 20 000 ticks/s), i.e. the 2000-step learning run (~17 robot-minutes) in <= 10 s.
"""

from __future__ import annotations

import cProfile
import io
import pstats
import statistics
import time

from hil.closed_loop import run

TICK_HZ = 200


def main() -> None:
    run("flat", duration_s=5.0, seed=0)  # warm up imports and caches
    rates = []
    for seed in range(5):
        t0 = time.perf_counter()
        r = run("flat", duration_s=60.0, seed=seed)
        dt = time.perf_counter() - t0
        rates.append(r.n_ticks / dt)
    med = statistics.median(rates)
    print(f"closed loop, flat, 60 s robot time x5: median {med:,.0f} ticks/s "
          f"= {med / TICK_HZ:.0f}x real time (min {min(rates):,.0f}, max {max(rates):,.0f})")
    for terrain in ("uneven",):
        t0 = time.perf_counter()
        r = run(terrain, duration_s=60.0, seed=0)
        dt = time.perf_counter() - t0
        print(f"closed loop, {terrain}: {r.n_ticks / dt:,.0f} ticks/s")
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


if __name__ == "__main__":
    main()
