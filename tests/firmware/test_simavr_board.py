"""The real firmware ELF in simavr behind SimavrBoard: serial link, plant socket, reset."""

from __future__ import annotations

import time
from collections.abc import Iterator

import pytest
import serial

from firmware_proto import SCHEMA_HASH, SCHEMA_HASH_1_0, FrameDecoder, encode
from firmware_proto.codec import Frame
from firmware_proto.expander import StateExpander
from firmware_proto.messages import (
    Arm,
    Caps,
    Cmd,
    DeviceState,
    Hello,
    Message,
    ResetCause,
    State,
    StateCompact,
    Valve,
    ValveMode,
)
from hil.plant import HeldPlant
from hil.simavr import SimavrBoard

from ..simavr_tools import needs_simavr

pytestmark = [
    pytest.mark.simavr,
    pytest.mark.hil,
    needs_simavr,
]

SESSION = 7
HALF_MIXED = tuple(Valve(ValveMode(1 + i % 2), 10 + 5 * i) for i in range(16))


class Host:
    """A minimal host on the board's pty (compact samples expanded, as the gateway does)."""

    def __init__(self, url: str) -> None:
        self.port = serial.serial_for_url(url, baudrate=1_000_000, timeout=0.01)
        self.decoder = FrameDecoder()
        self.expander = StateExpander()
        self.seq = 0
        self.raw: list[Frame] = []  #: every frame as it came (compact ones unexpanded)

    def send(self, msg: Message, session: int = SESSION) -> None:
        self.expander.sent(Frame(session, self.seq, msg))
        self.port.write(encode(msg, session, self.seq))
        self.seq += 1

    def frames(self, seconds: float) -> Iterator[Frame]:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            got = self.decoder.feed(self.port.read(self.port.in_waiting or 1))
            self.raw += got
            yield from self.expander.expand(got)

    def first(self, kind: type, seconds: float = 2.0) -> Frame:
        for f in self.frames(seconds):
            if isinstance(f.msg, kind):
                return f
        raise AssertionError(f"no {kind.__name__} within {seconds} s")


@pytest.fixture
def plant() -> HeldPlant:
    return HeldPlant()


@pytest.fixture
def board(plant: HeldPlant) -> Iterator[SimavrBoard]:
    with SimavrBoard(plant=plant, drive_window_ms=20) as b:
        yield b


def test_the_board_boots_safe_and_answers_hello_with_power_on_caps(board: SimavrBoard) -> None:
    host = Host(board.url)
    host.send(Hello(1, 1, SESSION, SCHEMA_HASH))
    caps = host.first(Caps)
    assert caps.session == SESSION
    assert isinstance(caps.msg, Caps)
    assert caps.msg.boot_count == 1
    assert caps.msg.reset_cause & ResetCause.POWER_ON
    state = host.first(State).msg
    assert isinstance(state, State) and state.state == DeviceState.CONFIGURED


def test_plant_inputs_reach_the_state_and_commands_reach_the_coils(
    board: SimavrBoard, plant: HeldPlant
) -> None:
    adc = [(37 * i + 5) % 1024 for i in range(16)]
    plant.set_inputs(adc=adc, di=0b1010_0101_1100)
    host = Host(board.url)
    host.send(Hello(1, 1, SESSION, SCHEMA_HASH))
    host.send(Arm())
    last: State | None = None
    for f in host.frames(0.5):
        if isinstance(f.msg, State):
            last = f.msg
            host.send(Cmd(f.msg.sample_seq, HALF_MIXED))
    assert last is not None
    assert list(last.adc) == adc
    assert last.di == 0b1010_0101_1100
    assert last.applied == HALF_MIXED
    sign = {ValveMode.EXTEND: 1.0, ValveMode.CONTRACT: -1.0}
    want = [sign[v.mode] * v.duty / 100 for v in HALF_MIXED]
    assert plant.drive == pytest.approx(want, abs=0.02)
    stats = board.stats()
    assert stats.values["both_on"] == 0
    assert stats.section("sample")[0] > 20
    compact = [f for f in host.raw if isinstance(f.msg, StateCompact)]
    assert len(compact) > 20, "a 1.1 session streams compact samples"
    assert host.expander.counters.dropped == 0 and host.expander.counters.expanded >= len(
        compact)


def test_a_1_0_host_still_gets_full_states_from_the_1_1_firmware(board: SimavrBoard) -> None:
    host = Host(board.url)
    host.send(Hello(1, 0, SESSION, SCHEMA_HASH_1_0))
    caps = host.first(Caps).msg
    assert isinstance(caps, Caps)
    assert (caps.proto_minor, caps.schema_hash) == (0, SCHEMA_HASH_1_0)
    list(host.frames(0.3))
    kinds = {type(f.msg) for f in host.raw}
    assert State in kinds and StateCompact not in kinds


def test_a_reset_reboots_safe_with_the_boot_count_up_and_an_external_cause(
    board: SimavrBoard, plant: HeldPlant
) -> None:
    host = Host(board.url)
    host.send(Hello(1, 1, SESSION, SCHEMA_HASH))
    host.send(Arm())
    for f in host.frames(0.2):
        if isinstance(f.msg, State):
            host.send(Cmd(f.msg.sample_seq, HALF_MIXED))
    board.reset()
    time.sleep(0.1)
    list(host.frames(0.05))  # what was sent before the reset
    assert plant.drive == (0.0,) * 16
    assert [f for f in host.frames(0.1) if isinstance(f.msg, State)] == []
    host.send(Hello(1, 1, SESSION + 1, SCHEMA_HASH), session=SESSION + 1)
    caps = host.first(Caps).msg
    assert isinstance(caps, Caps)
    assert caps.boot_count == 2
    assert caps.reset_cause & ResetCause.EXTERNAL


def test_lockstep_hands_the_plant_every_millisecond_in_order() -> None:
    class Recorder(HeldPlant):
        def __init__(self) -> None:
            super().__init__()
            self.times: list[int] = []

        def advance(self, t_us: int, drive: object) -> None:
            self.times.append(t_us)
            super().advance(t_us, drive)  # type: ignore[arg-type]

    rec = Recorder()
    with SimavrBoard(plant=rec, lockstep=True):
        time.sleep(0.5)
    steps = {b - a for a, b in zip(rec.times, rec.times[1:], strict=False)}
    assert len(rec.times) > 100
    assert steps == {1000}


class BouncingSwitch(HeldPlant):
    """DI 0 every 100 ms: open 50 ms, bouncing (toggling each ms) 10 ms, closed 40 ms."""

    def sense(self) -> tuple[tuple[int, ...], int]:
        adc, _ = super().sense()
        phase = (self.t_us // 1000) % 100
        closed = phase >= 60 or (phase >= 50 and phase % 2 == 0)
        return adc, int(closed)


def test_a_bouncing_switch_is_debounced_before_it_reaches_the_state() -> None:
    plant = BouncingSwitch()
    with SimavrBoard(plant=plant, lockstep=True) as board:
        host = Host(board.url)
        host.send(Hello(1, 1, SESSION, SCHEMA_HASH))
        states = [f.msg for f in host.frames(1.5) if isinstance(f.msg, State)]
    assert len(states) > 100
    # STATE.t_us is the device clock, which starts when the firmware starts its timer,
    # after the boot count in EEPROM and the init: it runs 1-4 ms behind the plant's AVR
    # clock. The plant's closure at 60 ms plus the 5 ms debounce shows from device time
    # 62.3-63.2 ms on (measured over sample phases; at 63 ms this check failed in CI
    # now and then), so "still open" is asserted up to 61 ms.
    for s in states:
        phase = (s.t_us // 1000) % 100
        bit = s.di & 1
        if 7 <= phase <= 61:  # open, bouncing, or closed less than the debounce time
            assert bit == 0, f"switch reads closed at phase {phase} ms"
        elif 67 <= phase <= 99:  # closed for longer than the debounce time
            assert bit == 1, f"switch reads open at phase {phase} ms"
