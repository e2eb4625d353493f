"""A program on a real terminal (a pty) that a test or a benchmark types into, as a user.

The console (``fourphase run`` in a terminal, ``fourphase io``) only appears when its
standard input and output are a terminal; :class:`Terminal` gives a child process one (a
pty of a given size), writes keys to it and reads back the screen's text.
"""

from __future__ import annotations

import fcntl
import os
import re
import select
import struct
import subprocess
import termios
import time
from pathlib import Path

__all__ = ["Terminal"]

#: Terminal control sequences, stripped from what the screen shows.
ANSI = re.compile(r"\x1b\[[0-9;?<>=]*[a-zA-Z~]|\x1b[()][0-9A-B]|\x1b[>=]")


def _take_as_controlling_terminal() -> None:
    fcntl.ioctl(0, termios.TIOCSCTTY, 0)


class Terminal:
    """``argv`` started on a new pty of ``rows`` x ``cols``, in its own session; with
    ``controlling``, the pty is that session's controlling terminal (as a terminal
    window's is: its hang-up sends SIGHUP)."""

    def __init__(self, argv: list[str], cwd: str | Path, *, rows: int = 45,
                 cols: int = 130, controlling: bool = False) -> None:
        self.master, slave = os.openpty()
        fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", rows, cols, 0, 0))
        env = dict(os.environ, TERM="xterm-256color", COLUMNS=str(cols), LINES=str(rows))
        self.proc = subprocess.Popen(
            argv, stdin=slave, stdout=slave, stderr=slave, env=env, cwd=cwd,
            start_new_session=True,
            preexec_fn=_take_as_controlling_terminal if controlling else None)
        os.close(slave)
        self.out = bytearray()
        self.closed = False  #: the master was closed (:meth:`hang_up`)

    def hang_up(self) -> None:
        """Close the terminal (its window, the connection to it): the pty's master goes."""
        if not self.closed:
            self.closed = True
            os.close(self.master)

    def pump(self, seconds: float) -> None:
        """Read what the program draws for ``seconds``."""
        end = time.monotonic() + seconds
        if self.closed:
            time.sleep(seconds)
            return
        while True:
            left = end - time.monotonic()
            ready, _, _ = select.select([self.master], [], [], max(0.0, min(0.02, left)))
            if ready:
                try:
                    self.out += os.read(self.master, 65536)
                except OSError:
                    return
            if left <= 0:
                return

    @property
    def text(self) -> str:
        """Everything drawn so far, without control sequences."""
        return ANSI.sub("", self.out.decode(errors="replace"))

    def wait_for(self, needle: str, timeout: float = 15.0) -> None:
        """Wait until ``needle`` has been drawn; raises ``AssertionError`` after ``timeout``."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self.pump(0.05)
            if needle in self.text:
                return
        raise AssertionError(f"{needle!r} never appeared on the terminal:\n{self.text[-2000:]}")

    def type(self, keys: bytes) -> None:
        os.write(self.master, keys)

    def finish(self, timeout: float = 20.0) -> int:
        """Wait for the program to end (reading its screen meanwhile); its exit code."""
        end = time.monotonic() + timeout
        while self.proc.poll() is None and time.monotonic() < end:
            self.pump(0.05)
        self.pump(0.2)
        code = self.proc.wait(5)
        self.hang_up()
        return code
