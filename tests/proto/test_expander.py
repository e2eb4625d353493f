"""StateExpander: compact samples back to full States, and never a State it cannot vouch for."""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st

from firmware_proto import SCHEMA_HASH, Frame, FrameDecoder, encode
from firmware_proto.expander import MAX_FRAME_GAP, StateExpander
from firmware_proto.fields import safe_valves
from firmware_proto.messages import (
    LOCKED,
    Ack,
    Caps,
    Cmd,
    Config,
    DeviceState,
    MsgType,
    State,
    StateCompact,
    StateFlags,
    Valve,
    ValveMode,
)

SESSION = 5
MIXED = tuple(Valve(ValveMode(i % 3), (i * 7) % 101) for i in range(16))
OTHER = tuple(Valve(ValveMode.EXTEND, 33) for _ in range(16))
CAPS = Caps(1, 1, 0, 2, 0, 1, 16, 16, 12, 10, 500, 128, SCHEMA_HASH, 1)


def state(seq: int, t_us: int, *, cmd_seq: int = 0, cmd_t_us: int = 0,
          applied: tuple[Valve, ...] = LOCKED,
          st_: DeviceState = DeviceState.CONFIGURED) -> State:
    return State(t_us, seq, tuple((seq + k) % 1024 for k in range(16)), seq % 4096, cmd_seq,
                 cmd_t_us, applied, st_, StateFlags.NONE)


class Device:
    """Frames as a 1.1 device numbers them (one header seq over every frame it sends)."""

    def __init__(self) -> None:
        self.seq = 0

    def frame(self, msg: object) -> Frame:
        f = Frame(SESSION, self.seq, msg)  # type: ignore[arg-type]
        self.seq = (self.seq + 1) & 0xFFFF
        return f


def opened() -> tuple[StateExpander, Device]:
    exp, dev = StateExpander(), Device()
    assert exp.expand([dev.frame(CAPS)])[0].msg == CAPS
    return exp, dev


def test_a_compact_stream_expands_to_exactly_the_states_it_stands_for() -> None:
    exp, dev = opened()
    exp.sent(Frame(SESSION, 40, Cmd(0, MIXED)))
    truth = [state(0, 10_000)]
    truth += [state(k, 10_000 + 5000 * k, cmd_seq=40, cmd_t_us=10_400 + 5000 * (k > 2),
                    applied=MIXED if k > 2 else LOCKED,
                    st_=DeviceState.ARMED) for k in range(1, 600)]
    got: list[State] = []
    for s in truth:
        wire: object = s if s.sample_seq % 256 == 0 else StateCompact.of(
            s, safe_outputs=s.applied is LOCKED)
        got += [f.msg for f in exp.expand([dev.frame(wire)])]  # type: ignore[misc]
    assert got == truth
    assert exp.counters.expanded == 600 - 3 and exp.counters.full == 3
    assert exp.counters.dropped == 0 and not exp.take_request()


@given(st.integers(0, 2**40), st.integers(0, 2**32 - 300), st.integers(1, 200),
       st.integers(1, 40))
def test_time_and_sample_seq_unwrap_across_their_wraps(
    t0: int, seq0: int, period_us: int, skip: int
) -> None:
    exp, dev = opened()
    exp.expand([dev.frame(state(seq0, t0))])
    for k in range(1, 280, skip):
        s = state(seq0 + k, t0 + k * period_us * 1000)
        if skip > 1:
            dev.seq = (dev.seq + skip - 1) & 0xFFFF  # the frames in between were lost
        out = exp.expand([dev.frame(StateCompact.of(s, safe_outputs=True))])
        if period_us * 1000 * skip >= 2**24:  # more than 16.7 s apart: cannot be unwrapped
            continue
        assert [f.msg for f in out] == [s]


def test_an_unknown_cmd_seq_is_dropped_counted_and_asks_for_a_full_state() -> None:
    exp, dev = opened()
    exp.expand([dev.frame(state(0, 1000))])
    s = state(1, 6000, cmd_seq=77, cmd_t_us=5500, applied=MIXED, st_=DeviceState.ARMED)
    assert exp.expand([dev.frame(StateCompact.of(s, safe_outputs=False))]) == []
    assert exp.counters.unknown_cmd == 1
    assert exp.take_request() and not exp.take_request()  # asked once
    exp.expand([dev.frame(s)])  # the full answer
    exp.sent(Frame(SESSION, 78, Cmd(0, MIXED)))
    s2 = state(2, 11000, cmd_seq=78, cmd_t_us=10_500, applied=MIXED, st_=DeviceState.ARMED)
    assert [f.msg for f in exp.expand([dev.frame(StateCompact.of(s2, False))])] == [s2]


def test_outputs_that_differ_from_the_cmd_the_host_sent_are_a_digest_mismatch() -> None:
    # a second writer in the same session used our seq 9 with other valves
    exp, dev = opened()
    exp.sent(Frame(SESSION, 9, Cmd(0, MIXED)))
    exp.expand([dev.frame(state(0, 1000))])
    s = state(1, 6000, cmd_seq=9, cmd_t_us=5900, applied=OTHER, st_=DeviceState.ARMED)
    assert exp.expand([dev.frame(StateCompact.of(s, safe_outputs=False))]) == []
    assert exp.counters.digest_mismatch == 1 and exp.counters.expanded == 0


def test_safe_outputs_follow_an_acknowledged_config_only() -> None:
    exp, dev = opened()
    extend_0 = tuple(ValveMode.EXTEND if i == 0 else ValveMode.LOCK for i in range(16))
    exp.sent(Frame(SESSION, 3, Config(safe_modes=extend_0)))
    exp.expand([dev.frame(state(0, 1000))])
    s = state(1, 6000, applied=safe_valves(extend_0))
    assert exp.expand([dev.frame(StateCompact.of(s, True))]) == []  # not acknowledged yet
    exp.expand([dev.frame(Ack(int(MsgType.CONFIG), 3, 0))])
    s = state(2, 11000, applied=safe_valves(extend_0))
    assert [f.msg for f in exp.expand([dev.frame(StateCompact.of(s, True))])] == [s]
    # a full STATE in CONFIGURED shows the safe outputs too, and is believed
    exp.expand([dev.frame(state(3, 16000))])
    s = state(4, 21000)
    assert [f.msg for f in exp.expand([dev.frame(StateCompact.of(s, True))])] == [s]


def test_without_a_full_state_or_across_a_long_gap_a_compact_state_is_unanchored() -> None:
    exp, dev = opened()
    assert exp.expand([dev.frame(StateCompact.of(state(1, 6000), True))]) == []
    exp.expand([dev.frame(state(2, 11000))])
    dev.seq += MAX_FRAME_GAP  # that many device frames lost
    assert exp.expand([dev.frame(StateCompact.of(state(3, 16000), True))]) == []
    assert exp.counters.unanchored == 2
    other = Frame(SESSION + 1, dev.seq, StateCompact.of(state(4, 21000), True))
    assert exp.expand([other]) == []  # another session's sample: not ours to vouch for
    assert (exp.counters.unanchored, exp.counters.foreign) == (2, 1)


def test_samples_before_the_hosts_caps_are_foreign_and_ask_for_nothing() -> None:
    exp, dev = StateExpander(), Device()
    # what an earlier host's session left in the port, before this host's CAPS
    assert exp.expand([dev.frame(StateCompact.of(state(7, 36000), True))]) == []
    assert (exp.counters.foreign, exp.counters.dropped) == (1, 0)
    assert not exp.take_request()
    exp.expand([dev.frame(CAPS)])
    leftover = Frame(SESSION + 3, 999, state(9, 41000))  # another session's full STATE
    assert [f.msg for f in exp.expand([leftover])] == [leftover.msg]  # passed on as it is
    assert exp.counters.full == 0
    exp.expand([dev.frame(state(0, 1000))])
    s = state(1, 6000)
    assert [f.msg for f in exp.expand([dev.frame(StateCompact.of(s, True))])] == [s]


def test_a_new_session_forgets_the_old_sessions_commands() -> None:
    exp, dev = opened()
    exp.sent(Frame(SESSION, 9, Cmd(0, MIXED)))
    exp.expand([dev.frame(CAPS), dev.frame(state(0, 1000))])
    s = state(1, 6000, cmd_seq=9, cmd_t_us=5900, applied=MIXED, st_=DeviceState.ARMED)
    assert exp.expand([dev.frame(StateCompact.of(s, False))]) == []
    assert exp.counters.unknown_cmd == 1


def test_recorded_raw_bytes_expand_offline_as_they_did_live() -> None:
    live, dev = opened()
    offline = StateExpander()
    rx = [encode(CAPS, SESSION, 0)]
    dev.seq = 1
    tx: list[bytes] = []
    truth: list[State] = []
    for k in range(40):
        cmd_seq = 100 + k
        s = state(k, 1000 + 5000 * k, cmd_seq=cmd_seq - 1 if k else 0,
                  cmd_t_us=(1000 + 5000 * k - 300) if k else 0,
                  applied=MIXED if k else LOCKED, st_=DeviceState.ARMED)
        truth.append(s)
        wire = s if k == 0 else StateCompact.of(s, safe_outputs=False)
        rx.append(encode(wire, SESSION, dev.seq))  # type: ignore[arg-type]
        dev.seq += 1
        tx.append(b"\x00" + encode(Cmd(k, MIXED), SESSION, cmd_seq))
    got: list[State] = []
    offline.feed_rx(rx[0])
    for r, t in zip(rx[1:], tx, strict=True):
        got += [f.msg for f in offline.feed_rx(r)]  # type: ignore[misc]
        offline.feed_tx(t)
    assert got == truth
    assert offline.counters.dropped == 0
    # the live path (frames, not bytes) gives the same
    decoded = [FrameDecoder().feed(r)[0] for r in rx[1:]]
    sent = [FrameDecoder().feed(t)[0] for t in tx]
    got_live: list[State] = []
    for f, c in zip(decoded, sent, strict=True):
        got_live += [g.msg for g in live.expand([f])]  # type: ignore[misc]
        live.sent(c)
    assert got_live == truth
