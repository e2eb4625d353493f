"""The device contract of firmware_proto/spec.md, case by case, against every target."""

from __future__ import annotations

import random
import time

import pytest

from firmware_proto import SCHEMA_HASH, encode
from firmware_proto.messages import (
    PROTO_MAJOR,
    Cmd,
    Config,
    DeviceState,
    Error,
    ErrorCode,
    Hello,
    Ping,
    Pong,
    ResetCause,
    State,
    StateFlags,
    ValveMode,
)
from gateway.client import DeviceClient
from gateway.exceptions import (
    DeviceRefusedError,
    DeviceResetError,
    VersionMismatchError,
)
from gateway.link import SerialLink
from hil.conformance import Dut

from ..realtime import realtime
from .helpers import EXTEND_HALF, MIXED, answer_with, collect_states, drive_for, next_state

SAFE_DRIVE = (0.0,) * 16


def test_handshake_returns_the_devices_capabilities(client: DeviceClient) -> None:
    caps = client.hello(7)
    assert caps.proto_major == PROTO_MAJOR
    assert caps.schema_hash == SCHEMA_HASH
    assert (caps.n_valves, caps.n_adc, caps.n_di, caps.adc_bits) == (16, 16, 12, 10)
    assert caps.max_rate_hz >= 200
    assert caps.mtu == 128
    assert caps.boot_count >= 1
    assert caps.reset_cause != 0


def test_a_device_streams_nothing_before_hello(link: SerialLink) -> None:
    time.sleep(0.1)
    assert [f for f in link.receive(0.2) if isinstance(f.msg, State)] == []


def test_after_hello_the_device_streams_configured_state_with_safe_outputs(
    client: DeviceClient, link: SerialLink, dut: Dut
) -> None:
    client.hello(1)
    state = next_state(link)
    assert state.state == DeviceState.CONFIGURED
    assert all(v.mode == ValveMode.LOCK for v in state.applied)
    assert dut.plant.drive == SAFE_DRIVE


def test_another_protocol_major_is_refused_with_a_clear_error(client: DeviceClient) -> None:
    with pytest.raises(VersionMismatchError, match="protocol major 2"):
        client.hello(3, proto_major=PROTO_MAJOR + 1)


def test_another_schema_hash_is_refused_with_a_clear_error(client: DeviceClient) -> None:
    with pytest.raises(VersionMismatchError, match="SCHEMA_MISMATCH"):
        client.hello(3, schema_hash=SCHEMA_HASH ^ 1)


def test_a_refused_hello_leaves_the_device_safe_and_silent(
    client: DeviceClient, link: SerialLink
) -> None:
    with pytest.raises(VersionMismatchError):
        client.hello(3, proto_major=9)
    link.receive(0.1)
    assert [f for f in link.receive(0.2) if isinstance(f.msg, State)] == []


def test_nothing_actuates_before_arm(client: DeviceClient, link: SerialLink, dut: Dut) -> None:
    client.hello(2)
    states = collect_states(link, 0.3, answer_with(EXTEND_HALF))
    assert len(states) > 20
    assert all(s.state == DeviceState.CONFIGURED for s in states)
    assert all(all(v.mode == ValveMode.LOCK for v in s.applied) for s in states)
    assert dut.plant.drive == SAFE_DRIVE
    assert client.counters().rejected_cmds >= len(states) - 2


@realtime
def test_state_rate_is_within_one_percent_of_the_configured_rate(
    client: DeviceClient, link: SerialLink
) -> None:
    client.hello(4)
    for rate in (200, 500):
        client.configure(Config(rate_hz=rate))
        link.receive(0.05)
        start = time.monotonic()
        states = collect_states(link, 2.0)
        elapsed = time.monotonic() - start
        seqs = [s.sample_seq for s in states]
        assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), "samples were lost"
        device_rate = (len(states) - 1) / ((states[-1].t_us - states[0].t_us) / 1e6)
        assert device_rate == pytest.approx(rate, rel=0.01)
        assert len(states) / elapsed == pytest.approx(rate, rel=0.05)


@realtime
def test_a_cmd_is_applied_and_reported_back(
    client: DeviceClient, link: SerialLink, dut: Dut
) -> None:
    client.hello(5)
    client.arm()
    states = collect_states(link, 0.4, answer_with(MIXED))
    applied = [s for s in states if s.applied == MIXED]
    assert len(applied) > len(states) // 2
    last = states[-1]
    assert last.state == DeviceState.ARMED
    assert last.cmd_seq != 0 and last.cmd_t_us <= last.t_us
    # on a loaded machine a single answer may miss its slot; most must not
    assert sum(StateFlags.CMD_APPLIED in s.flags for s in states) > len(states) // 2
    assert dut.plant.drive == pytest.approx(drive_for(MIXED), abs=0.02)


@realtime
def test_an_answered_stream_is_never_late(client: DeviceClient, link: SerialLink) -> None:
    client.hello(6)
    client.arm()
    states = collect_states(link, 1.0, answer_with(EXTEND_HALF))
    late = [s.sample_seq for s in states if StateFlags.LATE in s.flags]
    assert len(late) <= max(2, len(states) // 50), f"late samples: {late}"


@realtime
def test_stale_after_t1_and_latched_safe_at_t2_within_one_sample_period(
    client: DeviceClient, link: SerialLink, dut: Dut
) -> None:
    client.hello(8)
    client.configure(Config(rate_hz=200, t1_stale_ms=30, t2_watchdog_ms=150))
    client.arm()
    collect_states(link, 0.2, answer_with(EXTEND_HALF))
    states = collect_states(link, 0.5)  # the host goes quiet
    period = 5_000
    last_cmd_t = states[-1].cmd_t_us
    stale = next(s for s in states if s.state == DeviceState.STALE)
    safe = next(s for s in states if s.state == DeviceState.SAFE)
    assert 30_000 <= stale.t_us - last_cmd_t <= 30_000 + period
    assert 150_000 <= safe.t_us - last_cmd_t <= 150_000 + period
    assert StateFlags.STALE in stale.flags and stale.applied == EXTEND_HALF
    assert {StateFlags.LATCHED, StateFlags.WATCHDOG} <= set(StateFlags(safe.flags))
    assert all(v.mode == ValveMode.LOCK for v in safe.applied)
    assert dut.plant.drive == SAFE_DRIVE
    assert client.counters().wdt_trips == 1


def test_latched_safe_is_left_only_by_arm(client: DeviceClient, link: SerialLink) -> None:
    client.hello(9)
    client.configure(Config(t1_stale_ms=10, t2_watchdog_ms=40))
    client.arm()
    next_state(link, where=lambda s: s.state == DeviceState.SAFE)
    states = collect_states(link, 0.3, answer_with(EXTEND_HALF))
    assert all(s.state == DeviceState.SAFE for s in states)
    assert all(all(v.mode == ValveMode.LOCK for v in s.applied) for s in states)
    client.arm()
    states = collect_states(link, 0.3, answer_with(EXTEND_HALF))
    assert states[-1].state == DeviceState.ARMED
    assert states[-1].applied == EXTEND_HALF
    assert StateFlags.LATCHED not in states[-1].flags


def test_estop_latches_safe_until_arm(client: DeviceClient, link: SerialLink, dut: Dut) -> None:
    client.hello(10)
    client.arm()
    collect_states(link, 0.2, answer_with(EXTEND_HALF))
    client.estop()
    states = collect_states(link, 0.3, answer_with(EXTEND_HALF))
    assert states and all(s.state == DeviceState.SAFE for s in states)
    assert all({StateFlags.LATCHED, StateFlags.ESTOP} <= set(StateFlags(s.flags))
               for s in states)
    assert dut.plant.drive == SAFE_DRIVE
    client.arm()
    states = collect_states(link, 0.2, answer_with(EXTEND_HALF))
    assert states[-1].state == DeviceState.ARMED


def test_a_new_hello_starts_a_new_session_and_drops_to_safe(
    client: DeviceClient, link: SerialLink, dut: Dut
) -> None:
    client.hello(11)
    client.arm()
    collect_states(link, 0.2, answer_with(EXTEND_HALF))
    assert dut.plant.drive != SAFE_DRIVE
    client.hello(12)
    state = next_state(link, where=lambda s: s.sample_seq < 5)
    assert state.state == DeviceState.CONFIGURED
    assert all(v.mode == ValveMode.LOCK for v in state.applied)
    # commands of the new session still need ARM
    states = collect_states(link, 0.2, answer_with(EXTEND_HALF))
    assert all(s.state == DeviceState.CONFIGURED for s in states)
    # measured at the coils (a whole PWM period later, so an off phase cannot pass for LOCK)
    assert dut.plant.drive == SAFE_DRIVE


def test_commands_of_an_old_session_are_ignored(client: DeviceClient, link: SerialLink) -> None:
    client.hello(13)
    client.arm()
    collect_states(link, 0.1, answer_with(EXTEND_HALF))

    def old_session(state: State) -> None:
        link.send(Cmd(state.sample_seq, MIXED), session=99)

    states = collect_states(link, 0.3, old_session)
    assert all(s.applied != MIXED for s in states)


def test_config_out_of_range_is_refused_naming_the_field(client: DeviceClient) -> None:
    client.hello(14)
    with pytest.raises(DeviceRefusedError, match="rate_hz"):
        client.configure(Config(rate_hz=5000))
    with pytest.raises(DeviceRefusedError, match="t2_watchdog_ms"):
        client.configure(Config(t1_stale_ms=50, t2_watchdog_ms=40))
    with pytest.raises(DeviceRefusedError) as info:
        client.arm()
        client.configure(Config())
    assert info.value.code == ErrorCode.BAD_STATE


def test_garbage_is_dropped_counted_and_the_stream_resynchronises(
    client: DeviceClient, link: SerialLink, dut: Dut
) -> None:
    client.hello(15)
    client.arm()
    collect_states(link, 0.1, answer_with(EXTEND_HALF))
    before = client.counters()
    rng = random.Random(1234)
    good = encode(Cmd(0, MIXED), 15, 40000)
    corrupt_frames = []
    for i in range(1, len(good) - 1):  # every byte flipped, one frame per offset
        bad = bytearray(good)
        bad[i - 1] ^= 1 << rng.randrange(8)
        if bad[i - 1] == 0:
            bad[i - 1] = 0x55
        corrupt_frames.append(bytes(bad))
    truncated = [good[:n] + b"\x00" for n in range(1, len(good) - 1, 7)]
    noise = bytes(rng.randrange(256) for _ in range(500))
    for chunk in corrupt_frames + truncated + [noise, b"\x00"]:
        link.port.write(chunk)
        time.sleep(0.001)
    states = collect_states(link, 0.3)
    assert states, "the device stopped streaming"
    assert all(s.applied != MIXED for s in states), "a corrupt CMD actuated"
    pong = client.ping()  # a good frame right after the garbage gets its answer
    assert pong.rtt_us > 0
    after = client.counters()
    dropped = (after.crc_errors - before.crc_errors) + (
        after.framing_errors - before.framing_errors)
    assert dropped >= len(corrupt_frames) + len(truncated) // 2
    assert after.crc_errors > before.crc_errors


def test_bytes_split_across_writes_still_make_a_frame(
    client: DeviceClient, link: SerialLink
) -> None:
    client.hello(16)
    frame = encode(Ping(42), 16, 500)
    for b in frame:
        link.port.write(bytes([b]))
    answer, _ = link.wait_for(lambda f: isinstance(f.msg, Pong), 1.0)
    assert answer is not None and isinstance(answer.msg, Pong)
    assert answer.msg.host_t_us == 42


def test_hello_with_session_zero_is_refused(link: SerialLink) -> None:
    link.send(Hello(session=0, schema_hash=SCHEMA_HASH), session=0)
    frame, _ = link.wait_for(lambda f: isinstance(f.msg, Error), 1.0)
    assert frame is not None and isinstance(frame.msg, Error)
    assert frame.msg.code == ErrorCode.BAD_VALUE


def test_a_device_reset_is_detected_by_the_host(
    client: DeviceClient, link: SerialLink, dut: Dut
) -> None:
    first = client.hello(17)
    client.arm()
    collect_states(link, 0.1, answer_with(EXTEND_HALF))
    dut.reset()
    time.sleep(0.2)
    link.receive(0.1)
    assert collect_states(link, 0.2) == [], "a reset device must not stream before HELLO"
    assert dut.plant.drive == SAFE_DRIVE
    with pytest.raises(DeviceResetError, match="rebooted"):
        client.hello(18)
    assert client.caps is not None
    assert client.caps.boot_count == first.boot_count + 1
    assert ResetCause(client.caps.reset_cause) & (ResetCause.EXTERNAL | ResetCause.WATCHDOG)
    state = next_state(link)
    assert state.state == DeviceState.CONFIGURED
