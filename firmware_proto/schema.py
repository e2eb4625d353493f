"""The schema texts and hashes of every protocol version (spec.md sections 3 and 7).

Each version ``1.minor`` has one canonical text describing every payload layout; its
CRC-32C is that version's schema hash.  HELLO names the version the host wants (its
``proto_minor`` and that version's hash); CAPS answers with the version of the session.
The 1.0 text is frozen with the golden vectors; 1.1 is 1.0 plus three messages.

Stdlib only.
"""

from __future__ import annotations

from firmware_proto.crc import crc32c

SCHEMA_TEXT_1_0 = ";".join(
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

SCHEMA_TEXT_1_1 = ";".join(
    [
        SCHEMA_TEXT_1_0,
        "GET_STATE=09:",
        "STATE_COMPACT=87:u24 t_us,u8 sample_seq,u10[16] adc,"
        "u24 di:12|state:2|flags:6|safe_out:1|0:3,u16 cmd_seq,u16 cmd_age_us,u16 digest",
        "COUNTERS_EXT=88:u32[11] rx,tx,crc,framing,gaps,late,wdt,overflow,rejected,"
        "worst_loop_us,tx_dropped",
    ]
)

#: Schema text of every minor version of protocol major 1, by minor.
SCHEMA_TEXTS: dict[int, str] = {0: SCHEMA_TEXT_1_0, 1: SCHEMA_TEXT_1_1}
#: Schema hash of every minor version, by minor (1.0: 0xC8B52970).
SCHEMA_HASHES: dict[int, int] = {m: crc32c(t.encode("ascii")) for m, t in SCHEMA_TEXTS.items()}

SCHEMA_TEXT = SCHEMA_TEXT_1_1  #: the newest version's text
SCHEMA_HASH = SCHEMA_HASHES[1]  #: the newest version's hash
SCHEMA_HASH_1_0 = SCHEMA_HASHES[0]


def minor_of_hash(schema_hash: int) -> int | None:
    """The minor version whose schema hash this is, or None if it is none we know."""
    for minor, h in SCHEMA_HASHES.items():
        if h == schema_hash:
            return minor
    return None
