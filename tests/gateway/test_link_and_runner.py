"""Links by URL, the real-time loop's policies, and the session recorder, end to end."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from firmware_proto.messages import Config, State, ValveMode
from gateway.controller import Controller
from gateway.exceptions import LinkClosedError, LinkError, LinkLostError, RecorderError
from gateway.link import SerialLink, open_port
from gateway.recorder import SessionRecorder
from gateway.robot import load_robot
from gateway.runner import GatewayRunner, RunnerConfig
from hil.plant import HeldPlant
from hil.urlhandler.protocol_hilsim import register_device, unregister_device
from hil.virtual_device import VirtualDevice
from replay.reader import load_session
from replay.rerun import rerun


@pytest.fixture
def device() -> Iterator[tuple[str, VirtualDevice]]:
    dev = VirtualDevice(HeldPlant())
    url = register_device("runner-test", dev)
    yield url, dev
    unregister_device("runner-test")
    dev.close()


def test_a_port_that_does_not_exist_gives_a_clear_error() -> None:
    with pytest.raises(LinkError, match="cannot open device '/dev/ttyNOPE42'"):
        open_port("/dev/ttyNOPE42")


@pytest.mark.parametrize("url", ["socket://nohost", "socket://localhost:99999",
                                 "socket://:4000", "socket://localhost:port"])
def test_a_malformed_socket_url_is_refused_naming_the_form_it_wants(url: str) -> None:
    with pytest.raises(LinkError, match=r"want socket://HOST:PORT with PORT within 1\.\.65535"):
        open_port(url)


def test_a_regular_file_given_as_the_port_is_said_not_to_be_a_serial_port(
    tmp_path: Path,
) -> None:
    notes = tmp_path / "notes.txt"
    notes.write_text("precious")
    with pytest.raises(LinkError, match=r"not a serial port"):
        open_port(str(notes))
    assert notes.read_text() == "precious"


def test_an_unknown_hilsim_device_name_is_refused_with_the_known_forms() -> None:
    with pytest.raises(LinkError, match="hilsim://robot"):
        open_port("hilsim://nobody-registered-this")


def test_an_unknown_hilsim_option_is_refused() -> None:
    with pytest.raises(LinkError, match="unknown option"):
        open_port("hilsim://held?speed=3")


@pytest.mark.parametrize("query", ["terrain=flat&terrain=uneven", "seed=1&seed=2"])
def test_a_hilsim_option_given_twice_is_refused_rather_than_one_of_them_picked(
    query: str,
) -> None:
    with pytest.raises(LinkError, match="given more than once"):
        open_port(f"hilsim://robot?{query}")


def test_the_loop_answers_every_sample_and_records_a_readable_session(
    device: tuple[str, VirtualDevice], tmp_path: Path
) -> None:
    url, _ = device
    log = tmp_path / "s.mcap"
    with SerialLink.open(url) as link, SessionRecorder(log) as rec:
        runner = GatewayRunner(link, Controller(load_robot()), rec,
                               RunnerConfig(duration_s=None, max_samples=150))
        summary = runner.run()
        runner.close_log(str(log))
    assert summary.stop_reason == "sample count reached"
    assert (summary.outcome, summary.exit_code) == ("completed", 0)
    assert summary.safe_stop == "DISARM acknowledged"
    assert summary.answered == 150 and summary.lost == 0
    assert summary.latency_us_p50 < 5000
    session = load_session(log)
    assert not session.truncated
    assert len(session.cmds) == 150
    assert len(session.answered_states) == 150
    assert {"code_version", "firmware_caps", "device_config", "summary"} <= set(session.metadata)
    assert session.topic("/link/rx"), "raw link bytes are recorded"
    assert rerun(session).exact


def test_a_slow_controller_skips_slots_and_degrades_to_stand(
    device: tuple[str, VirtualDevice]
) -> None:
    url, _ = device

    class Slow:
        def __init__(self) -> None:
            self.inner = Controller(load_robot())
            self.seen: list[int] = []

        def step(self, state: State):  # type: ignore[no-untyped-def]
            self.seen.append(state.sample_seq)
            time.sleep(0.012)  # > 2 sample periods at 200 Hz
            return self.inner.step(state)

    slow = Slow()
    with SerialLink.open(url) as link:
        runner = GatewayRunner(link, slow, None, RunnerConfig(duration_s=1.5, miss_budget=5))
        summary = runner.run()
    assert summary.skipped > 0
    assert summary.degraded > 0
    assert summary.answered == len(slow.seen)
    assert all(b > a for a, b in zip(slow.seen, slow.seen[1:], strict=False)), "never answers old"
    assert summary.stop_reason == "duration reached"


def test_a_stall_longer_than_t2_ends_the_run_in_latched_safe(
    device: tuple[str, VirtualDevice]
) -> None:
    url, _ = device

    class Staller:
        def __init__(self) -> None:
            self.inner = Controller(load_robot())
            self.n = 0

        def step(self, state: State):  # type: ignore[no-untyped-def]
            self.n += 1
            if self.n == 20:
                time.sleep(0.3)
            return self.inner.step(state)

    with SerialLink.open(url) as link:
        runner = GatewayRunner(link, Staller(), None,
                               RunnerConfig(duration_s=3.0, device=Config(t2_watchdog_ms=100)))
        summary = runner.run()
    assert summary.stop_reason == "device latched SAFE (watchdog)"
    assert (summary.outcome, summary.exit_code) == ("fault", 1)
    assert summary.device_counters["wdt_trips"] == 1


def test_a_device_that_resets_mid_run_goes_silent_and_without_reconnect_ends_the_session(
    device: tuple[str, VirtualDevice]
) -> None:
    url, dev = device
    with SerialLink.open(url) as link:
        runner = GatewayRunner(link, Controller(load_robot()), None,
                               RunnerConfig(duration_s=5.0, link_loss_s=0.3))
        threading.Timer(0.5, dev.reset).start()
        summary = runner.run()
    assert isinstance(runner.error, LinkLostError)
    assert "no STATE for 0.3 s" in summary.stop_reason
    assert (summary.outcome, summary.exit_code) == ("fault", 1)
    assert summary.answered > 50


def test_a_link_that_is_pulled_mid_run_without_reconnect_ends_the_session(
    device: tuple[str, VirtualDevice]
) -> None:
    url, dev = device
    with SerialLink.open(url) as link:
        runner = GatewayRunner(link, Controller(load_robot()), None,
                               RunnerConfig(duration_s=5.0, link_loss_s=0.3))
        threading.Timer(0.5, dev.close).start()
        summary = runner.run()
    assert isinstance(runner.error, LinkClosedError)
    assert summary.stop_reason.startswith("fault: ")
    # the loop finds the closed link on its next read ("went away") or, on a loaded
    # machine, on the write of the answer before it ("link is closed"): a fault either way
    assert "went away" in summary.stop_reason or "link is closed" in summary.stop_reason
    assert "did not acknowledge" in summary.safe_stop


def test_the_device_applies_exactly_what_the_controller_commanded(
    device: tuple[str, VirtualDevice]
) -> None:
    url, dev = device
    assert isinstance(dev.plant, HeldPlant)
    with SerialLink.open(url) as link:
        ctrl = Controller(load_robot())
        runner = GatewayRunner(link, ctrl, None, RunnerConfig(duration_s=None, max_samples=40))
        runner.run()
    # after the run the gateway disarmed: the device holds safe outputs again
    assert dev.plant.drive == (0.0,) * 16
    assert all(v.mode == ValveMode.LOCK for v in dev.core.outputs)


def test_the_recorder_refuses_to_overwrite_a_session(tmp_path: Path) -> None:
    path = tmp_path / "a.mcap"
    SessionRecorder(path).close()
    with pytest.raises(RecorderError, match="exists"):
        SessionRecorder(path)


def test_the_recorder_refuses_an_unknown_topic(tmp_path: Path) -> None:
    with SessionRecorder(tmp_path / "b.mcap") as rec, pytest.raises(RecorderError,
                                                                    match="unknown topic"):
        rec.write("/nope", 0, {})


def test_a_truncated_session_is_recovered_up_to_the_last_flush(tmp_path: Path) -> None:
    path = tmp_path / "c.mcap"
    rec = SessionRecorder(path, flush_every_s=0.0)
    for i in range(300):
        rec.write("/state", i * 5_000_000, {"sample_seq": i, "answered": True})
    rec.close()
    whole = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(whole[: len(whole) * 2 // 3])
    session = load_session(cut)
    assert session.truncated
    assert "recovered" in session.problem
    seqs = [s["sample_seq"] for s in session.states]
    assert seqs == list(range(len(seqs))) and len(seqs) > 100


def test_frames_behind_an_awaited_answer_are_kept_for_the_next_receive() -> None:
    from firmware_proto import encode
    from firmware_proto.messages import LOCKED, Ack, DeviceState, StateFlags

    port = serial_loop()
    link = SerialLink(port, "loop://")
    st = State(1, 7, (512,) * 16, 0, 0, 0, LOCKED, DeviceState.CONFIGURED, StateFlags.NONE)
    port.write(encode(Ack(3, 0, 0), 1, 0) + encode(st, 1, 1))
    frame, _ = link.wait_for(lambda f: isinstance(f.msg, Ack), 1.0)
    assert frame is not None
    (after,) = link.receive(0.1)
    assert isinstance(after.msg, State) and after.msg.sample_seq == 7


def serial_loop():  # type: ignore[no-untyped-def]
    import serial

    return serial.serial_for_url("loop://", timeout=0.05)


def test_a_port_that_vanished_is_a_closed_link_even_when_the_read_timeout_changes() -> None:
    # pyserial reconfigures the port to change its timeout; on a pty whose other end
    # went away that fails with EIO, which must end as a lost link (reconnect), not as an
    # internal error that e-stops the robot
    import os
    import pty

    master, slave = pty.openpty()
    link = SerialLink.open(os.ttyname(slave))
    try:
        os.close(master)
        os.close(slave)
        with pytest.raises(LinkClosedError):
            link.receive(timeout=0.123)
    finally:
        link.close()
