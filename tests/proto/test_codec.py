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
    FrameDecoder,
    FrameError,
    PayloadError,
    crc32c,
    decode_frame,
    encode,
)
from firmware_proto.cobs import cobs_decode, cobs_encode
from firmware_proto.crc import crc32c_bytewise
from firmware_proto.messages import (
    MESSAGE_TYPES,
    SCHEMA_TEXT,
    Ack,
    Arm,
    Caps,
    Cmd,
    Config,
    Counters,
    DeviceState,
    Disarm,
    Error,
    Estop,
    GetCounters,
    Hello,
    Message,
    MsgType,
    Ping,
    Pong,
    State,
    StateFlags,
    Valve,
    ValveMode,
)
from firmware_proto.vectors.generate import flat

VECTORS = Path(fp.__file__).parent / "vectors"


def _load(name: str) -> list[dict[str, object]]:
    return json.loads((VECTORS / name).read_text())  # type: ignore[no-any-return]


# ---------------------------------------------------------------- golden vectors
@pytest.mark.parametrize("vector", _load("messages.json"), ids=lambda v: str(v["name"]))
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


@pytest.mark.parametrize("vector", _load("corrupt.json"), ids=lambda v: str(v["name"]))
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


def test_the_schema_hash_is_frozen_with_the_vectors() -> None:
    schema = json.loads((VECTORS / "schema.json").read_text())
    assert schema["schema_text"] == SCHEMA_TEXT
    assert schema["schema_hash"] == SCHEMA_HASH == crc32c(SCHEMA_TEXT.encode())


def test_the_vector_generator_refuses_to_overwrite_frozen_vectors(capsys: object) -> None:
    from firmware_proto.vectors.generate import main

    assert main([]) == 1


def test_a_fresh_generation_reproduces_the_frozen_vectors(tmp_path: Path) -> None:
    from firmware_proto.vectors.generate import main

    assert main(["--out", str(tmp_path)]) == 0
    for name in ("messages.json", "cobs.json", "crc.json", "corrupt.json", "schema.json"):
        assert (tmp_path / name).read_text() == (VECTORS / name).read_text(), name


# ---------------------------------------------------------------- strategies
u8, u16, u32, u64 = (st.integers(0, 2**n - 1) for n in (8, 16, 32, 64))
modes = st.sampled_from(list(ValveMode))
valves = st.tuples(*[st.builds(Valve, modes, st.integers(0, 100))] * 16)
safe_modes = st.tuples(*[modes] * 16)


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
