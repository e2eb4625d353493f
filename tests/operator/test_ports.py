"""``fourphase ports``: real pyserial listings, real ptys, a real gateway holding a port."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from firmware_proto.messages import DeviceState
from gateway.cli import main
from gateway.cli_ports import PortInfo, serial_report
from hil.plant import HeldPlant
from hil.virtual_device import VirtualDevice

FOURPHASE = [sys.executable, "-m", "gateway.cli"]


def ports(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main(["ports", *argv])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture
def device() -> Iterator[tuple[str, VirtualDevice]]:
    dev = VirtualDevice(HeldPlant())
    path = dev.serve_pty()
    yield path, dev
    dev.close()


def _can_unshare() -> bool:
    if os.geteuid() != 0 or shutil.which("unshare") is None:
        return False
    probe = subprocess.run(["unshare", "--mount", "--propagation", "private", "true"],
                           capture_output=True, check=False)
    return probe.returncode == 0


@pytest.mark.skipif(not _can_unshare(), reason="needs root and unshare (a mount namespace)")
def test_with_no_serial_ports_at_all_it_says_so_clearly() -> None:
    # A real run of the command where /dev is an empty tmpfs (a private mount namespace):
    # pyserial's list_ports finds nothing there, as on a laptop with nothing plugged in.
    script = ("mount -t tmpfs none /dev && exec " + " ".join(FOURPHASE)
              + " ports --probe --can-wait 0.5")
    r = subprocess.run(["unshare", "--mount", "--propagation", "private", "sh", "-c", script],
                       capture_output=True, text=True, timeout=60, check=False)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "serial ports: no serial ports found" in r.stdout
    assert "nothing to probe" in r.stdout
    assert "CAN interfaces (python-can):" in r.stdout
    assert "Traceback" not in r.stderr


def test_this_machines_ports_are_listed_and_only_a_mega_2560_is_marked(
        capsys: pytest.CaptureFixture[str]) -> None:
    from serial.tools import list_ports

    code, out, err = ports(["--no-can"], capsys)
    assert code == 0, out + err
    assert out.startswith("serial ports:")
    real = list_ports.comports()
    for p in real:
        assert p.device in out
    if not any(p.vid is not None for p in real):
        assert "no USB serial ports found" in out
    assert ("likely the robot" in out) == any(
        p.vid is not None and PortInfo(p.device, "", p.vid, p.pid).robot for p in real)
    # what marks a board: its USB id, as `fourphase run --port auto` picks it
    mega = PortInfo("/dev/ttyACM0", "Arduino Mega 2560", 0x2341, 0x0042)
    ftdi = PortInfo("/dev/ttyUSB0", "FT232R USB UART", 0x0403, 0x6001)
    lines = serial_report([ftdi, mega])
    assert lines[1] == "  /dev/ttyUSB0  FT232R USB UART  USB 0403:6001"
    assert "likely the robot" in lines[2] and "/dev/ttyACM0" in lines[2]
    assert serial_report([])[0].startswith("serial ports: no serial ports found")


def test_a_pty_named_explicitly_is_probed_and_the_probe_takes_nothing_from_the_device(
        device: tuple[str, VirtualDevice], capsys: pytest.CaptureFixture[str]) -> None:
    path, dev = device
    code, out, err = ports(["--probe", "--no-can", path], capsys)
    assert code == 0, out + err
    line = next(ln for ln in out.splitlines() if ln.strip().startswith(f"{path}:"))
    assert "a fourphase device: answered PING, round trip" in line
    rtt_ms = float(line.split("round trip ")[1].split(" ms")[0])
    assert 0 < rtt_ms < 500
    # PING took nothing: no session was opened, nothing armed, outputs safe
    assert dev.core.session == 0 and dev.core.state == DeviceState.SAFE
    assert dev.core.counters.frames_rx >= 1


def test_a_port_that_is_not_a_fourphase_device_is_reported_silent(
        capsys: pytest.CaptureFixture[str]) -> None:
    master, slave = os.openpty()
    try:
        path = os.ttyname(slave)
        code, out, _ = ports(["--probe", "--no-can", "--timeout", "0.5", path], capsys)
    finally:
        os.close(master)
        os.close(slave)
    assert code == 0
    assert f"{path}: no fourphase answer within 0.5 s" in out


@pytest.mark.hil
def test_a_pty_a_running_gateway_holds_is_reported_in_use_and_left_alone(
        device: tuple[str, VirtualDevice], tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    path, dev = device
    gw = subprocess.Popen([*FOURPHASE, "run", "--no-rt", "--quiet", "--port", path,
                           "--duration", "4", "--log", "none"], cwd=tmp_path,
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 20
        while dev.core.state != DeviceState.ARMED:  # the gateway has the device
            assert time.monotonic() < deadline and gw.poll() is None, "gateway did not arm"
            time.sleep(0.05)
        answered = dev.core.counters.frames_rx
        code, out, err = ports(["--probe", "--no-can", path], capsys)
        assert code == 0, out + err
        assert f"{path}: in use by another program" in out and "not probed" in out
        time.sleep(0.3)
        assert dev.core.state == DeviceState.ARMED  # the session was not disturbed
        assert dev.core.counters.frames_rx > answered
    finally:
        out, err = gw.communicate(timeout=60)
    assert gw.returncode == 0, out + err
    assert "foreign" not in out


def test_a_path_that_does_not_exist_is_refused_with_exit_2(
        capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = ports(["--no-can", "/dev/ttyNOPE9"], capsys)
    assert code == 2 and "/dev/ttyNOPE9: no such port" in out
    assert "fourphase ports: /dev/ttyNOPE9: no such port (no such file)" in err
    assert "Traceback" not in err
    code, _, err = ports(["--probe", "--no-can", "socket://127.0.0.1:1"], capsys)
    assert code == 0  # a URL is tried: it says why it could not be opened
    code, _, err = ports(["--timeout", "nan"], capsys)
    assert code == 2 and "--timeout must be within" in err


def test_can_interfaces_are_listed_as_run_urls_within_the_wait(
        capsys: pytest.CaptureFixture[str]) -> None:
    t = time.monotonic()
    code, out, err = ports(["--can-wait", "0.5"], capsys)
    took = time.monotonic() - t
    assert code == 0, out + err
    assert took < 5, took
    can_part = out.split("CAN interfaces (python-can):")[1]
    # udp_multicast needs only a socket API with CMSG_SPACE (Linux): always there
    assert "can://udp_multicast/239.74.163.2?node=1" in can_part
    assert "socketcand" in can_part  # said to be left out, and why
    assert "Kvaser" not in out + err  # the vendor backends' import noise is kept quiet
