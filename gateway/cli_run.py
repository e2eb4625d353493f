"""``fourphase run``: the main job — drive the robot (or the built-in simulated one).

With ``--port auto`` (the default) the first serial port that looks like the robot's
Arduino Mega 2560 is used; with none attached, the built-in simulated robot
(``hilsim://robot``: the Python virtual device with the kinematic stub behind it).
The session is recorded to MCAP (``--log``, default ``sessions/<time>.mcap``) and a
summary of what happened is printed.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from firmware_proto.messages import Config
from gateway.exceptions import GatewayError
from gateway.link import SerialLink
from gateway.recorder import SessionRecorder
from gateway.runner import GatewayRunner, RunnerConfig, RunSummary

#: USB VID:PID of Arduino Mega 2560 boards (genuine and common clones' CDC bridges).
ROBOT_USB_IDS = {(0x2341, 0x0042), (0x2341, 0x0010), (0x2A03, 0x0042), (0x2341, 0x0242)}
CODE_NAMES = {1: "Backward@1", 2: "Backward@2", 3: "Backward@3", 4: "Forward", 5: "Stand",
              6: "Balance", 7: "LegDown", 8: "Protect"}


def find_robot_port() -> str | None:
    """The device path of the first attached Arduino Mega 2560, or None."""
    from serial.tools import list_ports

    for p in list_ports.comports():
        if p.vid is not None and (p.vid, p.pid) in ROBOT_USB_IDS:
            return str(p.device)
    return None


def register(sub: Any) -> None:
    p = sub.add_parser("run", help="drive the robot (or the built-in simulated robot) and log",
                       description=__doc__)
    p.add_argument("--port", default="auto",
                   help="device URL: /dev/ttyACM0, socket://host:port, hilsim://robot?terrain=flat,"
                        " or auto (the robot if attached, else the simulated robot)")
    p.add_argument("--baud", type=int, default=1_000_000)
    p.add_argument("--duration", type=float, default=10.0, help="seconds to run (default 10)")
    p.add_argument("--log", default="auto",
                   help="MCAP session file (default sessions/session-<time>.mcap; 'none' = off)")
    p.add_argument("--robot", type=Path, default=None, help="robot description TOML")
    p.add_argument("--wci", type=int, default=None, help="walking cycle interval, ms")
    p.add_argument("--learn", action="store_true", help="let the Sarsa learner choose the WCI")
    p.add_argument("--seed", type=int, default=None, help="learner seed")
    p.add_argument("--terrain", default="flat", help="terrain of the simulated robot")
    p.add_argument("--session", type=int, default=1)
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=run)


def _progress(s: RunSummary) -> None:
    obs = s.last_observation or {}
    legs = " ".join(f"{leg['leg']}:{leg['behaviour'] or '-'}" for leg in obs.get("legs", []))
    print(f"  t={s.wall_s if s.wall_s else 0:5.1f}s answered {s.answered:6d} skipped {s.skipped:3d}"
          f" late {s.late:3d}  pss {obs.get('pss', '----')}  {legs}", flush=True)


def run(args: argparse.Namespace) -> int:
    from gateway.controller import Controller
    from gateway.robot import load_robot

    try:
        robot = load_robot(args.robot)
    except GatewayError as exc:
        print(f"fourphase run: {exc}", file=sys.stderr)
        return 2
    url = args.port
    if url == "auto":
        found = find_robot_port()
        url = found if found else f"hilsim://robot?terrain={args.terrain}&seed={args.seed or 1}"
        print(f"device: {found}" if found else
              "device: no robot attached; using the built-in simulated robot")
    log_path: Path | None
    if args.log == "none":
        log_path = None
    elif args.log == "auto":
        log_path = Path("sessions") / time.strftime("session-%Y%m%d-%H%M%S.mcap")
    else:
        log_path = Path(args.log)
    try:
        controller = Controller(robot, wci_ms=args.wci, learn=args.learn or None, seed=args.seed)
        link = SerialLink.open(url, baudrate=args.baud)
    except (GatewayError, ValueError) as exc:
        print(f"fourphase run: {exc}", file=sys.stderr)
        return 2
    recorder: SessionRecorder | None = None
    summary: RunSummary | None = None
    code = 0
    try:
        if log_path is not None:
            recorder = SessionRecorder(log_path, metadata={
                "robot": {"name": robot.name, "description": _robot_text(args.robot)},
                "run": {"url": url, "wci_ms": args.wci, "learn": args.learn, "seed": args.seed,
                        "duration_s": args.duration}})
        config = RunnerConfig(session=args.session, duration_s=args.duration,
                              device=Config(rate_hz=robot.tick_hz))
        runner = GatewayRunner(link, controller, recorder, config,
                               progress=None if args.quiet else _progress)
        print(f"running {args.duration:g} s on {url} at {robot.tick_hz} Hz"
              + (f", logging to {log_path}" if log_path else ""), flush=True)
        try:
            summary = runner.run()
        finally:
            summary = runner.summary
    except GatewayError as exc:
        print(f"fourphase run: {exc}", file=sys.stderr)
        code = 1
    finally:
        plant_note = _simulated_robot_note(link, summary)
        link.close()
        if recorder is not None:
            recorder.close(summary.to_dict() if summary is not None else None)
    if summary is not None:
        summary.log = str(log_path) if log_path else None
        _print_summary(summary, controller)
        if plant_note:
            print(plant_note)
    return code


def _simulated_robot_note(link: SerialLink, summary: RunSummary | None) -> str:
    """What the simulated robot did, when the port is ``hilsim://`` with the robot model."""
    device = getattr(link.port, "device", None)
    plant = getattr(device, "plant", None)
    distance = getattr(plant, "distance_m", None)
    if distance is None or summary is None or summary.wall_s <= 0:
        return ""
    falls = getattr(plant, "falls", 0)
    speed = 60.0 * float(distance) / summary.wall_s
    return (f"  simulated robot: walked {distance:.2f} m ({speed:.1f} m/min), falls {falls}")


def _robot_text(path: Path | None) -> str:
    if path is not None:
        return path.read_text(encoding="utf-8")
    from importlib.resources import files

    return (files("gateway") / "robots" / "peng2006.toml").read_text(encoding="utf-8")


def _print_summary(s: RunSummary, controller: Any) -> None:
    print(f"\nsession on {s.url}: {s.stop_reason}, {s.wall_s:.1f} s")
    print(f"  samples {s.samples}, answered {s.answered}, skipped {s.skipped}, lost {s.lost},"
          f" device-late {s.late}, degraded to Stand {s.degraded}")
    print(f"  command latency at the device: p50 {s.latency_us_p50:.0f} us,"
          f" p99 {s.latency_us_p99:.0f} us; controller step p50 {s.step_us_p50:.0f} us,"
          f" p99 {s.step_us_p99:.0f} us")
    if s.device_counters:
        c = s.device_counters
        print(f"  device counters: crc {c['crc_errors']}, framing {c['framing_errors']},"
              f" late {c['late_cmds']}, watchdog trips {c['wdt_trips']},"
              f" rejected {c['rejected_cmds']}")
    if any(controller.counts):
        print(f"  walking quality {100 * controller.walking_quality:.1f} %"
              " (Forward + Backward share of all behaviour ticks)")
        for leg, counts in zip(("LF", "RF", "LB", "RB"), controller.leg_counts, strict=True):
            parts = ", ".join(f"{CODE_NAMES.get(k, f'code {k}')} {v}"
                              for k, v in enumerate(counts) if v)
            print(f"  {leg}: {parts}")
    if s.log:
        print(f"  session log: {s.log}")
