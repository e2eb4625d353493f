"""``fourphase firmware sim``: the real firmware in simavr, on a pty, until Ctrl-C."""

from __future__ import annotations

import argparse
import signal
import threading
from pathlib import Path
from typing import Any

from hil.exceptions import SimavrError
from hil.simavr.board import SimavrBoard


def register(subparsers: Any) -> None:
    """Add ``firmware`` (with its ``sim`` subcommand) to the ``fourphase`` CLI."""
    fw = subparsers.add_parser("firmware", help="the ATmega2560 firmware (in simavr)")
    sub = fw.add_subparsers(dest="firmware_command", metavar="SUBCOMMAND")
    sim = sub.add_parser(
        "sim",
        help="run the firmware in simavr with UART0 on a pty (builds what is missing)",
        description="Build the firmware and the simavr harness if needed, run the firmware "
        "with UART0 on a pty (its path is printed) until Ctrl-C.",
    )
    sim.add_argument("--elf", type=Path, default=None,
                     help="firmware ELF to run (default: build firmware_proto/firmware)")
    sim.add_argument("--lockstep", action="store_true",
                     help="run as fast as possible instead of in real time")
    sim.set_defaults(func=run_sim)
    fw.set_defaults(func=lambda args: (fw.print_help(), 2)[1])


def run_sim(args: argparse.Namespace) -> int:
    stop = threading.Event()
    try:
        with SimavrBoard(elf=args.elf, lockstep=args.lockstep) as board:
            print(f"firmware in simavr: serial port {board.url} (1 000 000 baud); "
                  "Ctrl-C to stop", flush=True)
            signal.signal(signal.SIGTERM, lambda *_: stop.set())
            try:
                while not stop.wait(0.5):
                    pass
            except KeyboardInterrupt:
                pass
    except SimavrError as exc:
        print(f"fourphase firmware sim: {exc}")
        return 1
    return 0
