"""A long replay shows its progress on a terminal, and only there; progress changes nothing."""

from __future__ import annotations

import fcntl
import os
import pty
import select
import struct
import subprocess
import sys
import termios
from pathlib import Path

import pytest

from gateway.cli import main as fourphase
from replay.reader import load_session
from replay.rerun import PROGRESS_EVERY, rerun

from .sessions import SIMS


def test_the_re_run_reports_its_progress_in_order_and_the_same_result() -> None:
    session = load_session(SIMS[0])
    calls: list[tuple[int, int]] = []
    with_bar = rerun(session, progress=lambda done, total: calls.append((done, total)))
    without = rerun(session)
    n = with_bar.batches
    assert calls[0] == (0, n) and calls[-1] == (n, n)
    assert [d for d, _ in calls] == sorted(d for d, _ in calls)
    assert len(calls) == (n - 1) // PROGRESS_EVERY + 2
    assert (with_bar.steps, with_bar.counts) == (without.steps, without.counts)


@pytest.fixture(scope="module")
def long_session(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("long") / "sim-120.mcap"
    assert fourphase(["sim", "--duration", "120", "--seed", "1", "--log", str(path)]) == 0
    return path


def replay_on_a_terminal(path: Path, *extra: str) -> tuple[int, str]:
    """``fourphase replay PATH`` with stderr on a pty: its exit code and what the pty got."""
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 80, 0, 0))  # 80 x 24
    proc = subprocess.Popen([sys.executable, "-m", "gateway.cli", "replay", str(path),
                             "--jobs", "1", *extra], stdout=subprocess.DEVNULL, stderr=slave)
    os.close(slave)
    got = b""
    while True:
        ready, _, _ = select.select([master], [], [], 60)
        if not ready:
            break
        try:
            chunk = os.read(master, 4096)
        except OSError:  # EIO: the child closed its end
            break
        if not chunk:
            break
        got += chunk
    os.close(master)
    return proc.wait(timeout=60), got.decode(errors="replace")


def test_a_long_replay_on_a_terminal_shows_a_progress_bar(long_session: Path) -> None:
    code, err = replay_on_a_terminal(long_session)
    assert code == 0, err
    # (tqdm draws at most ten times a second, and clears the bar at the end: any frame will do)
    assert "re-run:" in err and "/24000 [" in err and "batch/s" in err, err


def test_no_progress_and_a_pipe_show_none(long_session: Path) -> None:
    code, err = replay_on_a_terminal(long_session, "--no-progress")
    assert code == 0 and "re-run" not in err
    piped = subprocess.run([sys.executable, "-m", "gateway.cli", "replay", str(long_session),
                            "--jobs", "1"], capture_output=True, text=True, timeout=120,
                           check=False)
    assert piped.returncode == 0 and "re-run:" in piped.stdout and piped.stderr == ""
