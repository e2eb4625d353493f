"""The Python codec: golden vectors, round trips, garbage, resynchronisation."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import firmware_proto as fp
from firmware_proto import (
    SCHEMA_HASH,
    SCHEMA_HASH_1_0,
    SCHEMA_HASHES,
    FrameDecoder,
    FrameError,
    PayloadError,
    crc32c,
    decode_frame,
    encode,
)
from firmware_proto.cobs import cobs_decode, cobs_encode
from firmware_proto.crc import crc32c_bytewise
from firmware_proto.linkrate import link_max_rate_hz
from firmware_proto.messages import (
    MESSAGE_TYPES,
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
    pack_adc10,
    unpack_adc10,
    valve_digest,
)
from firmware_proto.vectors.generate import flat

VECTORS = Path(fp.__file__).parent / "vectors"


def _load(name: str) -> list[dict[str, object]]:
    return json.loads((VECTORS / name).read_text())  # type: ignore[no-any-return]


# ---------------------------------------------------------------- golden vectors
MESSAGE_VECTORS = _load("messages.json") + _load("messages_1_1.json")
CORRUPT_VECTORS = _load("corrupt.json") + _load("corrupt_1_1.json")


@pytest.mark.parametrize("vector", MESSAGE_VECTORS, ids=lambda v: str(v["name"]))
def test_every_golden_frame_decodes_to_its_fields_and_encodes_back(vector: dict) -> None:
    raw = bytes.fromhex(vector["frame_hex"])
    frames = FrameDecoder().feed(raw)
    assert len(frames) == 1
    frame = frames[0]
    assert frame.msg.TYPE.name == vector["type"]
    assert (frame.session, frame.seq) == (vector["session"], vector["seq"])
    assert flat(frame.msg) == vector["flat"]
    assert frame.msg.pack().hex() == vector["payload_hex"]
    assert encode(frame.msg, frame.session, frame.seq) == raw


@pytest.mark.parametrize("vector", CORRUPT_VECTORS, ids=lambda v: str(v["name"]))
def test_every_corrupt_golden_frame_is_dropped_and_counted_where_the_vector_says(
    vector: dict,
) -> None:
    counter = {"crc": "crc_errors", "cobs": "cobs_errors", "type": "unknown_types",
               "version": "bad_versions", "payload": "bad_payloads",
               "oversize": "oversize"}[vector["reason"]]
    dec = FrameDecoder()
    assert dec.feed(bytes.fromhex(vector["frame_hex"])) == []
    assert getattr(dec.counters, counter) == 1
    assert dec.counters.dropped == 1
    assert dec.feed(encode(Arm(), 1, 3))[0].msg == Arm()


@pytest.mark.parametrize("vector", _load("cobs.json"), ids=lambda v: str(v["name"]))
def test_cobs_matches_the_golden_vectors(vector: dict) -> None:
    raw, enc = bytes.fromhex(vector["raw_hex"]), bytes.fromhex(vector["cobs_hex"])
    assert cobs_encode(raw) == enc
    assert cobs_decode(enc) == raw


@pytest.mark.parametrize("vector", _load("crc.json"), ids=lambda v: str(v["name"]))
def test_crc32c_matches_the_golden_vectors(vector: dict) -> None:
    data = bytes.fromhex(vector["data_hex"])
    assert crc32c(data) == vector["crc32c"] == crc32c_bytewise(data)


def test_the_crc_check_value_is_the_standard_one() -> None:
    assert crc32c(b"123456789") == 0xE3069283


def test_the_schema_hashes_are_frozen_with_the_vectors() -> None:
    schema = json.loads((VECTORS / "schema.json").read_text())
    assert schema["schema_text"] == SCHEMA_TEXT_1_0
    assert schema["schema_hash"] == SCHEMA_HASH_1_0 == 0xC8B52970 == SCHEMA_HASHES[0]
    schema = json.loads((VECTORS / "schema_1_1.json").read_text())
    assert schema["schema_text"] == SCHEMA_TEXT
    assert schema["schema_hash"] == SCHEMA_HASH == crc32c(SCHEMA_TEXT.encode()) == SCHEMA_HASHES[1]


def test_protocol_1_1_keeps_every_layout_of_1_0() -> None:
    assert SCHEMA_TEXT.startswith(SCHEMA_TEXT_1_0 + ";")


@pytest.mark.parametrize("row", _load("link_rates.json"),
                         ids=lambda r: f"{r['bits_per_s']}-1.{r['minor']}-{r['scan_max_hz']}")
def test_the_link_rate_formula_matches_the_golden_rows(row: dict) -> None:
    assert link_max_rate_hz(row["bits_per_s"], row["minor"], row["scan_max_hz"]) == (
        row["max_rate_hz"])


def test_compact_state_beats_firmatas_scans_at_every_baud_the_issue_names() -> None:
    # StandardFirmata 2.5.9 in simavr (issue 16): 111, 222, 390 fresh 16-channel scans/s
    for bps, firmata in ((57142, 111), (117647, 222), (1_000_000, 390)):
        assert link_max_rate_hz(bps, 1, 500) > firmata


def test_the_vector_generator_refuses_to_overwrite_frozen_vectors(capsys: object) -> None:
    from firmware_proto.vectors.generate import main

    assert main([]) == 1


def test_a_fresh_generation_reproduces_the_frozen_vectors(tmp_path: Path) -> None:
    from firmware_proto.vectors.generate import files, main

    assert main(["--out", str(tmp_path)]) == 0
    assert len(files()) == 9
    for name in files():
        assert (tmp_path / name).read_text() == (VECTORS / name).read_text(), name


# ---------------------------------------------------------------- strategies
u8, u16, u32, u64 = (st.integers(0, 2**n - 1) for n in (8, 16, 32, 64))
modes = st.sampled_from(list(ValveMode))
valves = st.tuples(*[st.builds(Valve, modes, st.integers(0, 100))] * 16)
safe_modes = st.tuples(*[modes] * 16)
adc10 = st.tuples(*[st.integers(0, 1023)] * 16)


def messages() -> st.SearchStrategy[Message]:
    return st.one_of(
        st.builds(Hello, u8, u8, u16, u32),
        st.builds(Caps, u8, u8, u8, u8, u8, u8, u8, u8, u8, u8, u16, u16, u32, u32),
        st.builds(Config, u16, u16, u16, u16, u8, safe_modes),
        st.just(Arm()), st.just(Disarm()), st.just(Estop()), st.just(GetCounters()),
        st.builds(Cmd, u32, valves),
        st.builds(Ping, u64),
        st.builds(Ack, u8, u16, u8),
        st.builds(State, u64, u32, st.tuples(*[u16] * 16), u16, u16, u64, valves,
                  st.sampled_from(list(DeviceState)),
                  st.integers(0, 255).map(StateFlags)),
        st.builds(Counters, *[u32] * 10),
        st.builds(Pong, u64, u64, u64),
        st.builds(Error, u8, u8, st.text(max_size=16)),
        st.just(GetState()),
        st.builds(CountersExt, *[u32] * 11),
        st.builds(StateCompact, st.integers(0, 2**24 - 1), u8, adc10, st.integers(0, 4095),
                  st.sampled_from(list(DeviceState)), st.integers(0, 63).map(StateFlags),
                  st.booleans(), u16, u16, u16),
    )


def test_the_strategies_cover_every_message_type() -> None:
    assert set(MESSAGE_TYPES) == set(MsgType)


@given(messages(), u16, u16)
def test_every_message_survives_a_round_trip(msg: Message, session: int, seq: int) -> None:
    frame = decode_frame(encode(msg, session, seq)[:-1])
    assert (frame.session, frame.seq) == (session, seq)
    assert frame.msg == msg


@given(st.lists(messages(), min_size=1, max_size=8), st.integers(1, 40))
def test_a_stream_decodes_the_same_however_it_is_chunked(msgs: list[Message], chunk: int) -> None:
    stream = b"".join(encode(m, 1, i) for i, m in enumerate(msgs))
    dec = FrameDecoder()
    out = []
    for i in range(0, len(stream), chunk):
        out += dec.feed(stream[i : i + chunk])
    assert [f.msg for f in out] == msgs
    assert dec.counters.frames == len(msgs) and dec.counters.seq_gaps == 0


@settings(max_examples=10_000, deadline=None)
@given(st.binary(max_size=300))
def test_random_bytes_never_raise_out_of_feed(data: bytes) -> None:
    dec = FrameDecoder()
    dec.feed(data)
    assert dec.counters.bytes_in == len(data)


@given(st.binary(max_size=200), messages())
def test_the_decoder_resynchronises_on_the_frame_after_garbage(
    garbage: bytes, msg: Message
) -> None:
    dec = FrameDecoder()
    frames = dec.feed(garbage + b"\x00" + encode(msg, 2, 9))
    assert frames and frames[-1].msg == msg


@given(messages(), st.data())
def test_a_single_bit_flip_is_never_accepted_as_a_different_message(
    msg: Message, data: st.DataObject
) -> None:
    wire = bytearray(encode(msg, 1, 1))
    i = data.draw(st.integers(0, len(wire) - 2))
    wire[i] ^= 1 << data.draw(st.integers(0, 7))
    frames = FrameDecoder().feed(bytes(wire))
    assert all(f.msg == msg and f.seq == 1 and f.session == 1 for f in frames)


@given(messages())
def test_every_truncation_of_a_frame_is_dropped(msg: Message) -> None:
    wire = encode(msg, 1, 1)
    for n in range(1, len(wire) - 1):
        dec = FrameDecoder()
        assert dec.feed(wire[:n] + b"\x00") == []
        assert dec.counters.dropped == 1


def test_an_endless_frame_is_cut_at_the_mtu_and_counted_once() -> None:
    dec = FrameDecoder()
    assert dec.feed(b"\x01" * 5000) == []
    assert dec.feed(b"\x00" + encode(Arm(), 1, 1))[0].msg == Arm()
    assert dec.counters.oversize == 1


def test_sequence_gaps_are_counted_per_session() -> None:
    dec = FrameDecoder()
    dec.feed(encode(Arm(), 1, 10) + encode(Arm(), 1, 11) + encode(Arm(), 1, 15))
    assert dec.counters.seq_gaps == 3
    dec.feed(encode(Arm(), 2, 0))  # a new session starts its own count
    assert dec.counters.seq_gaps == 3


@pytest.mark.parametrize(
    "bad",
    [Cmd(0, tuple(Valve(ValveMode.EXTEND, 101) for _ in range(16))),
     Cmd(0, tuple(Valve() for _ in range(15))),
     Hello(256, 0, 1, 0),
     State(0, 0, (0,) * 15, 0, 0, 0, fp.LOCKED, DeviceState.SAFE, StateFlags.NONE)],
)
def test_encoding_a_field_that_does_not_fit_raises_a_payload_error(bad: Message) -> None:
    with pytest.raises(PayloadError):
        encode(bad)


def test_decode_frame_names_what_is_wrong() -> None:
    with pytest.raises(FrameError, match="CRC"):
        decode_frame(bytes.fromhex(_load("corrupt.json")[0]["frame_hex"])[:-1])  # type: ignore[arg-type]
    with pytest.raises(FrameError, match="shorter"):
        decode_frame(cobs_encode(b"\x01\x02"))


@given(adc10)
def test_ten_bit_adc_packing_round_trips_in_twenty_bytes(adc: tuple[int, ...]) -> None:
    packed = pack_adc10(adc)
    assert len(packed) == 20 and unpack_adc10(packed) == adc


def test_ten_bit_adc_packing_puts_channel_k_at_bit_10k() -> None:
    assert pack_adc10((1,) + (0,) * 15)[0] == 1
    assert pack_adc10((0, 1) + (0,) * 14)[1] == 0b100
    assert pack_adc10((0,) * 15 + (1023,))[-2:] == b"\xc0\xff"
    with pytest.raises(PayloadError):
        pack_adc10((1024,) + (0,) * 15)


@given(u64, u32, adc10, st.integers(0, 4095), u16, u64, valves,
       st.sampled_from(list(DeviceState)), st.integers(0, 63).map(StateFlags), st.booleans())
def test_a_compact_state_keeps_the_low_bits_the_age_and_the_digest(
    t_us: int, seq: int, adc: tuple[int, ...], di: int, cmd_seq: int, cmd_t: int,
    applied: tuple[Valve, ...], state: DeviceState, flags: StateFlags, safe: bool,
) -> None:
    cmd_t = min(cmd_t, t_us)
    full = State(t_us, seq, adc, di, cmd_seq, cmd_t, applied, state, flags)
    c = StateCompact.unpack(StateCompact.of(full, safe).pack())
    assert (c.t_us24, c.seq8) == (t_us & 0xFFFFFF, seq & 0xFF)
    assert (c.adc, c.di, c.state, c.flags, c.safe_outputs, c.cmd_seq) == (
        adc, di, state, flags, safe, cmd_seq)
    assert c.cmd_age_us == min(t_us - cmd_t, 0xFFFF)
    assert c.digest == valve_digest(applied) == crc32c(fp.pack_valves(applied)) & 0xFFFF


def test_a_compact_state_frame_is_half_a_full_one_on_the_wire() -> None:
    full = State(1, 2, (1023,) * 16, 0xFFF, 3, 0, fp.LOCKED, DeviceState.ARMED,
                 StateFlags.NONE)
    assert len(encode(full, 1, 1)) == 90
    assert len(encode(StateCompact.of(full, False), 1, 1)) == 45
