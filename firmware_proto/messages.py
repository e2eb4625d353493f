"""Typed wire messages of the fourphase protocol (see ``spec.md``, the source of truth).

Every message is a frozen dataclass with ``TYPE`` (its :class:`MsgType`) and a
``pack() -> bytes`` / ``unpack(payload) -> Self`` pair for its payload.  The frame
header and CRC are added by :mod:`firmware_proto.codec`.

Stdlib only.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field, fields
from enum import IntEnum, IntFlag
from typing import ClassVar, Self

from firmware_proto.exceptions import PayloadError

PROTO_MAJOR = 1
PROTO_MINOR = 0
FRAME_VERSION = 1  #: the ``ver`` byte of every frame header

N_VALVES = 16
N_ADC = 16
N_DI = 12
ERROR_TEXT_MAX = 64


class MsgType(IntEnum):
    """Message type byte. Host → device below 0x80, device → host from 0x80."""

    HELLO = 0x01
    CONFIG = 0x02
    ARM = 0x03
    DISARM = 0x04
    ESTOP = 0x05
    CMD = 0x06
    PING = 0x07
    GET_COUNTERS = 0x08
    CAPS = 0x81
    ACK = 0x82
    STATE = 0x83
    COUNTERS = 0x84
    PONG = 0x85
    ERROR = 0x86


class ValveMode(IntEnum):
    """Mode of one valve channel (a pair of coils: extend and contract)."""

    LOCK = 0  #: both coils off; the closed-centre valve holds the cylinder
    EXTEND = 1  #: extend coil driven at the channel's duty
    CONTRACT = 2  #: contract coil driven at the channel's duty


class DeviceState(IntEnum):
    """The device state machine (spec.md, "Device state machine")."""

    SAFE = 0  #: outputs in their safe modes; left only by HELLO (no session) or ARM
    CONFIGURED = 1  #: session open, streaming STATE, outputs safe
    ARMED = 2  #: applying CMDs
    STALE = 3  #: armed, but no valid CMD for T1: outputs held


class StateFlags(IntFlag):
    """Status bits of a STATE frame."""

    NONE = 0
    STALE = 0x01  #: the last valid CMD is older than T1 (outputs held)
    LATCHED = 0x02  #: SAFE is latched; only ARM leaves it
    ESTOP = 0x04  #: the latch was set by ESTOP
    WATCHDOG = 0x08  #: the latch was set by the T2 watchdog
    LATE = 0x10  #: no valid CMD arrived between the previous sample and this one
    CMD_APPLIED = 0x20  #: a CMD was applied since the previous STATE


class ResetCause(IntFlag):
    """Why the device last reset (the AVR's MCUSR bits)."""

    NONE = 0
    POWER_ON = 0x01
    EXTERNAL = 0x02
    BROWNOUT = 0x04
    WATCHDOG = 0x08
    JTAG = 0x10


class AckStatus(IntEnum):
    OK = 0
    REFUSED = 1


class ErrorCode(IntEnum):
    VERSION_MISMATCH = 1  #: HELLO's protocol major differs from the device's
    SCHEMA_MISMATCH = 2  #: HELLO's schema hash differs from the device's
    NO_SESSION = 3  #: a message other than HELLO/PING before any HELLO
    BAD_STATE = 4  #: a message not allowed in the current state
    BAD_CONFIG = 5  #: a CONFIG value out of range
    BAD_LENGTH = 6  #: a payload of the wrong length for its type
    BAD_VALUE = 7  #: a field out of range (e.g. a valve mode of 3)


@dataclass(frozen=True, slots=True)
class Valve:
    """One channel's commanded or applied output."""

    mode: ValveMode = ValveMode.LOCK
    duty: int = 0  #: percent, 0..100


LOCKED: tuple[Valve, ...] = tuple(Valve() for _ in range(N_VALVES))

# Interned values so that decoding builds no new objects on the hot path.
_VALVES: tuple[tuple[Valve, ...], ...] = tuple(
    tuple(Valve(m, d) for d in range(101)) for m in ValveMode
)
_STATE_FLAGS: tuple[StateFlags, ...] = tuple(StateFlags(i) for i in range(256))
_DEVICE_STATES: tuple[DeviceState, ...] = tuple(DeviceState)


def pack_valves(valves: tuple[Valve, ...]) -> bytes:
    """Pack 16 channels as ``modes u32`` (2 bits each, channel 0 in bits 0-1) + ``duty u8[16]``."""
    if len(valves) != N_VALVES:
        raise PayloadError(f"expected {N_VALVES} valve channels, got {len(valves)}")
    modes = 0
    for i, v in enumerate(valves):
        if not 0 <= v.duty <= 100:
            raise PayloadError(f"channel {i}: duty {v.duty} outside 0..100 %")
        modes |= (int(v.mode) & 0x3) << (2 * i)
    return struct.pack("<I", modes) + bytes(v.duty for v in valves)


def unpack_valves(data: bytes) -> tuple[Valve, ...]:
    """Inverse of :func:`pack_valves`; ``data`` is exactly 20 bytes."""
    (modes,) = struct.unpack_from("<I", data)
    table = _VALVES
    try:
        return tuple(
            [table[(modes >> (2 * i)) & 0x3][data[4 + i]] for i in range(N_VALVES)]
        )
    except IndexError:
        for i in range(N_VALVES):
            if (modes >> (2 * i)) & 0x3 > 2:
                raise PayloadError(
                    f"channel {i}: valve mode {(modes >> (2 * i)) & 3} is not lock/extend/contract"
                ) from None
            if data[4 + i] > 100:
                raise PayloadError(f"channel {i}: duty {data[4 + i]} outside 0..100 %") from None
        raise


def pack_safe_modes(modes: tuple[ValveMode, ...]) -> int:
    if len(modes) != N_VALVES:
        raise PayloadError(f"expected {N_VALVES} safe modes, got {len(modes)}")
    word = 0
    for i, m in enumerate(modes):
        word |= (int(m) & 0x3) << (2 * i)
    return word


def unpack_safe_modes(word: int) -> tuple[ValveMode, ...]:
    out = []
    for i in range(N_VALVES):
        m = (word >> (2 * i)) & 0x3
        if m > 2:
            raise PayloadError(f"channel {i}: safe mode {m} is not lock/extend/contract")
        out.append(ValveMode(m))
    return tuple(out)


class _Fixed:
    """Mixin for messages whose payload is one ``struct`` layout of their fields in order."""

    TYPE: ClassVar[MsgType]
    FMT: ClassVar[str]

    def pack(self) -> bytes:
        values = [getattr(self, f.name) for f in fields(self)]  # type: ignore[arg-type]
        try:
            return struct.pack(self.FMT, *[int(v) for v in values])
        except struct.error as exc:
            raise PayloadError(f"{self.TYPE.name}: {exc}") from exc

    @classmethod
    def unpack(cls, payload: bytes) -> Self:
        size = struct.calcsize(cls.FMT)
        if len(payload) != size:
            raise PayloadError(f"{cls.TYPE.name}: payload {len(payload)} bytes, expected {size}")
        return cls(*struct.unpack(cls.FMT, payload))


@dataclass(frozen=True, slots=True)
class Hello(_Fixed):
    """Host opens (or re-opens) a session. The frame header's session is the one requested."""

    TYPE: ClassVar[MsgType] = MsgType.HELLO
    FMT: ClassVar[str] = "<BBHI"
    proto_major: int = PROTO_MAJOR
    proto_minor: int = PROTO_MINOR
    session: int = 1
    schema_hash: int = 0


@dataclass(frozen=True, slots=True)
class Caps(_Fixed):
    """Device capabilities, the answer to HELLO."""

    TYPE: ClassVar[MsgType] = MsgType.CAPS
    FMT: ClassVar[str] = "<BBBBBBBBBBHHII"
    proto_major: int
    proto_minor: int
    fw_major: int
    fw_minor: int
    fw_patch: int
    reset_cause: int  #: ResetCause bits
    n_valves: int
    n_adc: int
    n_di: int
    adc_bits: int
    max_rate_hz: int
    mtu: int
    schema_hash: int
    boot_count: int


@dataclass(frozen=True, slots=True)
class Config:
    """Loop and safety configuration; answered by ACK (or ERROR BAD_CONFIG)."""

    TYPE: ClassVar[MsgType] = MsgType.CONFIG
    FMT: ClassVar[str] = "<HHHHBI"
    rate_hz: int = 200
    t1_stale_ms: int = 20
    t2_watchdog_ms: int = 100
    pwm_period_ms: int = 20
    debounce_ms: int = 5
    safe_modes: tuple[ValveMode, ...] = field(
        default_factory=lambda: tuple(ValveMode.LOCK for _ in range(N_VALVES))
    )

    def pack(self) -> bytes:
        try:
            return struct.pack(
                self.FMT,
                self.rate_hz,
                self.t1_stale_ms,
                self.t2_watchdog_ms,
                self.pwm_period_ms,
                self.debounce_ms,
                pack_safe_modes(self.safe_modes),
            )
        except struct.error as exc:
            raise PayloadError(f"CONFIG: {exc}") from exc

    @classmethod
    def unpack(cls, payload: bytes) -> Config:
        if len(payload) != struct.calcsize(cls.FMT):
            raise PayloadError(f"CONFIG: payload {len(payload)} bytes, expected 13")
        r, t1, t2, pwm, deb, modes = struct.unpack(cls.FMT, payload)
        return cls(r, t1, t2, pwm, deb, unpack_safe_modes(modes))


@dataclass(frozen=True, slots=True)
class _Empty:
    TYPE: ClassVar[MsgType]

    def pack(self) -> bytes:
        return b""

    @classmethod
    def unpack(cls, payload: bytes) -> Self:
        if payload:
            raise PayloadError(f"{cls.TYPE.name}: payload {len(payload)} bytes, expected 0")
        return cls()


@dataclass(frozen=True, slots=True)
class Arm(_Empty):
    TYPE: ClassVar[MsgType] = MsgType.ARM


@dataclass(frozen=True, slots=True)
class Disarm(_Empty):
    TYPE: ClassVar[MsgType] = MsgType.DISARM


@dataclass(frozen=True, slots=True)
class Estop(_Empty):
    TYPE: ClassVar[MsgType] = MsgType.ESTOP


@dataclass(frozen=True, slots=True)
class GetCounters(_Empty):
    TYPE: ClassVar[MsgType] = MsgType.GET_COUNTERS


@dataclass(frozen=True, slots=True)
class Cmd:
    """The whole output state, every time. ``answers`` is the STATE sample_seq it answers."""

    TYPE: ClassVar[MsgType] = MsgType.CMD
    answers: int = 0
    valves: tuple[Valve, ...] = LOCKED

    def pack(self) -> bytes:
        return struct.pack("<I", self.answers & 0xFFFFFFFF) + pack_valves(self.valves)

    @classmethod
    def unpack(cls, payload: bytes) -> Cmd:
        if len(payload) != 24:
            raise PayloadError(f"CMD: payload {len(payload)} bytes, expected 24")
        (answers,) = struct.unpack_from("<I", payload)
        return cls(answers, unpack_valves(payload[4:]))


_STATE_HEAD = struct.Struct("<QI16HHHQ")  # t_us, sample_seq, adc[16], di, cmd_seq, cmd_t_us


@dataclass(frozen=True, slots=True)
class State:
    """One sample, streamed by the device at the configured rate.

    ``adc`` is a tuple of 16 raw counts (0..2**adc_bits-1); ``di`` holds the 12
    debounced digital inputs in bits 0..11 (1 = switch closed).
    """

    TYPE: ClassVar[MsgType] = MsgType.STATE
    t_us: int
    sample_seq: int
    adc: tuple[int, ...]
    di: int
    cmd_seq: int  #: header seq of the last CMD applied (0 if none yet)
    cmd_t_us: int  #: device time at which it was applied
    applied: tuple[Valve, ...]  #: the outputs actually driven at sampling time
    state: DeviceState
    flags: StateFlags

    SIZE: ClassVar[int] = _STATE_HEAD.size + 20 + 2

    def pack(self) -> bytes:
        if len(self.adc) != N_ADC:
            raise PayloadError(f"STATE: expected {N_ADC} A/D values, got {len(self.adc)}")
        try:
            head = _STATE_HEAD.pack(
                self.t_us, self.sample_seq, *self.adc, self.di, self.cmd_seq, self.cmd_t_us
            )
        except struct.error as exc:
            raise PayloadError(f"STATE: {exc}") from exc
        return head + pack_valves(self.applied) + bytes((int(self.state), int(self.flags)))

    @classmethod
    def unpack(cls, payload: bytes) -> State:
        if len(payload) != cls.SIZE:
            raise PayloadError(f"STATE: payload {len(payload)} bytes, expected {cls.SIZE}")
        v = _STATE_HEAD.unpack_from(payload)
        n = _STATE_HEAD.size
        st = payload[n + 20]
        if st > 3:
            raise PayloadError(f"STATE: device state {st} unknown")
        return cls(
            t_us=v[0],
            sample_seq=v[1],
            adc=tuple(v[2:18]),
            di=v[18],
            cmd_seq=v[19],
            cmd_t_us=v[20],
            applied=unpack_valves(payload[n : n + 20]),
            state=_DEVICE_STATES[st],
            flags=_STATE_FLAGS[payload[n + 21]],
        )


@dataclass(frozen=True, slots=True)
class Ack(_Fixed):
    TYPE: ClassVar[MsgType] = MsgType.ACK
    FMT: ClassVar[str] = "<BHB"
    ref_type: int
    ref_seq: int
    status: int = AckStatus.OK


@dataclass(frozen=True, slots=True)
class Counters(_Fixed):
    """Device health counters (all u32, saturating)."""

    TYPE: ClassVar[MsgType] = MsgType.COUNTERS
    FMT: ClassVar[str] = "<10I"
    frames_rx: int = 0
    frames_tx: int = 0
    crc_errors: int = 0
    framing_errors: int = 0
    seq_gaps: int = 0
    late_cmds: int = 0
    wdt_trips: int = 0
    rx_overflows: int = 0
    rejected_cmds: int = 0
    worst_loop_us: int = 0


@dataclass(frozen=True, slots=True)
class Ping(_Fixed):
    TYPE: ClassVar[MsgType] = MsgType.PING
    FMT: ClassVar[str] = "<Q"
    host_t_us: int = 0


@dataclass(frozen=True, slots=True)
class Pong(_Fixed):
    """``host_t_us`` echoed; device time at PING receipt and at PONG transmission."""

    TYPE: ClassVar[MsgType] = MsgType.PONG
    FMT: ClassVar[str] = "<QQQ"
    host_t_us: int
    device_rx_us: int
    device_tx_us: int


@dataclass(frozen=True, slots=True)
class Error:
    """``code`` (ErrorCode), the type of the message refused, and UTF-8 text (≤ 64 bytes)."""

    TYPE: ClassVar[MsgType] = MsgType.ERROR
    code: int
    ref_type: int
    text: str = ""

    def pack(self) -> bytes:
        raw = self.text.encode("utf-8")[:ERROR_TEXT_MAX]
        return bytes((self.code & 0xFF, self.ref_type & 0xFF)) + raw

    @classmethod
    def unpack(cls, payload: bytes) -> Error:
        if not 2 <= len(payload) <= 2 + ERROR_TEXT_MAX:
            raise PayloadError(f"ERROR: payload {len(payload)} bytes, expected 2..66")
        return cls(payload[0], payload[1], payload[2:].decode("utf-8", errors="replace"))


Message = (
    Hello | Caps | Config | Arm | Disarm | Estop | Cmd | Ping | GetCounters
    | Ack | State | Counters | Pong | Error
)

MESSAGE_TYPES: dict[MsgType, type[Message]] = {
    cls.TYPE: cls
    for cls in (Hello, Caps, Config, Arm, Disarm, Estop, Cmd, Ping, GetCounters,
                Ack, State, Counters, Pong, Error)
}

#: Canonical text of every payload layout; its CRC-32C is the schema hash (spec.md §Schema).
SCHEMA_TEXT = ";".join(
    [
        "HELLO=01:u8 major,u8 minor,u16 session,u32 schema",
        "CONFIG=02:u16 rate_hz,u16 t1_ms,u16 t2_ms,u16 pwm_ms,u8 debounce_ms,u32 safe_modes",
        "ARM=03:",
        "DISARM=04:",
        "ESTOP=05:",
        "CMD=06:u32 answers,u32 modes,u8[16] duty",
        "PING=07:u64 host_t_us",
        "GET_COUNTERS=08:",
        "CAPS=81:u8 major,u8 minor,u8 fw_major,u8 fw_minor,u8 fw_patch,u8 reset_cause,"
        "u8 n_valves,u8 n_adc,u8 n_di,u8 adc_bits,u16 max_rate_hz,u16 mtu,u32 schema,u32 boots",
        "ACK=82:u8 ref_type,u16 ref_seq,u8 status",
        "STATE=83:u64 t_us,u32 sample_seq,u16[16] adc,u16 di,u16 cmd_seq,u64 cmd_t_us,"
        "u32 modes,u8[16] duty,u8 state,u8 flags",
        "COUNTERS=84:u32[10] rx,tx,crc,framing,gaps,late,wdt,overflow,rejected,worst_loop_us",
        "PONG=85:u64 host_t_us,u64 rx_us,u64 tx_us",
        "ERROR=86:u8 code,u8 ref_type,u8[0..64] text",
    ]
)
