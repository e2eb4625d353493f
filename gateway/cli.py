"""The ``fourphase`` command line.

Subcommands are plugins: each entry point in the ``fourphase.commands`` group is a
``register(subparsers) -> None`` callable that adds one sub-parser whose ``func``
default runs it and returns the exit code.  That keeps the layering rule (gateway
imports only firmware_proto) while ``hil`` and ``replay`` add ``sim``, ``firmware``,
``replay`` and so on.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import os
import sys
from collections.abc import Callable, Sequence
from importlib.metadata import entry_points
from typing import Any, TextIO

Register = Callable[[Any], None]


class QuietWhenGone:
    """stdout that falls silent when its reader goes away (``fourphase run | head``, or the
    terminal window closed: a hung-up terminal fails every write with EIO).

    What a command prints is for a person; the session log has it all.  A closed pipe must
    not end a session, let alone as an internal error that e-stops the robot, nor turn its
    exit code into a traceback's: the first write that finds the reader gone points stdout
    at ``/dev/null`` and the command goes on to its normal end.
    """

    def __init__(self, stream: TextIO) -> None:
        self._stream = stream
        self.gone = False

    def write(self, text: str) -> int:
        if not self.gone:
            try:
                self._stream.write(text)
            except OSError as exc:
                self._gone_or_raise(exc)
        return len(text)

    def flush(self) -> None:
        if not self.gone:
            try:
                self._stream.flush()
            except OSError as exc:
                self._gone_or_raise(exc)

    def _gone_or_raise(self, exc: OSError) -> None:
        if exc.errno not in (errno.EPIPE, errno.EIO):
            raise exc
        self._silence()

    def _silence(self) -> None:
        self.gone = True
        with contextlib.suppress(OSError, ValueError):  # no file descriptor: just drop
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, self._stream.fileno())  # what is still buffered goes nowhere
            os.close(devnull)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._stream, name)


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
    out = QuietWhenGone(sys.stdout)
    try:
        with contextlib.redirect_stdout(out):
            return int(func(args))
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
