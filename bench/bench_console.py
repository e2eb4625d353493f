"""The operator's console: what it costs the loop, and how fast its e-stop is (issue 13).

    .venv/bin/python bench/bench_console.py [--seconds 20] [--rounds 3] [--presses 100]
    .venv/bin/python bench/bench_console.py --quick

1. **The loop's cost.** ``fourphase run`` on a real pty terminal (the bench is the
   terminal), against ``fourphase device serve`` (the virtual device with the kinematic
   stub, in its own process), with the console on and with ``--no-console``, alternating,
   ``--rounds`` times each: the host receive -> send latency p50/p99 the session reports.
2. **The e-stop.** ``--presses`` sessions: the bench arms and starts walking through the
   console, then writes a space to the terminal and times it to the moment the ESTOP
   frame reaches the device (a virtual device in this process, on a pty): p50/p99/max.

Goals (issue 13): the loop's p99 with the console on within 10 % of off; e-stop p99 <= 20 ms.
"""

from __future__ import annotations

import argparse
import os
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from typing import Any

from firmware_proto.messages import Estop
from hil.plant import HeldPlant
from hil.terminal import Terminal
from hil.virtual_device import VirtualDevice

FOURPHASE = [sys.executable, "-m", "gateway.cli"]
HOST = re.compile(r"host receive->send p50 (\d+) us, p99 (\d+) us")


def loop_cost(seconds: float, rounds: int, tmp: str) -> list[dict[str, Any]]:
    link = os.path.join(tmp, "robot")
    device = subprocess.Popen([*FOURPHASE, "device", "serve", "--plant", "robot", "--link",
                               link], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    assert device.stdout is not None
    device.stdout.readline()
    rows = []
    try:
        for _ in range(rounds):
            for console in (False, True):
                argv = [*FOURPHASE, "run", "--port", link, "--log", "none", "--duration",
                        str(seconds), "--quiet"] + ([] if console else ["--no-console"])
                term = Terminal(argv, tmp)
                if console:  # a real robot waits for the operator: arm and walk
                    term.wait_for("CONFIGURED")
                    term.type(b"a")
                    term.wait_for("ARMED")
                    term.type(b"w")
                code = term.finish(seconds + 30)
                m = HOST.search(term.text)
                if m is None:
                    raise RuntimeError(f"no latency line (exit {code}):\n{term.text[-1500:]}")
                rows.append({"console": console, "p50": int(m[1]), "p99": int(m[2])})
                print(f"  console {'on ' if console else 'off'}: host p50 {m[1]} us, "
                      f"p99 {m[2]} us", flush=True)
    finally:
        device.send_signal(signal.SIGINT)
        device.wait(10)
    return rows


def estop_latency(presses: int, tmp: str) -> list[float]:
    """Keystroke -> ESTOP at the device, ms, one session per press."""
    device = VirtualDevice(HeldPlant())
    seen: list[int] = []
    handle = device.core._handle

    def spy(frame: Any, now: int) -> bytes:
        if isinstance(frame.msg, Estop):
            seen.append(time.monotonic_ns())
        return handle(frame, now)

    device.core._handle = spy  # type: ignore[method-assign]
    path = device.serve_pty()
    out = []
    try:
        for i in range(presses):
            term = Terminal([*FOURPHASE, "run", "--port", path, "--no-rt", "--log", "none"], tmp)
            term.wait_for("CONFIGURED")
            term.type(b"a")
            term.wait_for("ARMED")
            term.type(b"w")
            term.pump(0.3)
            seen.clear()
            t0 = time.monotonic_ns()
            term.type(b" ")
            end = time.monotonic() + 5
            while not seen and time.monotonic() < end:
                term.pump(0.001)
            if seen:
                out.append((seen[0] - t0) / 1e6)
            term.finish()
            if (i + 1) % 10 == 0:
                print(f"  {i + 1} presses, median so far {statistics.median(out):.1f} ms",
                      flush=True)
    finally:
        device.close()
    return out


def pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, max(0, round(q / 100 * (len(s) - 1))))]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--presses", type=int, default=100)
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    if args.quick:
        args.seconds, args.rounds, args.presses = 5.0, 1, 5
    tmp = tempfile.mkdtemp(prefix="bench-console-")
    print(f"loop cost: {args.rounds} rounds of {args.seconds:g} s, console off and on")
    rows = loop_cost(args.seconds, args.rounds, tmp)
    off = [r["p99"] for r in rows if not r["console"]]
    on = [r["p99"] for r in rows if r["console"]]
    print(f"\nhost receive->send p99: console off median {statistics.median(off):.0f} us "
          f"(runs {off}), on median {statistics.median(on):.0f} us (runs {on}): "
          f"on/off {statistics.median(on) / statistics.median(off):.2f}")
    print(f"\ne-stop: {args.presses} presses (keystroke on the terminal -> ESTOP at the device)")
    lat = estop_latency(args.presses, tmp)
    print(f"e-stop latency over {len(lat)} presses: p50 {pct(lat, 50):.1f} ms, "
          f"p99 {pct(lat, 99):.1f} ms, max {max(lat):.1f} ms")
    print(f"(os load average: {' '.join(f'{x:.2f}' for x in os.getloadavg())})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
