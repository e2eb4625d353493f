"""The operator's consoles, driven headless: every key reaches the robot as it should.

A real session (the runner, in a thread) drives the Python virtual device over a real
pty; the Textual console runs headless in this process and talks to it over the same
socket the console process uses.  The tests press keys and look at the device.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from firmware_proto.messages import Config, DeviceState, State, StateFlags, ValveMode
from gateway.console.app import IoConsole, RunConsole
from gateway.controller import Controller
from gateway.jog import JogProgram
from gateway.link import SerialLink
from gateway.recorder import SessionRecorder
from gateway.robot import load_robot
from gateway.run_config import RunnerConfig
from hil.plant import HeldPlant
from hil.simavr import SimavrBoard
from hil.stand import StandPlant
from replay.rerun import replay_file

from ..realtime import realtime
from ..simavr_tools import needs_simavr
from .conftest import PtyBench, Session, press, until

pytestmark = pytest.mark.hil

#: The miss budget (degrading to Stand when the host falls behind) is not these tests'
#: subject, and this shared machine is loaded: keep it out of reach.
NO_DEGRADE = {"miss_window": 50, "miss_budget": 50}
CONSOLE = RunnerConfig(duration_s=None, operator=True, arm_at_start=False,
                       walk_at_start=False, reconnect_s=10.0, link_loss_s=0.3, **NO_DEGRADE)


def moving(plant: HeldPlant) -> bool:
    return any(plant.drive)


@realtime
def test_the_run_console_arms_walks_stops_and_e_stops(
    pty_bench: Callable[[HeldPlant], PtyBench],
) -> None:
    plant = HeldPlant()
    bench = pty_bench(plant)
    session = Session(bench.url, Controller(load_robot()), CONSOLE)
    app = RunConsole(session.console_end)

    async def drive() -> None:
        async with app.run_test():
            dev = lambda: bench.device.core  # noqa: E731
            await until(lambda: app.status.get("device") == "CONFIGURED", what="CONFIGURED")
            assert not moving(plant), "nothing actuates before ARM"
            await press(app, "a")
            await until(lambda: dev().state == DeviceState.ARMED, what="ARMED")
            await asyncio.sleep(0.4)
            assert not moving(plant), "armed but standing: every valve locked"
            await press(app, "w")
            await until(lambda: moving(plant), what="walking")
            await until(lambda: app.status.get("walking") is True, what="the console to see it")
            await press(app, "s")
            await until(lambda: not moving(plant), what="Stand: valves locked")
            await press(app, "w")
            await until(lambda: moving(plant), what="walking again")
            await press(app, "space")
            await until(lambda: dev().flag_estop, 2.0, "the ESTOP on the wire")
            await until(lambda: app.summary is not None, what="the end of the session")

    asyncio.run(drive())
    summary = session.join()
    assert (summary.outcome, summary.exit_code) == ("estop", 5)
    assert summary.estop_latency_us is not None and summary.estop_latency_us < 50_000
    assert bench.device.core.latched and not moving(plant)
    keys = [m["action"] for m in app.sent]
    assert keys == ["arm", "walk", "stand", "walk", "estop"]


@realtime
def test_quit_takes_the_safe_stop_and_learning_toggles_and_the_session_replays(
    pty_bench: Callable[[HeldPlant], PtyBench], tmp_path: Path,
) -> None:
    bench = pty_bench(HeldPlant())
    ctrl = Controller(load_robot())
    log = tmp_path / "run.mcap"
    session = Session(bench.url, ctrl, CONSOLE, SessionRecorder(log))
    app = RunConsole(session.console_end)

    async def drive() -> None:
        async with app.run_test():
            await until(lambda: app.status.get("device") == "CONFIGURED")
            await press(app, "a")
            await press(app, "w")
            await press(app, "l")
            await until(lambda: app.status.get("learning") is True, what="learning on")
            await asyncio.sleep(1.5)  # long enough for the CPP to fire with the learner on
            await press(app, "s")
            await press(app, "l")
            await until(lambda: app.status.get("learning") is False, what="learning off")
            await press(app, "q")
            await until(lambda: app.summary is not None)

    asyncio.run(drive())
    summary = session.join()
    assert (summary.outcome, summary.stop_reason) == ("completed", "quit by the operator")
    assert summary.safe_stop == "DISARM acknowledged"
    assert bench.device.core.state == DeviceState.CONFIGURED
    _, report = replay_file(log, jobs=1)  # arm, walk, learning, stand: all recorded inputs
    assert report.exact, report.divergences


@realtime
def test_ctrl_q_is_the_operators_quit_not_a_console_that_went_away(
    pty_bench: Callable[[HeldPlant], PtyBench],
) -> None:
    bench = pty_bench(HeldPlant())
    session = Session(bench.url, Controller(load_robot()), CONSOLE)
    app = RunConsole(session.console_end)

    async def drive() -> None:
        async with app.run_test():
            await until(lambda: app.status.get("device") == "CONFIGURED")
            await press(app, "a")
            await press(app, "ctrl+q")
            await until(lambda: app.summary is not None, what="the end of the session")

    asyncio.run(drive())
    summary = session.join()
    assert (summary.outcome, summary.exit_code) == ("completed", 0), summary.stop_reason
    assert summary.stop_reason == "quit by the operator"
    assert summary.safe_stop == "DISARM acknowledged"
    assert [m["action"] for m in app.sent] == ["arm", "quit"]


@realtime
def test_after_the_device_restarts_it_is_held_safe_until_the_operator_re_arms(
    pty_bench: Callable[[HeldPlant], PtyBench],
) -> None:
    plant = HeldPlant()
    bench = pty_bench(plant)
    cfg = RunnerConfig(duration_s=None, operator=True, reconnect_s=10.0, link_loss_s=0.3,
                       **NO_DEGRADE)
    session = Session(bench.url, Controller(load_robot()), cfg)
    app = RunConsole(session.console_end)

    async def drive() -> None:
        async with app.run_test():
            await until(lambda: moving(plant), what="walking (armed at start)")
            await asyncio.to_thread(bench.restart)
            await until(lambda: app.status.get("held") is not None, 8.0, "held SAFE")
            await asyncio.sleep(0.5)
            assert bench.device.core.state == DeviceState.CONFIGURED, "not re-armed by itself"
            assert not moving(plant)
            await press(app, "r")
            await until(lambda: bench.device.core.state == DeviceState.ARMED, what="re-armed")
            await until(lambda: moving(plant), what="walking after the re-arm")
            await press(app, "q")
            await until(lambda: app.summary is not None)

    asyncio.run(drive())
    summary = session.join()
    assert summary.outcome == "completed" and summary.reconnects == 1


@realtime
def test_while_the_link_is_reconnecting_re_arm_is_refused_and_space_still_e_stops(
    pty_bench: Callable[[HeldPlant], PtyBench],
) -> None:
    plant = HeldPlant()
    bench = pty_bench(plant)
    session = Session(bench.url, Controller(load_robot()), RunnerConfig(
        duration_s=None, operator=True, reconnect_s=10.0, link_loss_s=0.3, **NO_DEGRADE))
    app = RunConsole(session.console_end)

    async def drive() -> None:
        async with app.run_test():
            await until(lambda: moving(plant), what="walking (armed at start)")
            await asyncio.to_thread(bench.device.close)  # unplugged, not back yet
            await until(lambda: app.status.get("link") == "reconnecting", 5.0, "reconnecting")
            await press(app, "r")
            await asyncio.sleep(0.3)
            assert session.thread.is_alive(), "a re-arm too early does not end the session"
            await press(app, "space")
            await until(lambda: app.summary is not None, what="the end of the session")

    asyncio.run(drive())
    summary = session.join()
    assert (summary.outcome, summary.exit_code) == ("estop", 5), summary.stop_reason
    assert summary.stop_reason == "e-stop by the operator while reconnecting"


@realtime
def test_io_drives_the_chosen_valve_only_while_its_key_is_held_and_replays(
    pty_bench: Callable[[StandPlant], PtyBench], tmp_path: Path,
) -> None:
    plant = StandPlant()
    bench = pty_bench(plant)
    cfg = RunnerConfig(duration_s=None, operator=True, arm_at_start=False, walk_at_start=True,
                       device=Config(), **NO_DEGRADE)
    log = tmp_path / "io.mcap"
    rec = SessionRecorder(log, {"run": {"program": "io"}})
    session = Session(bench.url, JogProgram(load_robot()), cfg, rec)
    app = IoConsole(session.console_end)
    held: list[tuple[float, ...]] = []

    async def drive() -> None:
        async with app.run_test():
            await until(lambda: app.status.get("device") == "CONFIGURED")
            await press(app, "e")  # before ARM: the device is not armed, nothing moves
            await asyncio.sleep(0.3)
            assert not any(plant.drive)
            await press(app, "a")
            await until(lambda: app.status.get("device") == "ARMED", what="the host sees ARMED")
            for key in ("right", "right", "minus", "minus"):
                await press(app, key)
            await until(lambda: (app.channel, app.duty) == (2, 30), what="channel 2 at 30 %")
            await press(app, "e")
            await until(lambda: app.sent[-1]["action"] == "jog", what="the jog sent")
            await until(lambda: plant.drive[2] > 0, 2.0, "the first press to drive channel 2")
            end = time.monotonic() + 1.0
            while time.monotonic() < end:  # the terminal's auto-repeat, every 40 ms
                app.action_jog("EXTEND")  # what the e binding calls on each repeat
                held.append(plant.drive)
                await asyncio.sleep(0.04)
            released = time.monotonic()
            await until(lambda: not any(plant.drive), 1.0, "the channel back to safe")
            assert time.monotonic() - released < 0.45
            await press(app, "space")
            await until(lambda: app.summary is not None)

    asyncio.run(drive())
    session.join()
    driven = [d for d in held if any(d)]
    # held (repeats every 40 ms, well inside the 150 ms dead-man time) the channel stays
    # driven; on this shared machine a starved repeat may let it go for a moment, as it must
    assert len(held) > 10 and len(driven) > 0.6 * len(held), "held, the channel stays driven"
    assert all(d[2] == pytest.approx(0.3) and sum(1 for x in d if x) == 1 for d in driven), \
        "only the chosen channel, at the chosen duty"
    assert bench.device.core.flag_estop
    _, report = replay_file(log, jobs=1)  # the jog keys are recorded inputs: it replays
    assert report.exact, report.divergences


@realtime
def test_a_console_that_goes_away_stops_the_session_safely(
    pty_bench: Callable[[StandPlant], PtyBench],
) -> None:
    plant = StandPlant()
    bench = pty_bench(plant)
    cfg = RunnerConfig(duration_s=None, operator=True, walk_at_start=True, **NO_DEGRADE)
    program = JogProgram(load_robot())
    session = Session(bench.url, program, cfg)

    async def drive() -> None:
        await until(lambda: bench.device.core.state == DeviceState.ARMED)
        for _ in range(10):  # hold channel 5 ...
            session.console_end.send({"type": "key", "key": "e", "action": "jog",
                                      "channel": 5, "mode": "EXTEND", "duty": 80})
            await asyncio.sleep(0.04)
        assert plant.drive[5] == pytest.approx(0.8)
        session.console_end.close()  # ... and the terminal is gone

    asyncio.run(drive())
    summary = session.join()
    assert summary.outcome == "fault" and "console went away" in summary.stop_reason
    assert not any(plant.drive)
    assert bench.device.core.state == DeviceState.CONFIGURED


def channel_3_at(prog: JogProgram, ms: int) -> tuple[ValveMode, int]:
    """Channel 3's mode and duty after a sample at device time ``ms``."""
    from firmware_proto.messages import LOCKED

    st = State(ms * 1000, ms, (512,) * 16, 0, 0, 0, LOCKED, DeviceState.ARMED, StateFlags.NONE)
    v = prog.step(st).command[3]
    return v.mode, v.duty


def test_a_jog_is_a_dead_mans_handle_in_device_time() -> None:
    from firmware_proto.messages import LOCKED

    prog = JogProgram(hold_ms=100, first_hold_ms=500)

    def at(ms: int) -> tuple[ValveMode, int]:
        return channel_3_at(prog, ms)

    prog.jog(3, "CONTRACT", 40)
    assert at(0) == (ValveMode.CONTRACT, 40)
    assert at(499) == (ValveMode.CONTRACT, 40), "the first press covers the repeat delay"
    prog.jog(3, "CONTRACT", 40)
    assert at(500) == (ValveMode.CONTRACT, 40)
    assert at(599) == (ValveMode.CONTRACT, 40)
    assert at(600) == (ValveMode.LOCK, 0), "no repeat for 100 ms: released"
    prog.jog(3, "EXTEND", 40)
    prog.jog(4, "EXTEND", 60)  # another channel replaces it: never two at once
    cmd = prog.step(State(700_000, 700, (512,) * 16, 0, 0, 0, LOCKED, DeviceState.ARMED,
                          StateFlags.NONE)).command
    assert [k for k, v in enumerate(cmd) if v.mode != ValveMode.LOCK] == [4]


def test_a_jog_held_when_the_device_rebooted_does_not_drive_after_the_re_arm() -> None:
    prog = JogProgram(hold_ms=100, first_hold_ms=500)

    def at(ms: int) -> tuple[ValveMode, int]:
        return channel_3_at(prog, ms)

    prog.jog(3, "EXTEND", 50)
    assert at(600_000) == (ValveMode.EXTEND, 50)  # ten minutes into the session
    # the link is lost, the device reboots (its clock starts again at 0), the operator
    # re-arms without touching a key:
    assert at(20) == (ValveMode.LOCK, 0)
    assert at(30) == (ValveMode.LOCK, 0)


@pytest.fixture
def simavr_board() -> Iterator[tuple[SimavrBoard, HeldPlant]]:
    plant = HeldPlant()
    with SimavrBoard(plant=plant) as board:
        yield board, plant


@realtime
@pytest.mark.simavr
@needs_simavr
def test_the_run_console_keys_drive_the_real_firmware_in_simavr(
    simavr_board: tuple[SimavrBoard, HeldPlant],
) -> None:
    board, plant = simavr_board
    cfg = RunnerConfig(duration_s=None, operator=True, arm_at_start=False, walk_at_start=False,
                       reconnect_s=10.0, link_loss_s=0.3, **NO_DEGRADE)
    session = Session(board.url, Controller(load_robot()), cfg)
    app = RunConsole(session.console_end)

    async def drive() -> None:
        async with app.run_test():
            await until(lambda: app.status.get("device") == "CONFIGURED", 10.0, "CONFIGURED")
            await press(app, "a")
            await until(lambda: app.status.get("device") == "ARMED", what="ARMED")
            await asyncio.sleep(0.4)
            assert not moving(plant), "armed, standing: every valve locked"
            await press(app, "w")
            await until(lambda: moving(plant), what="walking")
            await press(app, "s")
            await until(lambda: not moving(plant), what="Stand")
            await press(app, "w")
            await until(lambda: moving(plant), what="walking again")
            await asyncio.to_thread(board.reset)  # the board reboots under the session
            await until(lambda: app.status.get("held") is not None, 8.0, "held SAFE")
            assert not moving(plant), "a rebooted board is safe"
            await press(app, "r")
            await until(lambda: app.status.get("device") == "ARMED", 3.0, "re-armed")
            await press(app, "space")
            await until(lambda: app.summary is not None)

    asyncio.run(drive())
    summary = session.join()
    assert (summary.outcome, summary.safe_stop) == ("estop", "ESTOP acknowledged")
    assert summary.reconnects == 1
    assert not moving(plant)
    with SerialLink.open(board.url) as link:  # the firmware streams on in the old session
        frame, _ = link.wait_for(lambda f: isinstance(f.msg, State), 2.0)
    assert frame is not None and isinstance(frame.msg, State)
    assert frame.msg.state == DeviceState.SAFE and StateFlags.ESTOP in frame.msg.flags


@realtime
@pytest.mark.simavr
@needs_simavr
def test_quit_in_the_console_disarms_the_real_firmware(
    simavr_board: tuple[SimavrBoard, HeldPlant],
) -> None:
    board, plant = simavr_board
    cfg = RunnerConfig(duration_s=None, operator=True, **NO_DEGRADE)
    session = Session(board.url, Controller(load_robot()), cfg)
    app = RunConsole(session.console_end)

    async def drive() -> None:
        async with app.run_test():
            await until(lambda: moving(plant), 10.0, "walking")
            await press(app, "q")
            await until(lambda: app.summary is not None)

    asyncio.run(drive())
    summary = session.join()
    assert (summary.outcome, summary.safe_stop) == ("completed", "DISARM acknowledged")
    with SerialLink.open(board.url) as link:
        frame, _ = link.wait_for(lambda f: isinstance(f.msg, State), 2.0)
    assert frame is not None and isinstance(frame.msg, State)
    assert frame.msg.state == DeviceState.CONFIGURED


def test_the_io_panel_shows_each_pot_as_its_calibrated_stroke() -> None:
    from gateway.console.app import _stroke

    ch = JogProgram(load_robot()).channels()
    assert ch[2] == {"name": "LF gamma", "adc": 2, "cal": [102, 921]}
    assert _stroke(102, [102, 921]).strip() == "0.0 %"
    assert _stroke(921, [102, 921]).strip() == "100.0 %"
    assert _stroke(921, [921, 102]).strip() == "0.0 %", "a pot mounted the other way round"
    assert _stroke(1000, [102, 921]).endswith("!"), "outside the calibrated range"
    assert _stroke(500, None) == "-"
