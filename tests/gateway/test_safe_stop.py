"""Every way a session ends goes through the safe stop; lost links come back, in one log.

These run the real runner against the Python virtual device over a real pty, served from
this process behind a stable path (as udev names a USB board), so the test can unplug it,
plug a rebooted one in, and look at the device after the session: what state it is in,
what its coils did, what it counted.
"""

from __future__ import annotations

import os
import signal
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

from firmware_proto import encode
from firmware_proto.messages import (
    LOCKED,
    N_VALVES,
    Cmd,
    DeviceState,
    State,
    StateFlags,
    Valve,
    ValveMode,
)
from gateway.controller import Controller
from gateway.exceptions import LinkBusyError, ReconnectGaveUpError
from gateway.link import SerialLink
from gateway.record_worker import BackgroundRecorder
from gateway.recorder import SessionRecorder
from gateway.robot import load_robot
from gateway.runner import GatewayRunner, RunnerConfig
from hil.plant import HeldPlant
from hil.urlhandler.protocol_hilsim import register_device, unregister_device
from hil.virtual_device import VirtualDevice
from replay.reader import load_session
from replay.rerun import rerun

from ..realtime import realtime

# Every case runs a real-time session on this machine: the one re-run policy for wall-clock
# cases applies (tests/realtime.py).
pytestmark = [realtime]

EXTEND_ALL = tuple(Valve(ValveMode.EXTEND, 100) for _ in range(N_VALVES))


class WatchedPlant(HeldPlant):
    """A held plant that remembers every drive the coils ever had."""

    def __init__(self) -> None:
        super().__init__()
        self.drives: set[tuple[float, ...]] = set()

    def advance(self, t_us: int, drive: tuple[float, ...]) -> None:  # type: ignore[override]
        super().advance(t_us, drive)
        self.drives.add(tuple(drive))


class Bench:
    """A virtual device on a real pty, behind ``link`` (a symlink to the pty), that the test
    can unplug (the pty goes away), replace by a rebooted one, and inspect."""

    def __init__(self, link: Path) -> None:
        self.link = link
        self.url = str(link)
        self.plant = WatchedPlant()
        self.device = VirtualDevice(self.plant)
        self.device.serve_pty(link=link)

    def unplug(self) -> None:
        self.device.close()

    def plug_in_a_rebooted_device(self) -> None:
        self.device = VirtualDevice(self.plant, boot_count=self.device.core.boot_count + 1)
        self.device.serve_pty(link=self.link)

    def close(self) -> None:
        self.device.close()


@pytest.fixture
def bench(tmp_path: Path) -> Iterator[Bench]:
    b = Bench(tmp_path / "robot")
    yield b
    b.close()


def later(seconds: float, action: object) -> threading.Timer:
    t = threading.Timer(seconds, action)  # type: ignore[arg-type]
    t.daemon = True
    t.start()
    return t


class FailingController:
    def __init__(self, at: int) -> None:
        self.inner = Controller(load_robot())
        self.n = 0
        self.at = at

    def step(self, state: State):  # type: ignore[no-untyped-def]
        self.n += 1
        if self.n == self.at:
            raise ZeroDivisionError("a bug in the controller")
        return self.inner.step(state)


def test_an_exception_in_the_controller_e_stops_the_device_and_says_so(
    bench: Bench, tmp_path: Path,
) -> None:
    log = tmp_path / "bug.mcap"
    with SerialLink.open(bench.url) as link, SessionRecorder(log) as rec:
        runner = GatewayRunner(link, FailingController(at=50), rec, RunnerConfig(duration_s=5))
        summary = runner.run()
        runner.close_log(str(log))
    assert (summary.outcome, summary.exit_code) == ("internal_error", 4)
    assert "ZeroDivisionError: a bug in the controller" in summary.stop_reason
    assert isinstance(runner.error, ZeroDivisionError)
    assert summary.safe_stop == "ESTOP acknowledged"
    core = bench.device.core
    assert core.state == DeviceState.SAFE and core.latched and core.flag_estop
    assert bench.plant.drive == (0.0,) * N_VALVES
    events = [e for _, e in load_session(log).topic("/events")]
    bug = next(e for e in events if e.get("kind") == "internal_error")
    assert "ZeroDivisionError" in bug["data"]["traceback"]


@pytest.mark.parametrize("background", [False, True], ids=["in-process", "child-process"])
def test_a_full_disk_stops_walking_disarms_and_says_how_much_was_recorded(
    bench: Bench, background: bool,
) -> None:
    rec = (BackgroundRecorder("/dev/full", overwrite=True, flush_every_s=0.2) if background
           else SessionRecorder("/dev/full", overwrite=True, flush_every_s=0.2))
    with SerialLink.open(bench.url) as link:
        runner = GatewayRunner(link, Controller(load_robot()), rec, RunnerConfig(duration_s=10))
        summary = runner.run()
        runner.close_log("/dev/full")
    assert (summary.outcome, summary.exit_code) == ("recorder_failed", 3)
    assert summary.wall_s < 5, "the loop stopped walking when the disk filled"
    assert summary.recorder_failure is not None
    assert "No space left on device" in summary.recorder_failure
    assert "messages" in summary.recorder_failure
    assert summary.safe_stop == "DISARM acknowledged"
    core = bench.device.core
    assert core.state == DeviceState.CONFIGURED and core.counters.wdt_trips == 0


def test_sigterm_in_the_middle_of_a_session_disarms_and_finishes_the_log(
    bench: Bench, tmp_path: Path,
) -> None:
    log = tmp_path / "term.mcap"
    with SerialLink.open(bench.url) as link, SessionRecorder(log) as rec:
        runner = GatewayRunner(link, Controller(load_robot()), rec, RunnerConfig(duration_s=10))
        later(0.8, lambda: os.kill(os.getpid(), signal.SIGTERM))
        summary = runner.run()
        runner.close_log(str(log))
    assert (summary.outcome, summary.exit_code) == ("signal", 128 + signal.SIGTERM)
    assert summary.stop_reason == "stopped by SIGTERM"
    assert summary.safe_stop == "DISARM acknowledged"
    assert bench.device.core.state == DeviceState.CONFIGURED
    assert bench.device.core.counters.wdt_trips == 0
    session = load_session(log)
    assert not session.truncated and session.topic("/summary")
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL, "handlers are put back"


def test_an_unplugged_device_that_comes_back_is_re_armed_only_when_asked_and_logged_once(
    bench: Bench, tmp_path: Path,
) -> None:
    log = tmp_path / "gap.mcap"
    with SerialLink.open(bench.url) as link, SessionRecorder(log) as rec:
        runner = GatewayRunner(link, Controller(load_robot()), rec, RunnerConfig(
            duration_s=3.0, link_loss_s=0.2, reconnect_s=5.0, rearm="auto"))
        later(0.8, bench.unplug)
        later(1.4, bench.plug_in_a_rebooted_device)
        summary = runner.run()
        runner.close_log(str(log))
    assert summary.outcome == "completed", summary.stop_reason
    assert (summary.reconnects, summary.segments) == (1, 2)
    assert 0.3 < summary.link_lost_s < 1.5
    session = load_session(log)
    kinds = [e.get("kind") for _, e in session.topic("/events")]
    assert kinds.index("link_lost") < kinds.index("reconnected")
    assert kinds.count("armed") == 2 and "device_reset" in kinds
    segments = {s.get("segment") for s in session.states}
    assert segments == {0, 1}
    handshakes = [e for _, e in session.topic("/events") if e.get("kind") == "handshake"]
    ids = [h["data"]["session"] for h in handshakes]
    assert len(ids) == 2 and ids[0] != ids[1] and all(1 <= i <= 0xFFFF for i in ids)
    report = rerun(session)
    assert report.exact and report.steps == summary.answered


def test_without_auto_rearm_and_no_operator_a_device_that_comes_back_stays_safe(
    bench: Bench,
) -> None:
    with SerialLink.open(bench.url) as link:
        runner = GatewayRunner(link, Controller(load_robot()), None, RunnerConfig(
            duration_s=5.0, link_loss_s=0.2, reconnect_s=5.0))
        later(0.5, bench.unplug)
        later(0.9, bench.plug_in_a_rebooted_device)
        summary = runner.run()
    assert (summary.outcome, summary.exit_code) == ("fault", 1)
    assert "held SAFE" in summary.stop_reason and "--rearm auto" in summary.stop_reason
    assert bench.device.core.state == DeviceState.CONFIGURED, "never re-armed"


def test_an_operator_re_arms_after_a_reconnect(bench: Bench) -> None:
    with SerialLink.open(bench.url) as link:
        runner = GatewayRunner(link, Controller(load_robot()), None, RunnerConfig(
            duration_s=3.0, link_loss_s=0.2, reconnect_s=5.0, operator=True))
        later(0.5, bench.unplug)
        later(0.8, bench.plug_in_a_rebooted_device)
        answered: list[int] = []
        later(1.6, lambda: answered.append(runner.summary.answered) or runner.request("rearm"))
        summary = runner.run()
    assert summary.outcome == "completed"
    assert summary.reconnects == 1
    assert summary.answered > answered[0] + 100, "walking again after the re-arm"


def test_a_link_that_does_not_come_back_gives_up_with_a_clear_message(bench: Bench) -> None:
    with SerialLink.open(bench.url) as link:
        runner = GatewayRunner(link, Controller(load_robot()), None, RunnerConfig(
            duration_s=10.0, link_loss_s=0.2, reconnect_s=0.8))
        later(0.4, bench.unplug)
        summary = runner.run()
    assert isinstance(runner.error, ReconnectGaveUpError)
    assert (summary.outcome, summary.exit_code) == ("fault", 1)
    assert "not back after 0.8 s" in summary.stop_reason
    assert summary.wall_s < 3


def test_frames_of_another_session_drive_nothing_and_are_not_answered(bench: Bench) -> None:
    dev = bench.device

    def intrude() -> None:
        stranger = dev.core.session ^ 0x5555
        # a stale writer that ignores the port's lock: its CMD, far "newer", asks for every
        # valve open
        fd = os.open(os.readlink(bench.link), os.O_WRONLY | os.O_NOCTTY)
        try:
            os.write(fd, b"\x00" + encode(Cmd(0, EXTEND_ALL), stranger, 0x7000))
        finally:
            os.close(fd)
        # a STATE of another session arriving at the host
        fake = State(1, 99999, (1023,) * 16, 0xFFF, 0, 0, LOCKED, DeviceState.ARMED,
                     StateFlags.NONE)
        assert dev._pty_master is not None
        os.write(dev._pty_master, encode(fake, stranger, 1))

    with SerialLink.open(bench.url) as link:
        runner = GatewayRunner(link, Controller(load_robot()), None, RunnerConfig(duration_s=1.5))
        later(0.6, intrude)
        summary = runner.run()
    assert summary.outcome == "completed"
    assert summary.foreign_frames == 1
    assert summary.device_counters["rejected_cmds"] >= 1
    assert (1.0,) * N_VALVES not in bench.plant.drives, "the stranger's CMD drove nothing"


def test_the_operators_stand_walk_quit_and_e_stop(bench: Bench) -> None:
    with SerialLink.open(bench.url) as link:
        runner = GatewayRunner(link, Controller(load_robot()), None, RunnerConfig(
            duration_s=None, operator=True))
        later(0.3, lambda: runner.request("stand"))
        later(0.8, lambda: runner.request("walk"))
        later(1.2, runner.estop)
        summary = runner.run()
    assert (summary.outcome, summary.exit_code) == ("estop", 5)
    assert 50 < summary.standing < 150
    assert summary.safe_stop == "ESTOP acknowledged"
    assert bench.device.core.flag_estop and bench.device.core.latched


def test_quit_by_the_operator_is_a_normal_end(bench: Bench) -> None:
    with SerialLink.open(bench.url) as link:
        runner = GatewayRunner(link, Controller(load_robot()), None, RunnerConfig(
            duration_s=None, operator=True))
        later(0.4, lambda: runner.request("quit"))
        summary = runner.run()
    assert (summary.outcome, summary.stop_reason) == ("completed", "quit by the operator")
    assert bench.device.core.state == DeviceState.CONFIGURED


def test_a_second_writer_cannot_open_a_port_the_gateway_holds(tmp_path: Path) -> None:
    dev = VirtualDevice(HeldPlant())
    path = dev.serve_pty()
    try:
        with SerialLink.open(path), pytest.raises(
                LinkBusyError, match=f"{path} is in use by another program"):
            SerialLink.open(path)
        with SerialLink.open(path):  # released when the first closed it
            pass
    finally:
        dev.close()


def test_a_registered_virtual_device_takes_one_port_at_a_time() -> None:
    dev = VirtualDevice(HeldPlant())
    url = register_device("one-port-at-a-time", dev)
    try:
        with SerialLink.open(url), pytest.raises(LinkBusyError, match="in use"):
            SerialLink.open(url)
    finally:
        unregister_device("one-port-at-a-time")
        dev.close()


def test_every_session_id_is_fresh_and_valid() -> None:
    ids = set()
    for _ in range(20):
        runner = GatewayRunner.__new__(GatewayRunner)
        runner.config = RunnerConfig()
        runner._session_ids = []
        ids.add(runner._new_session_id(first=True))
    assert len(ids) > 15 and all(1 <= i <= 0xFFFF for i in ids)


def test_the_device_clock_offset_and_drift_are_on_timing(bench: Bench, tmp_path: Path) -> None:
    log = tmp_path / "clock.mcap"
    with SerialLink.open(bench.url) as link, SessionRecorder(log) as rec:
        runner = GatewayRunner(link, Controller(load_robot()), rec, RunnerConfig(duration_s=2.5))
        runner.run()
        runner.close_log(str(log))
    timing = [t for _, t in load_session(log).topic("/timing")]
    late = timing[-1]
    assert late["clock_offset_us"] is not None and late["clock_drift_ppm"] is not None
    # the virtual device's clock is the host's monotonic clock: no drift to speak of
    assert abs(late["clock_drift_ppm"]) < 200


class BuggyRecorder(SessionRecorder):
    """A recorder with a bug (not an I/O error): it raises a TypeError at its 200th write."""

    def __init__(self, path: Path) -> None:
        super().__init__(path)
        self.n = 0

    def write(self, *args: object, **kw: object) -> None:  # type: ignore[override]
        self.n += 1
        if self.n == 200:
            raise TypeError("a bug in the recorder")
        super().write(*args, **kw)  # type: ignore[arg-type]


def test_an_exception_in_the_recorder_e_stops_the_device_and_keeps_the_log_readable(
    bench: Bench, tmp_path: Path,
) -> None:
    log = tmp_path / "buggy.mcap"
    rec = BuggyRecorder(log)
    with SerialLink.open(bench.url) as link:
        runner = GatewayRunner(link, Controller(load_robot()), rec, RunnerConfig(duration_s=5))
        summary = runner.run()
        runner.close_log(str(log))
    assert (summary.outcome, summary.exit_code) == ("internal_error", 4)
    assert "TypeError: a bug in the recorder" in summary.stop_reason
    assert summary.safe_stop == "ESTOP acknowledged"
    assert bench.device.core.flag_estop and bench.device.core.latched
    assert load_session(log).topic("/summary"), "the file was still finished"
