"""Issue 12 item 4 against every target (spec.md 5): a latched SAFE is left only by ARM or
a HELLO; DISARM there is acknowledged and changes nothing, so the fault stays visible."""

from __future__ import annotations

from firmware_proto.messages import Config, DeviceState, StateFlags, ValveMode
from gateway.client import DeviceClient
from gateway.link import SerialLink
from hil.conformance import Dut

from .helpers import EXTEND_HALF, answer_with, collect_states, next_state

SAFE_DRIVE = (0.0,) * 16


def _disarm_keeps_latched_safe(client: DeviceClient, link: SerialLink, dut: Dut,
                               fault: StateFlags) -> None:
    client.disarm()  # ACK OK: client.disarm raises on a refusal
    states = collect_states(link, 0.15, answer_with(EXTEND_HALF))
    assert states, "the device stopped streaming"
    want = {StateFlags.LATCHED, fault}
    assert all(s.state == DeviceState.SAFE and want <= set(StateFlags(s.flags))
               for s in states), [(s.state, s.flags) for s in states]
    assert all(all(v.mode == ValveMode.LOCK for v in s.applied) for s in states)
    assert dut.plant.drive == SAFE_DRIVE
    client.arm()  # ARM leaves it
    states = collect_states(link, 0.15, answer_with(EXTEND_HALF))
    assert states[-1].state == DeviceState.ARMED and states[-1].applied == EXTEND_HALF
    assert StateFlags.LATCHED not in states[-1].flags


def test_disarm_after_estop_keeps_safe_latched_and_estop(
    client: DeviceClient, link: SerialLink, dut: Dut
) -> None:
    client.hello(30)
    client.arm()
    collect_states(link, 0.1, answer_with(EXTEND_HALF))
    client.estop()
    _disarm_keeps_latched_safe(client, link, dut, StateFlags.ESTOP)


def test_disarm_after_a_watchdog_trip_keeps_safe_latched_and_watchdog(
    client: DeviceClient, link: SerialLink, dut: Dut
) -> None:
    client.hello(31)
    client.configure(Config(t1_stale_ms=10, t2_watchdog_ms=40))
    client.arm()
    next_state(link, where=lambda s: s.state == DeviceState.SAFE)
    _disarm_keeps_latched_safe(client, link, dut, StateFlags.WATCHDOG)


def test_disarm_from_armed_goes_to_configured_with_safe_outputs(
    client: DeviceClient, link: SerialLink, dut: Dut
) -> None:
    client.hello(32)
    client.arm()
    collect_states(link, 0.1, answer_with(EXTEND_HALF))
    client.disarm()
    states = collect_states(link, 0.15, answer_with(EXTEND_HALF))
    assert states[-1].state == DeviceState.CONFIGURED
    assert all(v.mode == ValveMode.LOCK for v in states[-1].applied)
    assert StateFlags.LATCHED not in states[-1].flags
    assert dut.plant.drive == SAFE_DRIVE
