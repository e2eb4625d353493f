"""``fourphase device serve``: the Python virtual device on a real pty, for any serial program.

The first line printed is the pty path (``/dev/pts/N``); open it with the gateway
(``fourphase run --port /dev/pts/N``), pyserial, or a terminal program.  Runs until
interrupted (or for ``--duration`` seconds).

``--link PATH`` also makes ``PATH`` a symlink to the pty (replacing an old link, never a
file), as udev's ``/dev/serial/by-id/...`` names a USB board: a device served again after
a restart is found at the same path, so a gateway's reconnect reaches it.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

from gateway.cli_run import seed_arg
from hil.exceptions import HilError
from hil.plant import HeldPlant, Plant
from hil.virtual_device import VirtualDevice


def register(sub: Any) -> None:
    p = sub.add_parser("device", help="serve the Python virtual device on a pty",
                       description=__doc__)
    dsub = p.add_subparsers(dest="device_command", metavar="ACTION", required=True)
    s = dsub.add_parser("serve", help="serve the virtual device on a new pty pair")
    s.add_argument("--plant", choices=("robot", "stand", "held"), default="robot",
                   help="what stands behind it: the kinematic robot model, the robot lifted "
                        "on a bench stand (free cylinders), or held inputs")
    s.add_argument("--terrain", default="flat", help="terrain for the robot model")
    s.add_argument("--seed", type=seed_arg, default=1,
                   help="seed of the robot model or the stand (an integer >= 0; default 1)")
    s.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    s.add_argument("--can", default=None, metavar="URL",
                   help="serve on a CAN bus instead of a pty: can://INTERFACE/CHANNEL?node=1")
    s.add_argument("--link", type=Path, default=None, metavar="PATH",
                   help="also make PATH a symlink to the pty (a stable name across restarts)")
    s.add_argument("--max-rate", type=int, default=None, metavar="HZ",
                   help="the highest sample rate the device accepts (default 500)")
    s.set_defaults(func=serve)


def serve(args: argparse.Namespace) -> int:
    plant: Plant
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        print(f"fourphase device serve: --duration must be a finite number > 0, got "
              f"{args.duration:g}", file=sys.stderr)
        return 2
    if args.plant == "held":
        plant = HeldPlant()
    elif args.plant == "stand":
        from hil.stand import StandPlant

        plant = StandPlant(seed=args.seed)
    else:
        from hil.model.robot import RobotModel

        try:
            plant = RobotModel(terrain=args.terrain, seed=args.seed)
        except (HilError, ValueError) as exc:
            print(f"fourphase device serve: {exc}", file=sys.stderr)
            return 2
    if args.max_rate is not None and not 1 <= args.max_rate <= 10_000:
        print("fourphase device serve: --max-rate must be within 1..10000 Hz", file=sys.stderr)
        return 2
    device = VirtualDevice(plant)
    if args.max_rate is not None:
        device.core.max_rate_hz = args.max_rate
    if args.link is not None and args.can:
        print("fourphase device serve: --link names a pty; it has no effect with --can",
              file=sys.stderr)
        return 2
    if args.can:
        from gateway.exceptions import LinkError

        try:
            device.serve_can(args.can)
        except LinkError as exc:
            print(f"fourphase device serve: {exc}", file=sys.stderr)
            return 2
        path = args.can
    else:
        try:
            path = device.serve_pty(link=args.link)
        except OSError as exc:
            print(f"fourphase device serve: cannot make {args.link} point at the pty: "
                  f"{exc.strerror or exc}", file=sys.stderr)
            return 2
    print(path, flush=True)
    print(f"virtual device ({args.plant}) serving on {path}; Ctrl-C to stop", file=sys.stderr,
          flush=True)
    try:
        end = None if args.duration is None else time.monotonic() + args.duration
        while end is None or time.monotonic() < end:
            time.sleep(0.1)
    except KeyboardInterrupt:
        pass
    finally:
        if args.link is not None and not args.can:
            with contextlib.suppress(OSError):
                if os.readlink(args.link) == path:
                    args.link.unlink()
        device.close()
    return 0
