"""The real firmware (``firmware_proto/firmware``) in the simavr AVR emulator.

:class:`SimavrBoard` runs the C harness ``fp_simavr`` (UART0 on a pty, a plant socket,
real-time or lock-step) and serves a :class:`~hil.plant.Plant` behind it.  See
``hil/simavr/README.md`` for the harness and its plant-socket wire format.
"""

from hil.simavr.board import HarnessStats, SimavrBoard, ensure_built, tools_missing

__all__ = ["HarnessStats", "SimavrBoard", "ensure_built", "tools_missing"]
