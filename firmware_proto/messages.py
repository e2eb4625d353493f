"""Typed wire messages of the fourphase protocol (see ``spec.md``, the source of truth).

Every message is a frozen dataclass with ``TYPE`` (its :class:`MsgType`) and a
``pack() -> bytes`` / ``unpack(payload) -> Self`` pair for its payload.  The frame
header and CRC are added by :mod:`firmware_proto.codec`.  Protocol 1.1 adds GET_STATE,
STATE_COMPACT and COUNTERS_EXT to the messages of 1.0 (spec.md 4, 7).

Stdlib only.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field, fields
from enum import IntEnum, IntFlag
from typing import ClassVar, Self

from firmware_proto.exceptions import PayloadError
from firmware_proto.fields import (
    ADC10_SIZE,
    LOCKED,
    N_ADC,
    N_VALVES,
    Valve,
    ValveMode,
    pack_adc10,
    pack_safe_modes,
    pack_valves,
    unpack_adc10,
    unpack_safe_modes,
    unpack_valves,
    valve_digest,
)
from firmware_proto.schema import SCHEMA_TEXT, SCHEMA_TEXT_1_0

PROTO_MAJOR = 1
PROTO_MINOR = 1  #: the newest minor this package speaks; it speaks 1.0 too
FRAME_VERSION = 1  #: the ``ver`` byte of every frame header

N_DI = 12
ERROR_TEXT_MAX = 64
CMD_AGE_UNKNOWN = 0xFFFF  #: STATE_COMPACT ``cmd_age_us``: 65535 us or more (saturated)

__all__ = [
    "ADC10_SIZE", "CMD_AGE_UNKNOWN", "ERROR_TEXT_MAX", "FRAME_VERSION", "LOCKED",
    "MESSAGE_TYPES", "N_ADC", "N_DI", "N_VALVES", "PROTO_MAJOR", "PROTO_MINOR", "SCHEMA_TEXT",
    "SCHEMA_TEXT_1_0", "Ack", "AckStatus", "Arm", "Caps", "Cmd", "Config", "Counters",
    "CountersExt", "DeviceState", "Disarm", "Error", "ErrorCode", "Estop", "GetCounters",
    "GetState", "Hello", "Message", "MsgType", "Ping", "Pong", "ResetCause", "State",
    "StateCompact", "StateFlags", "Valve", "ValveMode", "pack_adc10", "pack_safe_modes",
    "pack_valves", "unpack_adc10", "unpack_safe_modes", "unpack_valves", "valve_digest",
]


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
    GET_STATE = 0x09  #: 1.1
    CAPS = 0x81
    ACK = 0x82
    STATE = 0x83
    COUNTERS = 0x84
    PONG = 0x85
    ERROR = 0x86
    STATE_COMPACT = 0x87  #: 1.1
    COUNTERS_EXT = 0x88  #: 1.1


class DeviceState(IntEnum):
    """The device state machine (spec.md, "Device state machine")."""

    SAFE = 0  #: outputs in their safe modes; latched SAFE is left only by ARM or a HELLO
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


# Interned values so that decoding builds no new objects on the hot path.
_STATE_FLAGS: tuple[StateFlags, ...] = tuple(StateFlags(i) for i in range(256))
_DEVICE_STATES: tuple[DeviceState, ...] = tuple(DeviceState)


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
        # positional, in field order: t_us, sample_seq, adc, di, cmd_seq, cmd_t_us,
        # applied, state, flags
        return cls(v[0], v[1], v[2:18], v[18], v[19], v[20],
                   unpack_valves(payload[n : n + 20]), _DEVICE_STATES[st],
                   _STATE_FLAGS[payload[n + 21]])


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


# ------------------------------------------------------------------ protocol 1.1
@dataclass(frozen=True, slots=True)
class GetState(_Empty):
    """1.1: ask for the next sample as a full STATE (answered by that STATE, no ACK)."""

    TYPE: ClassVar[MsgType] = MsgType.GET_STATE


@dataclass(frozen=True, slots=True)
class CountersExt(Counters):
    """1.1: the answer to GET_COUNTERS: the ten counters of 1.0 and ``tx_dropped``."""

    TYPE: ClassVar[MsgType] = MsgType.COUNTERS_EXT
    FMT: ClassVar[str] = "<11I"
    tx_dropped: int = 0  #: frames not sent because the transmit buffer was full


_COMPACT = struct.Struct("<HHH")  # cmd_seq, cmd_age_us, digest
_COMPACT_SIZE = 3 + 1 + ADC10_SIZE + 3 + _COMPACT.size  # 33


@dataclass(frozen=True, slots=True)
class StateCompact:
    """1.1: one sample in 33 bytes (spec.md 4, STATE_COMPACT).

    The host turns it into a :class:`State` with a
    :class:`~firmware_proto.expander.StateExpander`: ``t_us`` and ``sample_seq`` carry only
    their low 24 and 8 bits, ``cmd_t_us`` is ``t_us - cmd_age_us``, and the applied outputs
    are not repeated: they are the safe outputs (``safe_outputs``) or those of the CMD
    ``cmd_seq``, confirmed by ``digest`` (:func:`~firmware_proto.fields.valve_digest`).
    """

    TYPE: ClassVar[MsgType] = MsgType.STATE_COMPACT
    SIZE: ClassVar[int] = _COMPACT_SIZE
    t_us24: int  #: device time at sampling, low 24 bits
    seq8: int  #: sample_seq, low 8 bits
    adc: tuple[int, ...]  #: 16 counts of 10 bits
    di: int
    state: DeviceState
    flags: StateFlags  #: bits 0x01..0x20 of STATE's flags
    safe_outputs: bool  #: the outputs driven are the safe modes (not a CMD's)
    cmd_seq: int
    cmd_age_us: int  #: t_us - cmd_t_us, saturated at CMD_AGE_UNKNOWN
    digest: int  #: low 16 bits of the CRC-32C of the applied valve block

    @classmethod
    def of(cls, state: State, safe_outputs: bool) -> StateCompact:
        """The compact form of ``state`` (what a 1.1 device sends instead of it)."""
        age = min(state.t_us - state.cmd_t_us, CMD_AGE_UNKNOWN)
        return cls(state.t_us & 0xFFFFFF, state.sample_seq & 0xFF, state.adc, state.di,
                   state.state, state.flags, safe_outputs, state.cmd_seq, age,
                   valve_digest(state.applied))

    def pack(self) -> bytes:
        if not (0 <= self.di < 1 << N_DI and 0 <= int(self.flags) < 0x40):
            raise PayloadError(f"STATE_COMPACT: di 0x{self.di:x} or flags "
                               f"0x{int(self.flags):x} does not fit")
        word = self.di | int(self.state) << 12 | int(self.flags) << 14 | int(
            self.safe_outputs) << 20
        try:
            tail = _COMPACT.pack(self.cmd_seq, self.cmd_age_us, self.digest)
            head = (self.t_us24.to_bytes(3, "little") + bytes((self.seq8,)))
        except (struct.error, OverflowError, ValueError) as exc:
            raise PayloadError(f"STATE_COMPACT: {exc}") from exc
        return head + pack_adc10(self.adc) + word.to_bytes(3, "little") + tail

    @classmethod
    def unpack(cls, payload: bytes) -> StateCompact:
        if len(payload) != cls.SIZE:
            raise PayloadError(f"STATE_COMPACT: payload {len(payload)} bytes, "
                               f"expected {cls.SIZE}")
        word = int.from_bytes(payload[24:27], "little")
        if word >> 21:
            raise PayloadError(f"STATE_COMPACT: reserved bits set (0x{word >> 21:x})")
        cmd_seq, age, digest = _COMPACT.unpack_from(payload, 27)
        return cls(
            t_us24=int.from_bytes(payload[0:3], "little"),
            seq8=payload[3],
            adc=unpack_adc10(payload[4:24]),
            di=word & 0xFFF,
            state=_DEVICE_STATES[(word >> 12) & 3],
            flags=_STATE_FLAGS[(word >> 14) & 0x3F],
            safe_outputs=bool(word >> 20),
            cmd_seq=cmd_seq,
            cmd_age_us=age,
            digest=digest,
        )


Message = (
    Hello | Caps | Config | Arm | Disarm | Estop | Cmd | Ping | GetCounters | GetState
    | Ack | State | Counters | Pong | Error | StateCompact | CountersExt
)

MESSAGE_TYPES: dict[MsgType, type[Message]] = {
    cls.TYPE: cls
    for cls in (Hello, Caps, Config, Arm, Disarm, Estop, Cmd, Ping, GetCounters, GetState,
                Ack, State, Counters, Pong, Error, StateCompact, CountersExt)
}
