"""Write the golden vectors (run once; the files are then frozen and checked by the tests).

    python -m firmware_proto.vectors.generate            # writes only missing files
    python -m firmware_proto.vectors.generate --force    # only for a protocol version bump

The files of protocol 1.0 (``messages.json``, ``cobs.json``, ``crc.json``,
``corrupt.json``, ``schema.json``) were frozen with 1.0 and are unchanged by 1.1: every
1.0 layout is a 1.1 layout too.  Protocol 1.1 added its own files next to them
(``messages_1_1.json``, ``corrupt_1_1.json``, ``schema_1_1.json``, ``link_rates.json``)
instead of regenerating the old ones.

Every vector file is a JSON array with exactly one vector object per line, so that the
C tests can read it with a line scanner (no JSON library on the firmware side):

- ``messages.json``: ``{"name", "type", "session", "seq", "flat": [ints in wire order],
  "payload_hex", "frame_hex"}``; ``frame_hex`` includes the trailing 00 delimiter.
- ``cobs.json``: ``{"name", "raw_hex", "cobs_hex"}`` (no delimiter).
- ``crc.json``: ``{"name", "data_hex", "crc32c"}``.
- ``corrupt.json``: ``{"name", "frame_hex", "reason"}``: frames a decoder must drop,
  with the decoder counter that must count them (crc, cobs, type, version, payload, oversize).
- ``schema.json``: ``{"schema_text", "schema_hash"}`` (1.0); ``schema_1_1.json`` likewise.
- ``link_rates.json``: ``{"bits_per_s", "minor", "scan_max_hz", "max_rate_hz"}``: the
  highest rate a line carries (spec.md 6, ``firmware_proto.linkrate``).
"""

from __future__ import annotations

import argparse
import json
import struct
import sys
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from firmware_proto import SCHEMA_HASH, SCHEMA_HASH_1_0, crc32c, encode
from firmware_proto.cobs import cobs_encode
from firmware_proto.codec import HEADER
from firmware_proto.linkrate import link_max_rate_hz
from firmware_proto.messages import (
    CMD_AGE_UNKNOWN,
    FRAME_VERSION,
    LOCKED,
    SCHEMA_TEXT,
    SCHEMA_TEXT_1_0,
    Ack,
    Arm,
    Caps,
    Cmd,
    Config,
    Counters,
    CountersExt,
    DeviceState,
    Disarm,
    Error,
    Estop,
    GetCounters,
    GetState,
    Hello,
    Message,
    MsgType,
    Ping,
    Pong,
    State,
    StateCompact,
    StateFlags,
    Valve,
    ValveMode,
    valve_digest,
)

HERE = Path(__file__).resolve().parent


def flat(msg: Message) -> list[int]:
    """The message's fields as integers in wire order (valves: 16 modes, then 16 duties)."""
    if isinstance(msg, Cmd):
        return [msg.answers, *[int(v.mode) for v in msg.valves], *[v.duty for v in msg.valves]]
    if isinstance(msg, State):
        return [msg.t_us, msg.sample_seq, *msg.adc, msg.di, msg.cmd_seq, msg.cmd_t_us,
                *[int(v.mode) for v in msg.applied], *[v.duty for v in msg.applied],
                int(msg.state), int(msg.flags)]
    if isinstance(msg, StateCompact):
        return [msg.t_us24, msg.seq8, *msg.adc, msg.di, int(msg.state), int(msg.flags),
                int(msg.safe_outputs), msg.cmd_seq, msg.cmd_age_us, msg.digest]
    if isinstance(msg, Config):
        return [msg.rate_hz, msg.t1_stale_ms, msg.t2_watchdog_ms, msg.pwm_period_ms,
                msg.debounce_ms, *[int(m) for m in msg.safe_modes]]
    if isinstance(msg, Error):
        return [msg.code, msg.ref_type, *msg.text.encode("utf-8")]
    return [int(getattr(msg, name)) for name in msg.__dataclass_fields__
            if not name.isupper()]


def _valves(pattern: Iterable[tuple[int, int]]) -> tuple[Valve, ...]:
    return tuple(Valve(ValveMode(m), d) for m, d in pattern)


def messages() -> list[tuple[str, Message, int, int]]:
    mixed = _valves(((i % 3), (i * 7) % 101) for i in range(16))
    full = _valves((1 if i % 2 else 2, 100) for i in range(16))
    return [
        ("hello_default", Hello(1, 0, 1, SCHEMA_HASH_1_0), 1, 0),
        ("hello_major2", Hello(2, 0, 7, SCHEMA_HASH_1_0), 7, 0),
        ("hello_badschema", Hello(1, 0, 3, 0xDEADBEEF), 3, 0),
        ("caps_typical", Caps(1, 0, 0, 1, 0, 0x01, 16, 16, 12, 10, 500, 128, SCHEMA_HASH_1_0,
                              1), 1, 0),
        ("caps_after_wdt", Caps(1, 0, 0, 1, 0, 0x08, 16, 16, 12, 10, 500, 128, SCHEMA_HASH_1_0,
                                4242), 0x1234, 1),
        ("config_default", Config(), 1, 1),
        ("config_safe_extend", Config(500, 10, 50, 10, 3,
                                      tuple(ValveMode(i % 3) for i in range(16))), 9, 2),
        ("arm", Arm(), 1, 2),
        ("disarm", Disarm(), 1, 3),
        ("estop", Estop(), 1, 4),
        ("get_counters", GetCounters(), 1, 5),
        ("cmd_all_locked", Cmd(0, LOCKED), 1, 6),
        ("cmd_mixed", Cmd(123456, mixed), 1, 7),
        ("cmd_full_duty", Cmd(0xFFFFFFFF, full), 0xFFFF, 0xFFFF),
        ("ping", Ping(0x0102030405060708), 1, 8),
        ("state_boot", State(0, 0, (0,) * 16, 0, 0, 0, LOCKED, DeviceState.CONFIGURED,
                             StateFlags.NONE), 1, 0),
        ("state_armed", State(1_234_567_890_123, 246_913, tuple(102 + 51 * i for i in range(16)),
                              0b1010_0000_0101, 4321, 1_234_567_885_000, mixed,
                              DeviceState.ARMED, StateFlags.CMD_APPLIED), 1, 246_913 & 0xFFFF),
        ("state_latched_wdt", State(2**40 + 5, 2**32 - 1, (1023,) * 16, 0xFFF, 65535,
                                    2**40, LOCKED, DeviceState.SAFE,
                                    StateFlags.LATCHED | StateFlags.WATCHDOG | StateFlags.LATE),
         2, 3),
        ("ack_arm", Ack(int(MsgType.ARM), 2, 0), 1, 1),
        ("ack_refused", Ack(int(MsgType.CONFIG), 9, 1), 1, 2),
        ("counters_zero", Counters(), 1, 3),
        ("counters_busy", Counters(100000, 99999, 3, 2, 1, 7, 1, 0, 4, 812), 1, 4),
        ("pong", Pong(0x0102030405060708, 1_000_000, 1_000_042), 1, 5),
        ("error_version", Error(1, int(MsgType.HELLO), "protocol major 2 not supported; "
                                "device speaks 1.0"), 0, 1),
        ("error_empty_text", Error(4, int(MsgType.CMD), ""), 1, 2),
    ]


def messages_1_1() -> list[tuple[str, Message, int, int]]:
    """Protocol 1.1: HELLO/CAPS of a 1.1 session and the three messages 1.1 added."""
    mixed = _valves(((i % 3), (i * 7) % 101) for i in range(16))
    armed = State(1_234_567_890_123, 246_913, tuple(102 + 51 * i for i in range(16)),
                  0b1010_0000_0101, 4321, 1_234_567_885_000, mixed, DeviceState.ARMED,
                  StateFlags.CMD_APPLIED)
    stale = State(2**33 + 77, 1000, (0, 1023) * 8, 0xFFF, 65535, 2**33 + 77 - 65534,
                  mixed, DeviceState.STALE, StateFlags.STALE | StateFlags.LATE)
    latched = State(2**40 + 5, 2**32 - 1, (1023,) * 16, 0xFFF, 12, 2**40 - 10**6, LOCKED,
                    DeviceState.SAFE, StateFlags.LATCHED | StateFlags.WATCHDOG | StateFlags.LATE)
    return [
        ("hello_1_1", Hello(1, 1, 1, SCHEMA_HASH), 1, 0),
        ("caps_1_1_57600", Caps(1, 1, 0, 2, 0, 0x01, 16, 16, 12, 10, 113, 128, SCHEMA_HASH, 3),
         1, 0),
        ("get_state", GetState(), 1, 9),
        ("state_compact_armed", StateCompact.of(armed, safe_outputs=False), 1, 246_913 & 0xFFFF),
        ("state_compact_stale", StateCompact.of(stale, safe_outputs=False), 0xBEEF, 7),
        ("state_compact_latched", StateCompact.of(latched, safe_outputs=True), 2, 3),
        ("state_compact_zero", StateCompact(0, 0, (0,) * 16, 0, DeviceState.SAFE,
                                            StateFlags.NONE, False, 0, 0, 0), 1, 0),
        ("state_compact_max", StateCompact(0xFFFFFF, 0xFF, (1023,) * 16, 0xFFF,
                                           DeviceState.STALE, StateFlags(0x3F), True, 0xFFFF,
                                           CMD_AGE_UNKNOWN, 0xFFFF), 0xFFFF, 0xFFFF),
        ("counters_ext", CountersExt(100000, 99999, 3, 2, 1, 7, 1, 0, 4, 812, 55), 1, 4),
        ("state_compact_digest_of_locked", StateCompact(12, 34, (512,) * 16, 0,
                                                        DeviceState.CONFIGURED, StateFlags.NONE,
                                                        True, 0, 12, valve_digest(LOCKED)),
         1, 5),
    ]


def corrupt_1_1() -> list[dict[str, Any]]:
    ok = StateCompact(1, 2, (3,) * 16, 4, DeviceState.ARMED, StateFlags.NONE, False, 5, 6,
                      7).pack()
    reserved = bytearray(ok)
    reserved[26] |= 0x20  # bit 21 of the word: reserved, must be 0
    return [
        {"name": "state_compact_short",
         "frame_hex": _frame(_with_crc(HEADER.pack(1, 0x87, 1, 2) + ok[:-1])),
         "reason": "payload"},
        {"name": "state_compact_reserved_bits",
         "frame_hex": _frame(_with_crc(HEADER.pack(1, 0x87, 1, 2) + bytes(reserved))),
         "reason": "payload"},
        {"name": "get_state_with_payload",
         "frame_hex": _frame(_with_crc(HEADER.pack(1, 0x09, 1, 2) + b"\x00")),
         "reason": "payload"},
        {"name": "counters_ext_short",
         "frame_hex": _frame(_with_crc(HEADER.pack(1, 0x88, 1, 2) + bytes(40))),
         "reason": "payload"},
        {"name": "unknown_type_0x89",
         "frame_hex": _frame(_with_crc(HEADER.pack(1, 0x89, 1, 2))), "reason": "type"},
    ]


def link_rates() -> list[dict[str, int]]:
    """Lines of every rate the firmware is built for (the AVR's real bit rates at 16 MHz
    with U2X: 57142, 117647, 1000000) and a few others."""
    rows = []
    for bps in (9600, 19200, 57142, 57600, 115200, 117647, 250000, 1_000_000, 2_000_000):
        for minor in (0, 1):
            for scan in (500, 1000):
                rows.append({"bits_per_s": bps, "minor": minor, "scan_max_hz": scan,
                             "max_rate_hz": link_max_rate_hz(bps, minor, scan)})
    return rows


def _frame(raw: bytes) -> str:
    return (cobs_encode(raw) + b"\x00").hex()


def _with_crc(body: bytes) -> bytes:
    return body + struct.pack("<I", crc32c(body))


def corrupt() -> list[dict[str, Any]]:
    good = encode(Arm(), 1, 2)
    body = HEADER.pack(FRAME_VERSION, int(MsgType.ARM), 1, 2)
    raw = _with_crc(body)
    flipped = bytearray(raw)
    flipped[3] ^= 0x10
    return [
        {"name": "bad_crc", "frame_hex": _frame(bytes(flipped)), "reason": "crc"},
        {"name": "crc_byte_flipped", "frame_hex": _frame(raw[:-1] + bytes([raw[-1] ^ 1])),
         "reason": "crc"},
        {"name": "truncated_cobs", "frame_hex": good[:-3].hex() + "00", "reason": "cobs"},
        {"name": "too_short", "frame_hex": _frame(raw[:8]), "reason": "cobs"},
        {"name": "cobs_code_past_end", "frame_hex": "0a01020300", "reason": "cobs"},
        {"name": "unknown_type", "frame_hex": _frame(_with_crc(HEADER.pack(1, 0x42, 1, 2))),
         "reason": "type"},
        {"name": "frame_version_2", "frame_hex": _frame(_with_crc(HEADER.pack(2, 0x03, 1, 2))),
         "reason": "version"},
        {"name": "arm_with_payload",
         "frame_hex": _frame(_with_crc(HEADER.pack(1, 0x03, 1, 2) + b"\x01")),
         "reason": "payload"},
        {"name": "cmd_short_payload",
         "frame_hex": _frame(_with_crc(HEADER.pack(1, 0x06, 1, 2) + bytes(23))),
         "reason": "payload"},
        {"name": "cmd_mode_3",
         "frame_hex": _frame(_with_crc(HEADER.pack(1, 0x06, 1, 2) + bytes(4) + b"\x03\0\0\0"
                                       + bytes(16))),
         "reason": "payload"},
        {"name": "cmd_duty_101",
         "frame_hex": _frame(_with_crc(HEADER.pack(1, 0x06, 1, 2) + bytes(8) + b"\x65"
                                       + bytes(15))),
         "reason": "payload"},
        {"name": "oversize", "frame_hex": _frame(_with_crc(HEADER.pack(1, 0x86, 1, 2)
                                                           + bytes(130))),
         "reason": "oversize"},
    ]


def cobs_cases() -> list[dict[str, str]]:
    cases = [("empty", b""), ("one_zero", b"\x00"), ("two_zeros", b"\x00\x00"),
             ("no_zero", b"\x11\x22\x33"), ("zero_inside", b"\x11\x00\x22"),
             ("trailing_zero", b"\x11\x22\x00"), ("run_253", bytes(range(1, 254))),
             ("run_254", bytes([7]) * 254), ("run_255", bytes([7]) * 255),
             ("run_254_then_zero", bytes([9]) * 254 + b"\x00\x01")]
    return [{"name": n, "raw_hex": r.hex(), "cobs_hex": cobs_encode(r).hex()} for n, r in cases]


def crc_cases() -> list[dict[str, Any]]:
    cases = [("check_123456789", b"123456789"), ("empty", b""), ("one_zero", b"\x00"),
             ("ff_32", b"\xff" * 32), ("ascending_64", bytes(range(64)))]
    return [{"name": n, "data_hex": d.hex(), "crc32c": crc32c(d)} for n, d in cases]


def _message_rows(vectors: list[tuple[str, Message, int, int]]) -> list[dict[str, Any]]:
    rows = []
    for name, msg, session, seq in vectors:
        frame = encode(msg, session, seq)
        rows.append({"name": name, "type": msg.TYPE.name, "session": session, "seq": seq,
                     "flat": flat(msg), "payload_hex": msg.pack().hex(),
                     "frame_hex": frame.hex()})
    return rows


def _schema(text: str, hash_: int) -> str:
    return json.dumps({"schema_text": text, "schema_hash": hash_}, indent=1) + "\n"


def files() -> dict[str, str]:
    """Every vector file's name and text."""
    def dump(rows: list[dict[str, Any]]) -> str:
        return "[\n" + ",\n".join(json.dumps(r, separators=(", ", ": ")) for r in rows) + "\n]\n"

    return {
        "messages.json": dump(_message_rows(messages())),
        "cobs.json": dump(cobs_cases()),
        "crc.json": dump(crc_cases()),
        "corrupt.json": dump(corrupt()),
        "schema.json": _schema(SCHEMA_TEXT_1_0, SCHEMA_HASH_1_0),
        "messages_1_1.json": dump(_message_rows(messages_1_1())),
        "corrupt_1_1.json": dump(corrupt_1_1()),
        "schema_1_1.json": _schema(SCHEMA_TEXT, SCHEMA_HASH),
        "link_rates.json": dump(link_rates()),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--force", action="store_true", help="overwrite the frozen vectors")
    ap.add_argument("--out", type=Path, default=HERE)
    args = ap.parse_args(argv)
    wrote = []
    for name, text in files().items():
        target = args.out / name
        if target.exists() and not args.force:
            continue
        target.write_text(text, encoding="utf-8")
        wrote.append(name)
    if not wrote:
        print(f"{args.out}: every vector file exists: the vectors are frozen "
              "(use --force for a protocol bump)", file=sys.stderr)
        return 1
    print(f"wrote {', '.join(wrote)} to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
