"""The closed loop through the real firmware: gateway ↔ pty ↔ AVR in simavr ↔ plant ↔ stub."""

from __future__ import annotations

import pytest

from firmware_proto.messages import Config
from gateway.controller import Controller
from gateway.link import SerialLink
from gateway.robot import load_robot
from gateway.runner import GatewayRunner, RunnerConfig
from hil.closed_loop import run
from hil.model.robot import RobotModel
from hil.simavr import SimavrBoard

from ..realtime import realtime
from ..simavr_tools import needs_simavr

pytestmark = [pytest.mark.scenario, pytest.mark.simavr, pytest.mark.hil]

PWM_PERIOD_MS = 20  #: the firmware's PWM period: the stub sees the coil drive averaged over it


@realtime
@needs_simavr
@pytest.mark.parametrize(("minor", "duration"), [(1, 15.0), (0, 8.0)],
                         ids=["1.1-compact", "1.0-full"])
def test_the_firmware_in_simavr_walks_the_stub_forward_about_as_far_as_in_process(
    minor: int, duration: float
) -> None:
    robot = load_robot()
    model = RobotModel(robot, "flat", seed=1)
    with SimavrBoard(plant=model, drive_window_ms=PWM_PERIOD_MS) as board:
        link = SerialLink.open(board.url, baudrate=1_000_000)
        link.proto_minor = minor  # 1.1 (the default) streams STATE_COMPACT, 1.0 full STATE
        try:
            runner = GatewayRunner(link, Controller(robot), None,
                                   RunnerConfig(duration_s=duration,
                                                device=Config(rate_hz=robot.tick_hz)))
            summary = runner.run()
        finally:
            link.close()
    expanded = link.states.counters
    note = (f"{summary.to_dict()}, walked {model.distance_m:.2f} m, falls {model.falls}, "
            f"{expanded}")
    assert summary.answered > 0.6 * duration * robot.tick_hz, note
    # every compact sample was turned into a verified State (none dropped unverifiable)
    assert expanded.dropped == 0 and (expanded.expanded > 0) == (minor == 1), note
    assert model.distance_m > 0.2, note  # it walks ...
    in_process = run("flat", duration_s=model.t_us / 1e6, seed=1)
    # ... with no more controller steps than in process.  Late commands (the firmware's
    # PWM period and the link's latency) let a step overrun its target a little, so the
    # distance is not smaller for sure: it stays within a few per cent of the in-process one.
    assert summary.answered <= in_process.n_ticks, note
    assert 0.8 * in_process.distance_m < model.distance_m < 1.2 * in_process.distance_m, note
