"""``fourphase run``: the main job — drive the robot (or the built-in simulated one).

With ``--port auto`` (the default) the first serial port that looks like the robot's
Arduino Mega 2560 is used; with none attached, the built-in simulated robot
(``hilsim://robot``: the Python virtual device with the kinematic stub behind it).
The session is recorded to MCAP (``--log``, default ``sessions/session-<time>.mcap``) and a
summary of what happened is printed.

Every input is checked before anything is opened or created.  Exit codes: 0 the session
ended as asked; 1 it was stopped by a fault (link lost for good, device latched SAFE, no
device); 2 it could not start (bad input, a port that cannot be opened or is in use);
3 recording failed (the robot was stopped safely, the log is incomplete); 4 an internal
error (a bug: the robot was e-stopped first); 5 the operator's e-stop; 128 + N stopped by
signal N (130 SIGINT, 143 SIGTERM, 129 SIGHUP), always after the safe stop.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys
import time
import traceback
import urllib.parse
from pathlib import Path
from typing import Any

from firmware_proto.messages import Config
from gateway.exceptions import GatewayError
from gateway.link import SerialLink
from gateway.live import is_loopback, live_address
from gateway.recorder import check_log_path
from gateway.runner import GatewayRunner, RunnerConfig, RunSummary

#: USB VID:PID of Arduino Mega 2560 boards (genuine and common clones' CDC bridges).
ROBOT_USB_IDS = {(0x2341, 0x0042), (0x2341, 0x0010), (0x2A03, 0x0042), (0x2341, 0x0242)}
CODE_NAMES = {1: "Backward@1", 2: "Backward@2", 3: "Backward@3", 4: "Forward", 5: "Stand",
              6: "Balance", 7: "LegDown", 8: "Protect"}
OUTCOME_TEXT = {"completed": "ended as asked", "fault": "stopped by a fault",
                "recorder_failed": "stopped because recording failed",
                "internal_error": "stopped by an internal error (a bug)",
                "estop": "stopped by the operator's e-stop", "signal": "stopped by a signal"}


class UsageError(Exception):
    """A bad flag or a combination of flags that would have no effect."""


def find_robot_port() -> str | None:
    """The device path of the first attached Arduino Mega 2560, or None."""
    from serial.tools import list_ports

    for p in list_ports.comports():
        if p.vid is not None and (p.vid, p.pid) in ROBOT_USB_IDS:
            return str(p.device)
    return None


STAND_URL = "hilsim://stand"  #: bring-up's default port when no robot is attached


def add_stand_port(p: Any) -> None:
    """``--port`` and ``--baud`` of the bring-up commands (``io``, ``calibrate``)."""
    p.add_argument("--port", default="auto",
                   help=f"device URL (default: the robot if attached, else {STAND_URL})")
    p.add_argument("--baud", type=int, default=1_000_000)


def stand_port(port: str) -> str:
    """The URL ``--port`` names: ``auto`` is the attached robot, else the simulated stand."""
    return port if port != "auto" else (find_robot_port() or STAND_URL)


def is_simulated(url: str) -> bool:
    """True for ports that can only be a simulated robot: ``hilsim://``, ``loop://``, a pty
    (the virtual device or the firmware in simavr), python-can's software buses."""
    if url.startswith(("hilsim://", "loop://", "can://virtual/", "can://udp_multicast/")):
        return True
    return os.path.realpath(url).startswith("/dev/pts/")


def float_arg(text: str) -> float:
    """A number (its range is the caller's to check)."""
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None


def _positive_float(text: str) -> float:
    v = float_arg(text)
    if not math.isfinite(v) or v <= 0:
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return v


def _nonneg_float(text: str) -> float:
    v = float_arg(text)
    if not math.isfinite(v) or v < 0:
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text}")
    return v


def integer_arg(text: str) -> int:
    """An integer whose range depends on the robot description (checked once it is read)."""
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None


def _int_in(lo: int, hi: int) -> Any:
    def parse(text: str) -> int:
        v = integer_arg(text)
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"must be within {lo}..{hi}, got {v}")
        return v

    return parse


def seed_arg(text: str) -> int:
    """``--seed`` of every command (``run``, ``sim``, ``device serve``, ``firmware sim``):
    :func:`gateway.limits.seed_problem`'s rule, the robot file's ``learner.seed``."""
    from gateway.limits import seed_problem

    v = integer_arg(text)
    problem = seed_problem(v)
    if problem is not None:
        raise argparse.ArgumentTypeError(problem)
    return v


def add_session_options(p: argparse.ArgumentParser) -> None:
    """The options of a gateway session shared by ``run`` and the operator's commands."""
    p.add_argument("--port", default="auto",
                   help="device URL: /dev/ttyACM0, socket://host:port, hilsim://robot?terrain=flat,"
                        " can://INTERFACE/CHANNEL?node=1, or auto (the robot if attached, else"
                        " the simulated robot)")
    p.add_argument("--baud", type=_int_in(1, 20_000_000), default=1_000_000)
    p.add_argument("--robot", type=Path, default=None, help="robot description TOML")
    p.add_argument("--terrain", default=None,
                   help="terrain of the built-in simulated robot (default flat)")
    p.add_argument("--seed", type=seed_arg, default=None,
                   help="seed of the simulated robot and of the learner (any integer >= 0)")
    p.add_argument("--session", type=_int_in(1, 0xFFFF), default=None,
                   help="session id of the first connection (default: a fresh random one "
                        "for every connection)")
    p.add_argument("--reconnect", type=_nonneg_float, default=30.0, metavar="SECONDS",
                   help="after a link loss, try to get the device back for this long "
                        "(default 30; 0 = end the session)")
    p.add_argument("--rearm", choices=("operator", "auto"), default="operator",
                   help="after a reconnect or a watchdog trip: wait for the operator (default)"
                        " or re-arm at once (auto: simulated robots only)")
    p.add_argument("--link-loss", type=_positive_float, default=0.5, metavar="SECONDS",
                   help="no STATE for this long means the link is lost (default 0.5)")
    p.add_argument("--no-rt", action="store_true",
                   help="skip the real-time self-test (SCHED_FIFO, mlockall, timer slack)")
    p.add_argument("--rt-priority", type=_int_in(1, 99), default=50)
    p.add_argument("--cpu", type=_int_in(0, 4095), default=None,
                   help="pin the loop's thread to this CPU")


def register(sub: Any) -> None:
    p = sub.add_parser("run", help="drive the robot (or the built-in simulated robot) and log",
                       description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    add_session_options(p)
    p.add_argument("--duration", type=_positive_float, default=None,
                   help="seconds to run (default 10; with the console on a real robot: until "
                        "you quit)")
    p.add_argument("--no-console", action="store_true",
                   help="no operator console even in a terminal (print progress lines)")
    p.add_argument("--log", default="auto",
                   help="MCAP session file (default sessions/session-<time>.mcap; 'none' = off)")
    p.add_argument("--wci", type=integer_arg, default=None,
                   help="walking cycle interval, ms, within one control tick of the robot "
                        "(5 ms at 200 Hz)..60000 (not with --learn)")
    p.add_argument("--learn", action="store_true", help="let the Sarsa learner choose the WCI")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument("--live", nargs="?", const="127.0.0.1:8765", default=None,
                   metavar="HOST:PORT", help="serve the session live to Foxglove (WebSocket; "
                   "default 127.0.0.1:8765, loopback only unless you name another address)")
    p.set_defaults(func=run)


def resolve_port(args: argparse.Namespace) -> tuple[str, bool]:
    """The device URL to open, and whether it is the built-in simulated robot.

    Raises :class:`UsageError` for flags that would have no effect with that port.
    """
    url = args.port
    builtin = False
    if url == "auto":
        found = find_robot_port()
        if found:
            if args.terrain is not None:
                raise UsageError(f"a robot is attached at {found}; --terrain applies to the "
                                 "simulated robot only (give --port hilsim://robot to use it)")
            url = found
        else:
            url, builtin = "hilsim://robot", True
    if url.startswith("hilsim://"):
        parts = urllib.parse.urlsplit(url)
        query = urllib.parse.parse_qs(parts.query)
        name = parts.netloc or parts.path.lstrip("/")
        if name in ("", "robot"):
            builtin = True
            if args.terrain is not None and "terrain" in query:
                raise UsageError(f"--terrain {args.terrain} and the port's terrain="
                                 f"{query['terrain'][0]} disagree; give one of them")
            if args.seed is not None and "seed" in query:
                raise UsageError("--seed and the port's seed= both given; give one of them")
            extra = {}
            if "terrain" not in query:
                extra["terrain"] = args.terrain or "flat"
            if "seed" not in query:
                extra["seed"] = str(1 if args.seed is None else args.seed)
            if extra:
                sep = "&" if parts.query else "?"
                url = url + sep + urllib.parse.urlencode(extra)
    if not builtin and args.terrain is not None:
        raise UsageError(f"--terrain applies to the built-in simulated robot only; with "
                         f"--port {args.port} set the terrain where that device runs (e.g. "
                         "'fourphase device serve --terrain T')")
    learning = bool(getattr(args, "learn", False))
    if not builtin and args.seed is not None and not learning:
        raise UsageError(f"--seed has no effect here: {args.port} is not the built-in "
                         "simulated robot and the learner is off (--learn)")
    if args.rearm == "auto" and not is_simulated(url):
        raise UsageError(f"--rearm auto is for unattended simulated robots; on {url} the "
                         "operator re-arms after a reconnect (a pneumatic robot does not "
                         "start moving by itself)")
    return url, builtin


def _log_path(arg: str) -> Path | None:
    if arg == "none":
        return None
    if arg == "auto":
        return Path("sessions") / time.strftime("session-%Y%m%d-%H%M%S.mcap")
    return Path(arg)


def run(args: argparse.Namespace) -> int:
    from gateway.controller import Controller
    from gateway.robot import load_robot

    def refuse(text: str) -> int:
        print(f"fourphase run: {text}", file=sys.stderr)
        return 2

    if args.learn and args.wci is not None:
        return refuse("--wci has no effect with --learn (the learner picks the interval); "
                      "give one of them")
    try:
        url, builtin = resolve_port(args)
        log_path = _log_path(args.log)
        if log_path is not None:
            check_log_path(log_path)
        live = None if args.live is None else live_address(args.live)
        robot = load_robot(args.robot)
        if args.wci is not None and (problem := robot.wci_problem(args.wci)) is not None:
            raise UsageError(f"--wci {args.wci}: {problem}")
        controller = Controller(robot, wci_ms=args.wci, learn=args.learn or None,
                                seed=args.seed)
        config = RunnerConfig(
            session=args.session, duration_s=args.duration, device=Config(rate_hz=robot.tick_hz),
            link_loss_s=args.link_loss, reconnect_s=args.reconnect, rearm=args.rearm,
            realtime=not args.no_rt, rt_priority=args.rt_priority, rt_cpu=args.cpu)
    except (UsageError, GatewayError, ValueError, OSError) as exc:
        return refuse(str(exc))
    console_mode = (not args.no_console and sys.stdin.isatty() and sys.stdout.isatty())
    duration = args.duration
    if duration is None and not (console_mode and not builtin):
        duration = 10.0
    config = dataclasses.replace(
        config, duration_s=duration, operator=console_mode,
        arm_at_start=builtin or not console_mode, walk_at_start=builtin or not console_mode)
    print("device: no robot attached; using the built-in simulated robot" if builtin and
          args.port == "auto" else f"device: {url}", flush=True)
    try:
        link = SerialLink.open(url, baudrate=args.baud)
    except GatewayError as exc:
        return refuse(str(exc))
    recorder = None
    try:
        if log_path is not None or live is not None:
            from gateway.record_worker import BackgroundRecorder

            recorder = BackgroundRecorder(log_path, live=live, metadata={
                "robot": {"name": robot.name, "description": _robot_text(args.robot)},
                "run": {"url": url, "wci_ms": args.wci, "learn": args.learn, "seed": args.seed,
                        "duration_s": duration, "program": "walk", "console": console_mode}})
            recorder.add_attachment("robot.toml", "application/toml",
                                    _robot_text(args.robot).encode())
            if recorder.live_address is not None:
                print(f"live view: ws://{recorder.live_address} (Foxglove: Open connection, "
                      "Foxglove WebSocket)" + ("" if live is None or is_loopback(live[0]) else
                      "; reachable from the network: anyone who can reach it sees the "
                      "session (read-only)"), flush=True)
    except GatewayError as exc:
        link.close()
        return refuse(str(exc))
    console = None
    if console_mode:
        from gateway.console_process import ConsoleProcess

        try:
            console = ConsoleProcess("run")
        except GatewayError as exc:
            link.close()
            return refuse(str(exc))
    runner = GatewayRunner(link, controller, recorder, config,
                           progress=None if args.quiet or console else _progress,
                           announce=(console.announce if console else
                                     lambda line: print(f"  {line}", flush=True)),
                           operator=console.endpoint if console else None)
    if console is None:
        print(("running until you quit" if duration is None else f"running {duration:g} s")
              + f" on {url} at {robot.tick_hz} Hz"
              + (f", logging to {log_path}" if log_path else ""), flush=True)
    summary = runner.run()
    plant_note = _simulated_robot_note(runner.link, summary)
    runner.link.close()
    failure = runner.close_log(str(log_path) if log_path else None)
    if console is not None:
        console.finish(summary.to_dict())
    if log_path is not None and summary.samples == 0 and failure is None and not summary.caps:
        log_path.unlink(missing_ok=True)  # nothing was ever connected: nothing to keep
        summary.log = None
    _print_summary(summary, controller)
    if plant_note:
        print(plant_note)
    if summary.outcome == "internal_error" and runner.error is not None:
        traceback.print_exception(runner.error, file=sys.stderr)
    return summary.exit_code


def _progress(s: RunSummary) -> None:
    obs = s.last_observation or {}
    legs = " ".join(f"{leg['leg']}:{leg['behaviour'] or '-'}" for leg in obs.get("legs", []))
    print(f"  t={s.wall_s if s.wall_s else 0:5.1f}s answered {s.answered:6d} skipped {s.skipped:3d}"
          f" late {s.late:3d}  pss {obs.get('pss', '----')}  {legs}", flush=True)


def _simulated_robot_note(link: SerialLink, summary: RunSummary | None) -> str:
    """What the simulated robot did, when the port is ``hilsim://`` with the robot model."""
    device = getattr(link.port, "_device", None)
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


def _us(v: float | None) -> str:
    return "-" if v is None else f"{v:.0f} us"


def _print_summary(s: RunSummary, controller: Any) -> None:
    print(f"\nsession on {s.url}: {s.stop_reason}, {s.wall_s:.1f} s")
    print(f"  outcome: {OUTCOME_TEXT.get(s.outcome, s.outcome)} (exit code {s.exit_code})")
    print(f"  safe stop: {s.safe_stop or 'nothing to stop'}")
    print(f"  samples {s.samples}, answered {s.answered}, skipped {s.skipped}, lost {s.lost},"
          f" device-late {s.late}, degraded to Stand {s.degraded}")
    if s.reconnects or s.segments > 1:
        print(f"  link lost and back {s.reconnects} time(s), {s.link_lost_s:.2f} s without link;"
              f" {s.segments} connections in one log")
    if s.foreign_frames:
        print(f"  ignored {s.foreign_frames} frames of another session")
    if s.compact_dropped:
        print(f"  {s.compact_dropped} compact STATEs could not be verified against the commands"
              f" sent (left out, a full STATE asked for); {s.compact_expanded} were")
    print(f"  command latency at the device: p50 {_us(s.latency_us_p50)},"
          f" p99 {_us(s.latency_us_p99)}; host receive->send p50 {_us(s.host_us_p50)},"
          f" p99 {_us(s.host_us_p99)}")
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
    if s.recorder_failure:
        print(f"  RECORDING FAILED: {s.recorder_failure}")
    if s.log:
        print(f"  session log: {s.log}")
