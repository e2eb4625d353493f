"""The device-under-test fixture: every conformance case runs against every target."""

from __future__ import annotations

import gc
import importlib.util
import shutil
import sys
from collections.abc import Iterator

import pytest

from gateway.client import DeviceClient
from gateway.link import SerialLink
from hil.conformance import Dut, make_virtual_dut


def _simavr_available() -> str | None:
    missing = [t for t in ("avr-gcc", "simavr") if shutil.which(t) is None]
    if missing:
        return f"needs {', '.join(missing)} (apt-get install gcc-avr avr-libc simavr)"
    if importlib.util.find_spec("hil.simavr.conformance") is None:
        return "hil.simavr.conformance is not available"
    return None


REALTIME_SWITCH_INTERVAL_S = 0.0005

TARGETS = [
    pytest.param("virtual", id="virtual"),
    pytest.param("virtual-pty", id="virtual-pty", marks=pytest.mark.hil),
    pytest.param("virtual-can", id="virtual-can", marks=pytest.mark.hil),
    pytest.param("simavr", id="simavr", marks=[pytest.mark.hil, pytest.mark.simavr]),
]


@pytest.fixture(autouse=True)
def no_gc_pauses() -> Iterator[None]:
    """The test process is the host: like the gateway's loop, keep the garbage collector
    from stopping it for tens of ms in the middle of a timed case, and hand the GIL over
    between its threads (host, virtual device, port readers) within 0.5 ms rather than
    CPython's default 5 ms, which is a whole sample period at 200 Hz."""
    gc.collect()
    gc.disable()
    interval = sys.getswitchinterval()
    sys.setswitchinterval(REALTIME_SWITCH_INTERVAL_S)
    try:
        yield
    finally:
        sys.setswitchinterval(interval)
        gc.enable()


@pytest.fixture(params=TARGETS)
def dut(request: pytest.FixtureRequest) -> Iterator[Dut]:
    kind = request.param
    if kind == "virtual":
        d = make_virtual_dut("pipe")
    elif kind == "virtual-pty":
        d = make_virtual_dut("pty")
    elif kind == "virtual-can":
        d = make_virtual_dut("can")
    else:
        reason = _simavr_available()
        if reason is not None:
            pytest.skip(reason)
        from hil.simavr.conformance import make_simavr_dut

        d = make_simavr_dut()
    try:
        yield d
    finally:
        d.close()


@pytest.fixture
def link(dut: Dut) -> Iterator[SerialLink]:
    lk = SerialLink.open(dut.url, baudrate=dut.baudrate, timeout=0.05)
    try:
        yield lk
    finally:
        lk.close()


@pytest.fixture
def client(link: SerialLink) -> DeviceClient:
    return DeviceClient(link, timeout=2.0)
