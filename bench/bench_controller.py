"""Benchmark of ``Controller.step()`` with observations on, over a realistic walking sequence.

The input is recorded first by closing the loop around the toy plant of the controller tests
(``tests/controller/toy_plant.py``: strokes integrate the valve commands, feet touch down when
α/β extend, the body tilts; seeded tilt-switch disturbances exercise Balance, LegDown and
Protect).  Then a fresh controller re-runs the recorded states (it is deterministic, so it
produces the same commands) and every ``step()`` is timed alone with ``perf_counter_ns``.
Finally the hot path is profiled with cProfile.

    .venv/bin/python bench/bench_controller.py [--ticks N] [--no-profile]

Target (issue 4): median <= 30 µs, p99 <= 100 µs.
"""

from __future__ import annotations

import argparse
import cProfile
import gc
import io
import pstats
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from gateway.controller import Controller
from gateway.robot import load_robot
from tests.controller.toy_plant import Sample, ToyPlant


def record(ticks: int, *, learn: bool, disturb: float) -> list[Sample]:
    robot = load_robot()
    ctl = Controller(robot, learn=learn)
    plant = ToyPlant(robot, disturb=disturb, seed=7)
    states = []
    for _ in range(ticks):
        s = plant.sample()
        states.append(s)
        plant.apply(ctl.step(s).command)
    return states


def time_steps(states: list[Sample], *, learn: bool, repeats: int) -> list[int]:
    robot = load_robot()
    out: list[int] = []
    clock = time.perf_counter_ns
    for _ in range(repeats):
        ctl = Controller(robot, learn=learn)
        step = ctl.step
        gc.collect()
        for s in states:
            t0 = clock()
            step(s)
            out.append(clock() - t0)
    return out


def report(name: str, ns: list[int]) -> None:
    us = sorted(v / 1000 for v in ns)
    n = len(us)
    print(
        f"{name:<28} n={n:>7}  median {statistics.median(us):6.1f} µs  "
        f"p99 {us[int(n * 0.99)]:6.1f} µs  p99.9 {us[int(n * 0.999)]:6.1f} µs  "
        f"max {us[-1]:7.1f} µs  mean {statistics.fmean(us):6.1f} µs"
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=20_000, help="samples per run (200 Hz)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-profile", action="store_true")
    args = ap.parse_args()

    for learn, disturb in ((False, 0.0), (False, 0.005), (True, 0.005)):
        states = record(args.ticks, learn=learn, disturb=disturb)
        ctl = Controller(load_robot(), learn=learn)
        for s in states:
            ctl.step(s)
        label = f"learn={learn!s:<5} disturb={disturb}"
        ns = time_steps(states, learn=learn, repeats=args.repeats)
        report(label, ns)
        print(
            f"{'':<28} walking quality P = {ctl.walking_quality:.3f}, "
            f"cycles IW/NIW = {ctl.cycle_states.count(0)}/{ctl.cycle_states.count(1)}"
        )

    if not args.no_profile:
        states = record(args.ticks, learn=True, disturb=0.005)
        ctl = Controller(load_robot(), learn=True)
        prof = cProfile.Profile()
        prof.enable()
        for s in states:
            ctl.step(s)
        prof.disable()
        buf = io.StringIO()
        pstats.Stats(prof, stream=buf).sort_stats("tottime").print_stats(15)
        print(buf.getvalue())
    return 0


if __name__ == "__main__":
    sys.exit(main())
