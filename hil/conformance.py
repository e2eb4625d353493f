"""Devices under test for the conformance suite (``tests/conformance``).

A :class:`Dut` is a device reachable by a serial URL, with a
:class:`~hil.plant.HeldPlant` behind it and a hardware-style reset.  The suite runs
every case against each target: the Python virtual device (in-process pipe and real pty)
and, from :mod:`hil.simavr`, the real firmware in the simavr emulator.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass

from hil.plant import HeldPlant
from hil.urlhandler.protocol_hilsim import register_device, unregister_device
from hil.virtual_device import VirtualDevice

_names = itertools.count(1)


@dataclass
class Dut:
    """One device under test."""

    name: str
    url: str
    plant: HeldPlant
    reset: Callable[[], None]
    close: Callable[[], None]
    baudrate: int = 1_000_000


def make_virtual_dut(transport: str = "pipe") -> Dut:
    """The Python virtual device behind ``hilsim://`` (``pipe``), a real pty (``pty``), or a
    python-can virtual CAN FD bus (``can``)."""
    plant = HeldPlant()
    device = VirtualDevice(plant)
    if transport == "pty":
        url = device.serve_pty()

        def close() -> None:
            device.close()

        return Dut("virtual-pty", url, plant, device.reset, close)
    if transport == "can":
        url = f"can://virtual/fourphase-dut{next(_names)}?node=1&fd=1"
        device.serve_can(url)
        return Dut("virtual-can", url, plant, device.reset, device.close)
    if transport != "pipe":
        raise ValueError(f"transport must be 'pipe', 'pty' or 'can', got {transport!r}")
    name = f"dut{next(_names)}"
    url = register_device(name, device)

    def close_pipe() -> None:
        unregister_device(name)
        device.close()

    return Dut("virtual", url, plant, device.reset, close_pipe)
