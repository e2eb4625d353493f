"""``fourphase run`` as a user runs it, in its own process, against devices over real ptys.

Signals, a killed and restarted device process, a frozen one, a second gateway on the same
port, a disk that fills up (a real ENOSPC from a small tmpfs), the firmware in simavr.
After each, the test looks at the device and at the session file.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from mcap.reader import make_reader

from firmware_proto.messages import DeviceState, State, StateFlags
from gateway.link import SerialLink
from hil.plant import HeldPlant
from hil.virtual_device import VirtualDevice
from replay.reader import load_session
from replay.rerun import rerun

from ..realtime import realtime
from ..simavr_tools import needs_simavr

pytestmark = pytest.mark.hil

FOURPHASE = [sys.executable, "-m", "gateway.cli"]


def gateway(*args: str, cwd: Path | None = None) -> subprocess.Popen[str]:
    return subprocess.Popen([*FOURPHASE, "run", "--no-rt", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=cwd)


def finish(proc: subprocess.Popen[str], timeout: float = 60) -> tuple[int, str, str]:
    out, err = proc.communicate(timeout=timeout)
    return proc.returncode, out, err


def wait_for(predicate: object, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():  # type: ignore[operator]
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture
def pty_device() -> Iterator[tuple[str, VirtualDevice]]:
    dev = VirtualDevice(HeldPlant())
    path = dev.serve_pty()
    yield path, dev
    dev.close()


class DeviceProcess:
    """``fourphase device serve --link PATH`` in its own process: killable, freezable."""

    def __init__(self, link: Path) -> None:
        self.link = link
        self.proc: subprocess.Popen[str] | None = None

    def start(self) -> str:
        self.proc = subprocess.Popen([*FOURPHASE, "device", "serve", "--plant", "robot",
                                      "--link", str(self.link)], stdout=subprocess.PIPE,
                                     stderr=subprocess.DEVNULL, text=True)
        assert self.proc.stdout is not None
        return self.proc.stdout.readline().strip()

    def signal(self, sig: int) -> None:
        assert self.proc is not None
        self.proc.send_signal(sig)

    def kill(self) -> None:
        assert self.proc is not None
        self.proc.kill()
        self.proc.wait(10)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                self.proc.send_signal(signal.SIGCONT)
            self.proc.kill()
            self.proc.wait(10)


@pytest.fixture
def device_process(tmp_path: Path) -> Iterator[DeviceProcess]:
    d = DeviceProcess(tmp_path / "robot")
    yield d
    d.stop()


def armed(dev: VirtualDevice) -> bool:
    return dev.core.state in (DeviceState.ARMED, DeviceState.STALE)


@realtime
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP, signal.SIGINT],
                         ids=lambda s: signal.Signals(s).name)
def test_a_signal_mid_run_disarms_the_device_and_leaves_an_indexed_log(
    pty_device: tuple[str, VirtualDevice], tmp_path: Path, sig: int,
) -> None:
    path, dev = pty_device
    log = tmp_path / "s.mcap"
    proc = gateway("--port", path, "--duration", "60", "--log", str(log), "--quiet")
    wait_for(lambda: armed(dev), 20, "the gateway to arm the device")
    time.sleep(1.0)
    proc.send_signal(sig)
    code, out, err = finish(proc)
    name = signal.Signals(sig).name
    assert code == 128 + sig, out + err
    assert f"stopped by {name}" in out and "safe stop: DISARM acknowledged" in out
    assert dev.core.state == DeviceState.CONFIGURED and dev.core.counters.wdt_trips == 0
    with open(log, "rb") as f:
        assert make_reader(f).get_summary() is not None, "the file has its index"
    session = load_session(log)
    (_, summary), = session.topic("/summary")
    assert summary["outcome"] == "signal" and summary["exit_code"] == 128 + sig
    assert rerun(session).exact


@realtime
def test_a_device_process_killed_and_restarted_is_reconnected_into_the_same_log(
    device_process: DeviceProcess, tmp_path: Path,
) -> None:
    device_process.start()
    log = tmp_path / "gap.mcap"
    proc = gateway("--port", str(device_process.link), "--rearm", "auto", "--reconnect", "20",
                   "--link-loss", "0.3", "--duration", "9", "--log", str(log), "--quiet")
    time.sleep(3.0)
    device_process.kill()
    time.sleep(1.0)
    device_process.start()
    code, out, err = finish(proc)
    assert code == 0, out + err
    assert "link lost and back 1 time(s)" in out
    session = load_session(log)
    kinds = [e.get("kind") for _, e in session.topic("/events")]
    assert "link_lost" in kinds and "reconnected" in kinds and kinds.count("armed") == 2
    assert {s["segment"] for s in session.states} == {0, 1}
    report = rerun(session)
    assert report.exact, report


@realtime
def test_a_frozen_device_is_given_up_on_and_reconnected_when_it_thaws(
    device_process: DeviceProcess, tmp_path: Path,
) -> None:
    device_process.start()
    proc = gateway("--port", str(device_process.link), "--rearm", "auto", "--reconnect", "20",
                   "--link-loss", "0.3", "--duration", "8", "--log", "none", "--quiet")
    time.sleep(2.5)
    device_process.signal(signal.SIGSTOP)
    time.sleep(1.5)
    device_process.signal(signal.SIGCONT)
    code, out, err = finish(proc)
    assert code == 0, out + err
    assert "link lost and back" in out


@realtime
def test_without_rearm_auto_a_restarted_device_is_held_safe_and_the_run_ends(
    device_process: DeviceProcess, tmp_path: Path,
) -> None:
    device_process.start()
    proc = gateway("--port", str(device_process.link), "--reconnect", "20", "--link-loss",
                   "0.3", "--duration", "20", "--log", "none", "--quiet")
    time.sleep(2.5)
    device_process.kill()
    device_process.start()
    code, out, err = finish(proc)
    assert code == 1, out + err
    assert "held SAFE" in out
    with SerialLink.open(str(device_process.link)) as link:
        frame, _ = link.wait_for(lambda f: isinstance(f.msg, State), 2.0)
    assert frame is not None and isinstance(frame.msg, State)
    assert frame.msg.state == DeviceState.CONFIGURED, "configured, never armed"


@realtime
def test_a_second_gateway_on_the_same_port_is_refused_and_the_first_runs_on(
    pty_device: tuple[str, VirtualDevice],
) -> None:
    path, dev = pty_device
    first = gateway("--port", path, "--duration", "5", "--log", "none", "--quiet")
    wait_for(lambda: armed(dev), 20, "the first gateway to arm the device")
    second = gateway("--port", path, "--duration", "2", "--log", "none", "--quiet")
    code2, out2, err2 = finish(second, 20)
    assert code2 == 2, out2 + err2
    assert f"{path} is in use by another program" in err2
    assert "Traceback" not in err2
    code1, out1, err1 = finish(first)
    assert code1 == 0, out1 + err1
    assert "link lost" not in out1
    m = re.search(r"samples (\d+), answered (\d+)", out1)
    assert m is not None and int(m[2]) >= 0.95 * int(m[1]), out1


def _tmpfs_works() -> bool:
    if shutil.which("unshare") is None or os.geteuid() != 0:
        return False
    probe = subprocess.run(["unshare", "-m", "sh", "-c",
                            "mount -t tmpfs -o size=64k tmpfs /mnt && umount /mnt"],
                           capture_output=True, check=False)
    return probe.returncode == 0


@realtime
@pytest.mark.skipif(not _tmpfs_works(), reason="needs root and unshare -m to mount a small "
                    "tmpfs (the in-process /dev/full tests still cover the recorder)")
def test_a_disk_that_fills_up_mid_run_stops_walking_disarms_and_keeps_what_fit(
    pty_device: tuple[str, VirtualDevice], tmp_path: Path,
) -> None:
    path, dev = pty_device
    disk, out_dir = tmp_path / "disk", tmp_path / "out"
    disk.mkdir()
    out_dir.mkdir()
    cmd = " ".join([*FOURPHASE, "run", "--no-rt", "--quiet", "--port", path, "--duration", "30",
                    "--log", f"{disk}/s.mcap"])
    script = (f"mount -t tmpfs -o size=160k tmpfs {disk} && {{ {cmd}; rc=$?; "
              f"cp {disk}/s.mcap {out_dir}/; exit $rc; }}")
    proc = subprocess.run(["unshare", "-m", "sh", "-c", script], capture_output=True, text=True,
                          timeout=90, check=False)
    assert proc.returncode == 3, proc.stdout + proc.stderr
    assert "RECORDING FAILED" in proc.stdout and "No space left on device" in proc.stdout
    assert "messages" in proc.stdout and "Traceback" not in proc.stderr
    assert "safe stop: DISARM acknowledged" in proc.stdout
    assert dev.core.state == DeviceState.CONFIGURED and dev.core.counters.wdt_trips == 0
    session = load_session(out_dir / "s.mcap")
    assert session.truncated and len(session.states) > 100, session.problem


@realtime
@needs_simavr
def test_sigterm_to_a_gateway_driving_the_firmware_in_simavr_disarms_it(tmp_path: Path) -> None:
    from hil.simavr import SimavrBoard

    with SimavrBoard() as board:
        proc = gateway("--port", board.url, "--duration", "30", "--log", str(tmp_path / "f.mcap"),
                       "--quiet")
        time.sleep(4.0)
        proc.send_signal(signal.SIGTERM)
        code, out, err = finish(proc)
        assert code == 128 + signal.SIGTERM, out + err
        assert "DISARM acknowledged" in out
        with SerialLink.open(board.url) as link:  # the device streams on in its old session
            frame, _ = link.wait_for(lambda f: isinstance(f.msg, State), 2.0)
        assert frame is not None and isinstance(frame.msg, State)
        assert frame.msg.state == DeviceState.CONFIGURED
        assert StateFlags.WATCHDOG not in frame.msg.flags
