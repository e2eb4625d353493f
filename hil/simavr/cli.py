"""``fourphase firmware sim``: the real firmware in simavr, on a pty, until Ctrl-C.

By default the kinematic robot model (:class:`hil.model.robot.RobotModel`, ``--terrain``
flat, ``--seed`` 1) stands behind the firmware's A/D inputs, digital inputs and coils, as
behind ``fourphase device serve``: ``fourphase run --port <the printed pty>`` then walks the
model through the real firmware.  ``--plant held`` is the harness alone: every A/D input
held at mid-scale (512 counts), every switch open, the coils driving nothing (for protocol
and timing work, where a plant would only cost time).  On exit (Ctrl-C, SIGTERM, SIGHUP)
it prints what the simulated robot did.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from pathlib import Path
from typing import Any

from gateway.cli_run import seed_arg
from hil.exceptions import HilError, SimavrError
from hil.simavr.board import SimavrBoard, elf_problem

#: the firmware's PWM period (ms): the model sees the coil drive averaged over it, as the
#: cylinders integrate it (tests/scenarios/test_firmware_in_the_loop.py does the same)
PWM_PERIOD_MS = 20


def register(subparsers: Any) -> None:
    """Add ``firmware`` (with its ``sim`` subcommand) to the ``fourphase`` CLI."""
    fw = subparsers.add_parser("firmware", help="the ATmega2560 firmware (in simavr)")
    sub = fw.add_subparsers(dest="firmware_command", metavar="SUBCOMMAND")
    sim = sub.add_parser(
        "sim",
        help="run the firmware in simavr with UART0 on a pty, the robot model behind it",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sim.add_argument("--elf", type=Path, default=None,
                     help="firmware ELF to run (default: build firmware_proto/firmware)")
    sim.add_argument("--lockstep", action="store_true",
                     help="run as fast as possible instead of in real time")
    sim.add_argument("--plant", choices=("robot", "held"), default="robot",
                     help="behind the firmware: the kinematic robot model (default), or held "
                          "inputs (A/D 512, switches open)")
    sim.add_argument("--terrain", default=None,
                     help="terrain of the robot model: flat (default), incline, decline, "
                          "uneven, slope:DEG, obstacles:MM")
    sim.add_argument("--seed", type=seed_arg, default=None,
                     help="seed of the robot model and its terrain (an integer >= 0; default 1)")
    sim.set_defaults(func=run_sim)
    fw.set_defaults(func=lambda args: (fw.print_help(), 2)[1])


def _refuse(text: str) -> int:
    print(f"fourphase firmware sim: {text}", file=sys.stderr)
    return 2


def run_sim(args: argparse.Namespace) -> int:
    model = None
    if args.plant == "held":
        if args.terrain is not None or args.seed is not None:
            return _refuse("--terrain and --seed are for the robot model; with --plant held "
                           "every input is held")
    else:
        from hil.model.robot import RobotModel

        try:
            model = RobotModel(terrain=args.terrain or "flat",
                               seed=1 if args.seed is None else args.seed)
        except (HilError, ValueError) as exc:
            return _refuse(str(exc))
    if args.elf is not None and (problem := elf_problem(args.elf)) is not None:
        return _refuse(problem)
    stop = threading.Event()
    # Ctrl-C too: a KeyboardInterrupt landing between the first line and the wait loop
    # would skip the report (and exit 130); installed before the board starts: no window
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, lambda *_: stop.set())
    try:
        with SimavrBoard(elf=args.elf, lockstep=args.lockstep, plant=model,
                         drive_window_ms=PWM_PERIOD_MS if model is not None else 1) as board:
            behind = ("held inputs (A/D 512, switches open)" if model is None else
                      f"the robot model on {model.terrain.name} ground (seed {model.seed})")
            print(f"firmware in simavr: serial port {board.url} (1 000 000 baud); "
                  f"plant: {behind}; Ctrl-C to stop", flush=True)
            while not stop.wait(0.5):
                # (SimavrBoard has no public accessor for its plant thread's failure)
                failed = getattr(board, "_plant_error", None)
                if failed is not None:
                    print(f"fourphase firmware sim: the plant failed: {failed!r}",
                          file=sys.stderr)
                    return 1
    except SimavrError as exc:
        print(f"fourphase firmware sim: {exc}", file=sys.stderr)
        return 1
    if model is not None:
        print(robot_report(model), flush=True)
    return 0


def robot_report(model: Any) -> str:
    """What the simulated robot did, in one line (its time is the AVR's since boot)."""
    seconds = model.t_us / 1e6
    distance = float(model.distance_m)
    speed = 60.0 * distance / seconds if seconds > 0 else 0.0
    return (f"simulated robot: walked {distance:.2f} m in {seconds:.1f} s of firmware time "
            f"({speed:.1f} m/min), falls {model.falls}")
