"""The virtual device served on a real pty by another process, opened like any serial port."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import serial

from firmware_proto.messages import State
from gateway.client import DeviceClient
from gateway.link import SerialLink

pytestmark = pytest.mark.hil


@pytest.fixture
def served() -> Iterator[str]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "gateway.cli", "device", "serve", "--plant", "held",
         "--duration", "20"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    path = proc.stdout.readline().strip()
    try:
        yield path
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def test_a_served_pty_is_a_real_serial_port_that_speaks_the_protocol(served: str) -> None:
    assert served.startswith("/dev/pts/")
    port = serial.Serial(served, baudrate=1_000_000, timeout=0.05)
    link = SerialLink(port, served)
    caps = DeviceClient(link).hello(3)
    assert caps.n_valves == 16
    frame, _ = link.wait_for(lambda f: isinstance(f.msg, State), 1.0)
    assert frame is not None
    link.close()


def test_fourphase_run_drives_a_served_pty(served: str, tmp_path: object) -> None:
    out = subprocess.run(
        [sys.executable, "-m", "gateway.cli", "run", "--port", served, "--duration", "1",
         "--log", "none", "--quiet"], capture_output=True, text=True, timeout=60, check=False)
    assert out.returncode == 0, out.stderr
    assert "duration reached" in out.stdout


def test_a_stable_link_follows_the_device_across_a_restart(tmp_path: Path) -> None:
    from hil.plant import HeldPlant
    from hil.virtual_device import VirtualDevice

    link = tmp_path / "robot"
    first = VirtualDevice(HeldPlant())
    old = first.serve_pty(link=link)
    assert os.readlink(link) == old
    first.close()
    second = VirtualDevice(HeldPlant())
    try:
        new = second.serve_pty(link=link)
        assert os.readlink(link) == new, "the link points at the rebooted device's pty"
        assert not list(tmp_path.glob("*.tmp")), "no half-made link left behind"
    finally:
        second.close()


def serve_linked_at(link: Path, duration: str = "5") -> subprocess.CompletedProcess[str]:
    """``fourphase device serve --link LINK`` for up to ``duration`` s, output captured."""
    return subprocess.run(
        [sys.executable, "-m", "gateway.cli", "device", "serve", "--plant", "held",
         "--duration", duration, "--link", str(link)],
        capture_output=True, text=True, timeout=30)


@pytest.mark.parametrize(("make", "why"), [
    (lambda tmp: None, "its folder {folder} does not exist"),
    (lambda tmp: (tmp / "notes").write_text("a file"), "{folder} is not a folder"),
], ids=["no folder", "a file in the way"])
def test_serve_names_the_link_it_could_not_make_not_its_temporary_name_and_exits_2(
    tmp_path: Path, make: Callable[[Path], object], why: str,
) -> None:
    make(tmp_path)
    bad = tmp_path / "notes" / "robot"
    proc = serve_linked_at(bad)
    assert proc.returncode == 2
    assert proc.stderr.strip() == (f"fourphase device serve: cannot make {bad} point at the "
                                   f"pty: " + why.format(folder=bad.parent))


def test_serve_never_replaces_a_file_that_is_not_a_symlink_with_its_link(
    tmp_path: Path,
) -> None:
    notes = tmp_path / "robot.toml"
    notes.write_text("precious")
    proc = serve_linked_at(notes, "1")
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert f"cannot make {notes} point at the pty" in proc.stderr
    assert "not a symlink" in proc.stderr and "Traceback" not in proc.stderr
    assert notes.read_text() == "precious"


@pytest.mark.parametrize("duration", ["0", "-1", "nan", "inf"])
def test_serve_refuses_a_duration_it_could_not_keep(duration: str) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "gateway.cli", "device", "serve", "--plant", "held",
         "--duration", duration],
        capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "--duration must be a finite number > 0" in proc.stderr
    assert proc.stdout == "", "no pty was served"
