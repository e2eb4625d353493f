"""``fourphase calibrate``: calibrate the joint potentiometers, joint by joint, on a stand.

Put the robot on its stand (feet off the ground), air on, then run this.  For each of the
16 cylinders it says which one is next and waits for Enter; then it drives that cylinder
slowly to both ends, records the raw A/D count at each end (and so the pot's direction),
checks the readings for sense (range, noise at rest, a one-way sweep, ends off the A/D
rails), and puts the cylinder back about where it was.  s skips a joint, space is the
e-stop, q quits.  At the end it writes a validated robot description (``--out``) and, when
the robot file it started from was calibrated before, shows the drift against it.

``--yes`` drives every joint without asking: for simulated robots only (the default with
no robot attached is the simulated robot on a stand, ``hilsim://stand``).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import termios
import threading
import tty
from pathlib import Path
from typing import Any, ClassVar

from firmware_proto.messages import Config
from gateway.calibration import CalibrationProgram, JointResult, drift, write_robot
from gateway.cli_run import UsageError, add_stand_port, is_simulated, stand_port
from gateway.exceptions import GatewayError
from gateway.link import SerialLink
from gateway.recorder import check_folder_writable
from gateway.runner import GatewayRunner, RunnerConfig


def register(sub: Any) -> None:
    p = sub.add_parser("calibrate", help="calibrate the joint pots, joint by joint, on a stand",
                       description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    add_stand_port(p)
    p.add_argument("--robot", type=Path, default=None,
                   help="the robot description to start from (default the packaged one)")
    p.add_argument("--out", type=Path, default=Path("robot.toml"),
                   help="where to write the calibrated description (default robot.toml)")
    p.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    p.add_argument("--yes", action="store_true",
                   help="drive every joint without asking (simulated robots only)")
    p.add_argument("--only", default=None, metavar="LEG.CYL,...",
                   help="calibrate only these joints, e.g. LF.alpha,RB.gamma")
    p.add_argument("--duty", type=int, default=35, help="PWM duty of the slow drive (10..100)")
    p.set_defaults(func=calibrate)


class KeyReader:
    """Single keys from the terminal (cbreak mode) to the runner, in a thread."""

    KEYS: ClassVar[dict[str, str]] = {"\n": "go", "\r": "go", "s": "skip", " ": "estop",
                                      "q": "quit", "r": "rearm"}

    def __init__(self, runner: GatewayRunner) -> None:
        self.runner = runner
        self.fd = sys.stdin.fileno()
        self._old: Any = None
        self._thread = threading.Thread(target=self._run, name="keys", daemon=True)

    def __enter__(self) -> KeyReader:
        self._old = termios.tcgetattr(self.fd)
        tty.setcbreak(self.fd)
        self._thread.start()
        return self

    def _run(self) -> None:
        while True:
            try:
                ch = os.read(self.fd, 1).decode(errors="replace")
            except OSError:
                self.runner.request("quit")  # the terminal is gone: stop safely
                return
            if not ch:
                self.runner.request("quit")
                return
            action = self.KEYS.get(ch)
            if action == "estop":
                self.runner.estop()
            elif action is not None:
                self.runner.request(action)

    def __exit__(self, *exc: object) -> None:
        with contextlib.suppress(termios.error):
            termios.tcsetattr(self.fd, termios.TCSADRAIN, self._old)


def calibrate(args: argparse.Namespace) -> int:
    from gateway.robot import load_robot

    def refuse(text: str) -> int:
        print(f"fourphase calibrate: {text}", file=sys.stderr)
        return 2

    try:
        url = stand_port(args.port)
        if args.yes and not is_simulated(url):
            raise UsageError(f"--yes drives every cylinder of {url} without asking: for "
                             "simulated robots only; at the robot, confirm each joint")
        interactive = sys.stdin.isatty()
        if not args.yes and not interactive:
            raise UsageError("calibrating needs an operator at a terminal to confirm each "
                             "joint (or --yes for a simulated robot)")
        if args.out.is_dir():
            raise UsageError(f"--out {args.out} is a directory; give a file name")
        if args.out.exists() and not args.force:
            raise UsageError(f"{args.out} exists; give --force to overwrite it")
        check_folder_writable(args.out)
        if not 10 <= args.duty <= 100:
            raise UsageError(f"--duty must be within 10..100, got {args.duty}")
        robot = load_robot(args.robot)
        text = (args.robot.read_text(encoding="utf-8") if args.robot is not None else
                _packaged_robot_text())
        only = None
        if args.only:
            only = {j.strip() for j in args.only.split(",") if j.strip()}
            known = {f"{leg.name}.{c}" for leg in robot.legs
                     for c in ("alpha", "beta", "gamma", "delta")}
            if not only <= known:
                raise UsageError(f"--only: unknown joint(s) {sorted(only - known)}; known: "
                                 "LF.alpha ... RB.delta")
        config = RunnerConfig(duration_s=None, device=Config(rate_hz=robot.tick_hz),
                              operator=interactive, reconnect_s=10.0, pings=1)
    except (UsageError, GatewayError, OSError, ValueError) as exc:
        return refuse(str(exc))
    program = CalibrationProgram(robot, auto_go=args.yes, duty=args.duty, only=only,
                                 tell=lambda line: print(line, flush=True))
    try:
        link = SerialLink.open(url, baudrate=args.baud)
    except GatewayError as exc:
        return refuse(str(exc))
    runner = GatewayRunner(link, program, None, config,
                           announce=lambda line: print(f"  {line}", flush=True))
    print(f"calibrating {len(program.results)} joint(s) on {url}; space = e-stop, q = quit",
          flush=True)
    with KeyReader(runner) if interactive and not args.yes else contextlib.nullcontext():
        summary = runner.run()
    runner.link.close()
    print(f"\nsession: {summary.stop_reason}; safe stop: {summary.safe_stop}")
    measured = [r for r in program.results if r.checked]
    left = [r for r in program.results if not r.checked and not r.skipped]
    if not measured:
        print("nothing was measured; no robot file written")
        _tell_left(left, args)
        return summary.exit_code or 1
    print(f"\n{'joint':<10} {'contracted':>10} {'extended':>9} {'noise':>6}  verdict")
    for r in program.results:
        if r.skipped:
            print(f"{r.name:<10} {'':>10} {'':>9} {'':>6}  skipped (kept)")
        elif r.checked:
            verdict = "ok" if r.ok else "PROBLEM: " + "; ".join(r.problems)
            print(f"{r.name:<10} {r.contracted:>10} {r.extended:>9} {r.noise:>6.1f}  {verdict}")
        elif r.rest:
            print(f"{r.name:<10} {'':>10} {'':>9} {'':>6}  stopped halfway: not kept")
    if args.robot is not None:
        rows = drift(robot, measured)
        print(f"\ndrift against {args.robot}:")
        for row in rows:
            print(f"  {row['joint']:<10} {row['old']} -> {row['new']}: {row['d_min']:+d} / "
                  f"{row['d_max']:+d} counts ({row['percent']:.1f} % of its range)")
    try:
        new_text, _ = write_robot(text, program.results)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(new_text, encoding="utf-8")
    except (GatewayError, OSError) as exc:
        print(f"fourphase calibrate: could not write {args.out}: {exc}", file=sys.stderr)
        return 1
    bad = [r.name for r in measured if not r.ok]
    print(f"\nwrote {args.out} (validated)" + (f"; these kept their old calibration: "
                                                 f"{', '.join(bad)}" if bad else ""))
    _tell_left(left, args)
    if summary.outcome not in ("completed",):
        return summary.exit_code
    return 1 if bad or not program.finished else 0


def _tell_left(left: list[JointResult], args: argparse.Namespace) -> None:
    """After a stop: which joints were not calibrated, and the command that goes on."""
    if not left:
        return
    joints = ",".join(f"{r.leg}.{r.cylinder}" for r in left)
    print(f"not calibrated (the session stopped first): {', '.join(r.name for r in left)}")
    resume = ["fourphase calibrate"]
    if args.port != "auto":
        resume.append(f"--port {args.port}")
    if args.duty != 35:
        resume.append(f"--duty {args.duty}")
    if args.out.exists():
        resume.append(f"--robot {args.out} --out {args.out} --force")
    else:
        resume += ([f"--robot {args.robot}"] if args.robot else []) + [f"--out {args.out}"]
    print("to go on with them: " + " ".join([*resume, f"--only {joints}"]))


def _packaged_robot_text() -> str:
    from importlib.resources import files

    return (files("gateway") / "robots" / "peng2006.toml").read_text(encoding="utf-8")
