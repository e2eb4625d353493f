"""The simavr target of the conformance suite (``tests/conformance``)."""

from __future__ import annotations

from hil.conformance import Dut
from hil.plant import HeldPlant
from hil.simavr.board import SimavrBoard

#: The firmware's default PWM period: averaging the drive over it reports the duty cycle.
DEFAULT_PWM_PERIOD_MS = 20


def make_simavr_dut() -> Dut:
    """The firmware ELF in simavr, real time, with a :class:`HeldPlant` behind the plant socket.

    ``dut.plant.drive`` is the coil drive averaged over one default PWM period (20 ms),
    so a channel at duty d reads ±d/100 as it does on the virtual device.
    """
    plant = HeldPlant()
    board = SimavrBoard(plant=plant, drive_window_ms=DEFAULT_PWM_PERIOD_MS)
    board.start()
    return Dut("simavr", board.url, plant, board.reset, board.close)
