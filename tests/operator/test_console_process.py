"""``fourphase run`` and ``fourphase io`` in a real terminal (a pty): the console process."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from firmware_proto.messages import DeviceState
from hil.stand import StandPlant
from hil.terminal import Terminal
from hil.virtual_device import VirtualDevice

from ..realtime import realtime

pytestmark = pytest.mark.hil

FOURPHASE = [sys.executable, "-m", "gateway.cli"]


@realtime
def test_run_in_a_terminal_is_the_operator_console_and_space_is_the_e_stop(
    tmp_path: Path,
) -> None:
    term = Terminal([*FOURPHASE, "run", "--no-rt", "--duration", "60", "--log", "s.mcap"],
                    tmp_path)
    term.wait_for("WALKING")  # the built-in simulated robot arms and walks at once
    term.type(b"s")
    term.wait_for("STANDING")
    term.type(b"w")
    term.pump(0.5)
    term.type(b" ")
    code = term.finish()
    assert code == 5, term.text[-3000:]
    assert "stopped by the operator's e-stop (exit code 5)" in term.text
    assert "safe stop: ESTOP acknowledged" in term.text
    from replay.reader import load_session

    keys = [e["data"]["action"] for _, e in load_session(tmp_path / "s.mcap").topic("/events")
            if e.get("kind") == "key"]
    assert keys == ["stand", "walk", "estop"], "every key press is an event"


@realtime
def test_io_in_a_terminal_returns_a_held_valve_to_safe_when_the_terminal_hangs_up(
    tmp_path: Path,
) -> None:
    dev = VirtualDevice(StandPlant())
    path = dev.serve_pty()
    try:
        term = Terminal([*FOURPHASE, "io", "--port", path], tmp_path)
        term.wait_for("CONFIGURED")
        term.type(b"a")
        term.wait_for("ARMED")
        term.type(b"e")  # channel 0, EXTEND, held ...
        deadline = time.monotonic() + 5
        while not dev.plant.drive[0] and time.monotonic() < deadline:
            term.type(b"e")  # ... the terminal's auto-repeat
            term.pump(0.04)
        assert dev.plant.drive[0] > 0, "the held key drives the channel"
        os.killpg(term.proc.pid, signal.SIGHUP)  # the terminal window is closed
        code = term.finish()
        assert code == 128 + signal.SIGHUP
        assert not any(dev.plant.drive)
        assert dev.core.state == DeviceState.CONFIGURED
    finally:
        dev.close()


def test_io_without_a_terminal_is_refused(tmp_path: Path) -> None:
    proc = subprocess.run([*FOURPHASE, "io", "--port", "hilsim://stand"], capture_output=True,
                          text=True, timeout=30, check=False, stdin=subprocess.DEVNULL)
    assert proc.returncode == 2 and "needs a terminal" in proc.stderr


def _ended_in_the_safe_stop(log: Path) -> dict[str, object]:
    from replay.reader import load_session

    summary: dict[str, object] = load_session(log).topic("/summary")[-1][1]
    assert summary["safe_stop"] == "DISARM acknowledged"
    return summary


@realtime
def test_a_terminal_window_closed_mid_walk_ends_in_the_safe_stop_with_exit_129(
    tmp_path: Path,
) -> None:
    term = Terminal([*FOURPHASE, "run", "--no-rt", "--duration", "60", "--log", "s.mcap"],
                    tmp_path, controlling=True)
    term.wait_for("WALKING")
    term.hang_up()  # SIGHUP; the summary then finds no terminal to print on
    code = term.finish()
    summary = _ended_in_the_safe_stop(tmp_path / "s.mcap")
    assert summary["stop_reason"] == "stopped by SIGHUP"
    assert code == 128 + signal.SIGHUP, "the exit code says so, not a traceback's 1"


@realtime
def test_a_terminal_that_goes_away_without_a_hang_up_signal_still_ends_the_session(
    tmp_path: Path,
) -> None:
    term = Terminal([*FOURPHASE, "run", "--no-rt", "--duration", "60", "--log", "s.mcap"],
                    tmp_path)  # not the controlling terminal: no SIGHUP when it goes
    term.wait_for("WALKING")
    term.hang_up()
    started = time.monotonic()
    code = term.finish(timeout=10)
    assert time.monotonic() - started < 10, "the robot does not walk on unwatched"
    assert code == 1
    summary = _ended_in_the_safe_stop(tmp_path / "s.mcap")
    assert summary["stop_reason"] == "the operator's console went away: stopped safely"
    from replay.rerun import replay_file

    _, report = replay_file(tmp_path / "s.mcap")
    assert report.exact, report.divergences
