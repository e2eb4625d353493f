"""``fourphase io``: the live I/O panel for bringing a robot up, one valve at a time.

It shows every joint potentiometer (raw A/D, and the channel's cylinder from the robot
file), the tilt and foot switches, the link's and the device's counters and the device's
state.  After ARM (a), it drives the chosen valve channel (←/→) in EXTEND (hold e) or
CONTRACT (hold c) at the chosen duty (+/-) *only while the key is held*: released, the
channel returns to its safe mode within 0.15 s (the first press holds 0.65 s, to cover
the terminal's key-repeat delay).  Space is the e-stop, q quits.  Needs a terminal.

With no robot attached it opens the simulated robot on a bench stand (``hilsim://stand``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from firmware_proto.messages import Config
from gateway.cli_run import add_stand_port, stand_port
from gateway.exceptions import GatewayError
from gateway.jog import JogProgram
from gateway.link import SerialLink
from gateway.recorder import check_log_path
from gateway.runner import GatewayRunner, RunnerConfig


def register(sub: Any) -> None:
    p = sub.add_parser("io", help="live I/O panel: every sensor, one valve at a time",
                       description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    add_stand_port(p)
    p.add_argument("--robot", type=Path, default=None, help="robot description TOML")
    p.add_argument("--log", type=Path, default=None, help="record the session to this file")
    p.add_argument("--max-duty", type=int, default=100, help="highest duty a jog may use")
    p.set_defaults(func=io_panel)


def io_panel(args: argparse.Namespace) -> int:
    from gateway.console_process import ConsoleProcess
    from gateway.record_worker import BackgroundRecorder
    from gateway.robot import load_robot

    def refuse(text: str) -> int:
        print(f"fourphase io: {text}", file=sys.stderr)
        return 2

    if not (sys.stdin.isatty() and sys.stdout.isatty()):
        return refuse("the I/O panel needs a terminal (keys are held to drive a valve)")
    if not 1 <= args.max_duty <= 100:
        return refuse(f"--max-duty must be within 1..100, got {args.max_duty}")
    try:
        robot = load_robot(args.robot)
        if args.log is not None:
            check_log_path(args.log)
        config = RunnerConfig(duration_s=None, device=Config(rate_hz=robot.tick_hz),
                              operator=True, arm_at_start=False, walk_at_start=True,
                              reconnect_s=30.0)
    except (GatewayError, OSError, ValueError) as exc:
        return refuse(str(exc))
    url = stand_port(args.port)
    try:
        link = SerialLink.open(url, baudrate=args.baud)
    except GatewayError as exc:
        return refuse(str(exc))
    recorder = None
    if args.log is not None:
        try:
            recorder = BackgroundRecorder(args.log, metadata={
                "run": {"url": url, "program": "io"}, "robot": {"name": robot.name}})
        except GatewayError as exc:
            link.close()
            return refuse(str(exc))
    program = JogProgram(robot, max_duty=args.max_duty)
    console = ConsoleProcess("io")
    runner = GatewayRunner(link, program, recorder, config, operator=console.endpoint,
                           announce=console.announce)
    summary = runner.run()
    runner.link.close()
    runner.close_log(str(args.log) if args.log else None)
    console.finish(summary.to_dict())
    print(f"io session on {url}: {summary.stop_reason}; safe stop: {summary.safe_stop}; "
          f"{program.jogs} jog(s)")
    return summary.exit_code
