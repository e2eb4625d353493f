"""``fourphase sim``: walk the simulated robot in process and print the summary.

``fourphase sim [--terrain T] [--duration S] [--wci MS | --learn] [--seed N]
[--trace-lambda L] [--refine] [--log FILE.mcap] [--realtime] [--diagnose]``

``--log`` records the session (STATE, CMD and observation per tick, the run's summary)
with :class:`gateway.recorder.SessionRecorder`; ``--realtime`` paces the loop to the
wall clock (for watching it live); otherwise it runs as fast as it can.  ``--diagnose``
adds :mod:`hil.diagnostics`'s report (swing stability margins, what closed the tilt
switches, unfinished swings, stance-foot slide) after the summary.  With ``--learn``
and no ``--duration``, it runs the thesis's 2000 learning steps; ``--trace-lambda L``
learns by Sarsa(λ) and ``--refine`` refines the action grid coarse to fine (both imply
``--learn``; they set ``learner.trace_lambda`` / ``learner.refine`` of the robot
description, ``docs/controller.md``).  While recording, a SIGINT, SIGTERM or SIGHUP ends
the run and finishes the file (its summary and index) before exiting with 128 + N.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import sys
import time
from typing import Any

from firmware_proto.messages import DeviceState, State, StateFlags
from gateway.cli_run import float_arg, integer_arg, seed_arg
from gateway.controller import StepResult
from gateway.exceptions import GatewayError
from gateway.robot import load_robot
from gateway.schemas import JsonEncoder
from gateway.signals import StopSignals
from hil.closed_loop import MAX_DURATION_S, SimState, run
from hil.exceptions import HilError
from hil.model.robot import RobotModel
from hil.terrain import parse_terrain

__all__ = ["main", "register"]


def register(subparsers: Any) -> None:
    """Add the ``sim`` sub-command to the ``fourphase`` parser."""
    p = subparsers.add_parser(
        "sim",
        help="walk the simulated robot (kinematic stub) in process",
        description="Walk the kinematic stub of the thesis robot under the controller.",
    )
    p.add_argument(
        "--terrain",
        default="flat",
        help="flat | incline | decline | uneven | slope:DEG | obstacles:MM (default flat)",
    )
    p.add_argument("--duration", type=_duration, default=None, metavar="S",
                   help="robot seconds to walk (default 60; with --learn: 2000 learning steps)")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--wci", type=integer_arg, default=None, metavar="MS",
                      help="fixed walking cycle interval in ms, within one control tick (5 ms) "
                           "..60000 (default: the robot's, 500)")
    mode.add_argument("--learn", action="store_true", help="let the Sarsa learner pick the WCI")
    p.add_argument("--seed", type=seed_arg, default=0,
                   help="seed of the model and the learner (an integer >= 0; default 0)")
    p.add_argument("--trace-lambda", type=float, default=None, metavar="L",
                   help="learn by Sarsa(lambda) with this trace decay, 0..1 (implies --learn)")
    p.add_argument("--refine", action="store_true",
                   help="refine the action grid coarse to fine while learning (implies --learn)")
    p.add_argument("--log", default=None, metavar="FILE.mcap", help="record the session")
    p.add_argument("--realtime", action="store_true", help="pace the loop to the wall clock")
    p.add_argument("--diagnose", action="store_true",
                   help="also report what in the model cost walking quality (hil.diagnostics)")
    p.set_defaults(func=main)


def _duration(text: str) -> float:
    """``--duration``, checked before anything (a ``--log`` file) is created."""
    v = float_arg(text)
    if not (math.isfinite(v) and 0 < v <= MAX_DURATION_S):
        raise argparse.ArgumentTypeError(f"must be within (0, {MAX_DURATION_S}] seconds, got "
                                         f"{text}")
    return v


class _Stopped(Exception):
    """A stop signal arrived while recording: end the run and finish the file."""


class _Pacer:
    """Sleeps so that robot time does not run ahead of the wall clock."""

    def __init__(self) -> None:
        self._t0 = time.monotonic()

    def __call__(self, state: SimState, res: StepResult, model: RobotModel) -> None:
        ahead = state.t_us / 1e6 - (time.monotonic() - self._t0)
        if ahead > 0.002:
            time.sleep(ahead)


class _Logger:
    """Writes each tick to a session recorder (MCAP), in robot time.

    The records are encoded by the runner's :class:`~gateway.schemas.JsonEncoder` (the same
    bytes as ``json.dumps`` of ``state_to_json``, ``cmd_to_json`` and the observation's
    ``to_dict``, without a segment: a simulated session has one link), which reuses the
    repeated parts instead of building and dumping a dict per record.
    """

    def __init__(self, recorder: Any) -> None:
        self.rec = recorder
        self.enc = JsonEncoder()

    def __call__(self, state: SimState, res: StepResult, model: RobotModel) -> None:
        ns = state.t_us * 1000
        seq, cmd = state.sample_seq, res.command
        st = State(state.t_us, seq, state.adc, state.di, seq, state.t_us, cmd,
                   DeviceState.ARMED, StateFlags.CMD_APPLIED)
        enc, write = self.enc, self.rec.write
        write("/state", ns, enc.state(st, True, None), ns)
        write("/cmd", ns, enc.cmd(seq, seq, cmd, None), ns)
        write("/observation", ns, enc.observation(res.observation), ns)


def main(args: argparse.Namespace) -> int:
    """Run one simulated session; print its summary.  Returns the exit code."""
    learner: dict[str, object] = {}
    if args.trace_lambda is not None:
        learner["trace_lambda"] = args.trace_lambda
    if args.refine:
        learner["refine"] = True
    if learner:
        if args.wci is not None:
            print("fourphase sim: --trace-lambda and --refine learn the interval: not with --wci",
                  file=sys.stderr)
            return 2
        args.learn = True
    try:
        robot = load_robot()
        if learner:
            robot = robot.replace(learner=learner)
        terrain = parse_terrain(args.terrain, args.seed)
        if args.wci is not None and (problem := robot.wci_problem(args.wci)) is not None:
            raise HilError(f"--wci {args.wci}: {problem}")
    except (HilError, GatewayError) as exc:
        print(f"fourphase sim: {exc}", file=sys.stderr)
        return 2
    duration = args.duration
    cycles = None
    if duration is None:
        if args.learn:
            cycles = robot.learner.steps
        else:
            duration = 60.0
    hooks: list[Any] = []
    recorder = None
    if args.realtime:
        hooks.append(_Pacer())
    diagnostics = None
    if args.diagnose:
        from hil.diagnostics import Diagnostics

        diagnostics = Diagnostics()
        hooks.append(diagnostics)
    if args.log:
        try:
            from gateway.recorder import SessionRecorder

            recorder = SessionRecorder(args.log, {
                "sim": {"terrain": terrain.name, "seed": args.seed, "duration_s": duration,
                        "cycles": cycles, "wci_ms": args.wci, "learn": args.learn},
                "robot": dict(robot.source),
            })
        except GatewayError as exc:
            print(f"fourphase sim: {exc}", file=sys.stderr)
            return 2
        hooks.append(_Logger(recorder))
    signals = StopSignals()
    last_t_us = 0

    def stop_on_signal(state: SimState, res: StepResult, model: RobotModel) -> None:
        nonlocal last_t_us
        last_t_us = state.t_us
        if signals.signal is not None:
            raise _Stopped

    if recorder is not None:  # a signal must not leave the file without its end
        hooks.append(stop_on_signal)

    def on_step(state: SimState, res: StepResult, model: RobotModel) -> None:
        for h in hooks:
            h(state, res, model)

    try:
        with signals if recorder is not None else contextlib.nullcontext():
            result = run(terrain, duration_s=duration, cycles=cycles, wci_ms=args.wci,
                         learn=args.learn, seed=args.seed, robot=robot,
                         on_step=on_step if hooks else None)
    except _Stopped:
        assert recorder is not None and signals.signal is not None
        recorder.close({"stop_reason": signals.text()}, last_t_us * 1000)
        print(f"fourphase sim: {signals.text()} at {last_t_us / 1e6:.1f} s of robot time; "
              f"session written to {args.log}", file=sys.stderr)
        return 128 + signals.signal
    except (HilError, GatewayError) as exc:
        if recorder is not None:
            recorder.close()
        print(f"fourphase sim: {exc}", file=sys.stderr)
        return 2
    if recorder is not None:
        recorder.close({"distance_m": result.distance_m, "speed_m_min": result.speed_m_min,
                        "walking_quality": result.walking_quality, "falls": result.falls,
                        "wci_ms": result.wci_ms, "counts": result.counts()},
                       result.n_ticks * 1_000_000 // robot.tick_hz * 1000)
    print(result.summary())
    if diagnostics is not None:
        print(diagnostics.report(result).format())
    if recorder is not None:
        print(f"session written to {args.log}")
    return 0
