"""The ``fourphase`` command line.

Subcommands are plugins: each entry point in the ``fourphase.commands`` group is a
``register(subparsers) -> None`` callable that adds one sub-parser whose ``func``
default runs it and returns the exit code.  That keeps the layering rule (gateway
imports only firmware_proto) while ``hil`` and ``replay`` add ``sim``, ``firmware``,
``replay`` and so on.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from importlib.metadata import entry_points
from typing import Any

Register = Callable[[Any], None]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fourphase",
        description="Drive the pneumatic four-legged walking robot (Peng 2006) from a laptop.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for ep in sorted(entry_points(group="fourphase.commands"), key=lambda e: e.name):
        try:
            register: Register = ep.load()
        except ImportError as exc:  # one broken plugin must not take the others with it
            print(f"fourphase: the {ep.name!r} command is unavailable: {exc}", file=sys.stderr)
            continue
        register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    func = getattr(args, "func", None)
    if func is None:
        parser.print_help()
        return 2
    try:
        return int(func(args))
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
