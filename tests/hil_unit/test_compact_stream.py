"""Protocol 1.1's compact stream carries exactly what 1.0's full stream does.

Two virtual devices get the same host behaviour at the same device times, one in a 1.0
session (every sample a full STATE) and one in a 1.1 session (STATE_COMPACT, with a full
STATE now and then).  Expanded by the host's :class:`~firmware_proto.expander.StateExpander`,
the 1.1 stream must give the very States of the 1.0 stream; with device frames lost on the
way it may drop samples (counted), but never give a State that differs from the truth.
"""

from __future__ import annotations

from hypothesis import settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, initialize, invariant, rule

from firmware_proto import SCHEMA_HASHES, Frame, FrameDecoder, encode
from firmware_proto.expander import StateExpander
from firmware_proto.messages import (
    Arm,
    Cmd,
    Config,
    Disarm,
    Estop,
    GetState,
    Hello,
    Message,
    Ping,
    State,
    StateCompact,
    Valve,
    ValveMode,
)
from hil.device_core import DeviceCore
from hil.plant import HeldPlant

valves = st.tuples(*[st.builds(Valve, st.sampled_from(list(ValveMode)),
                               st.integers(0, 100))] * 16)
safe_modes = st.tuples(*[st.sampled_from(list(ValveMode))] * 16)


class Twins(RuleBasedStateMachine):
    @initialize(adc=st.tuples(*[st.integers(0, 1023)] * 16), di=st.integers(0, 4095))
    def boot(self, adc: tuple[int, ...], di: int) -> None:
        self.plants = (HeldPlant(), HeldPlant())
        for p in self.plants:
            p.set_inputs(adc=adc, di=di)
        self.cores = tuple(DeviceCore(p) for p in self.plants)
        self.decoders = (FrameDecoder(), FrameDecoder())
        self.expander = StateExpander()
        self.epoch = 0  # +1 per HELLO: sample_seq restarts
        self.truth: dict[tuple[int, int], State] = {}  # (epoch, sample_seq) -> State
        self.got: list[tuple[int, State]] = []
        self.compact = 0
        self.now = 0
        self.seq = 0
        self.session = 0
        self.lose = 0  # device frames of the 1.1 twin to lose on their way to the host
        self.lost_any = False

    def _deliver(self, twin: int, data: bytes) -> None:
        frames = self.decoders[twin].feed(data)
        if twin == 0:
            for f in frames:
                if isinstance(f.msg, State):
                    self.truth[self.epoch, f.msg.sample_seq] = f.msg
            return
        kept = []
        for f in frames:
            if self.lose:
                self.lose -= 1
                self.lost_any = True
                continue
            self.compact += isinstance(f.msg, StateCompact)
            kept.append(f)
        self.got += [(self.epoch, f.msg) for f in self.expander.expand(kept)
                     if isinstance(f.msg, State)]

    def _send(self, msg0: Message, msg1: Message | None = None) -> None:
        for twin, msg in enumerate((msg0, msg1 or msg0)):
            if twin == 1:
                self.expander.sent(Frame(self.session, self.seq, msg))
            self._deliver(twin, self.cores[twin].feed(
                b"\x00" + encode(msg, self.session, self.seq), self.now))
        self.seq = (self.seq + 1) & 0xFFFF

    @rule(session=st.integers(1, 9))
    def hello(self, session: int) -> None:
        self.session = session
        self.epoch += 1
        self._send(Hello(1, 0, session, SCHEMA_HASHES[0]), Hello(1, 1, session, SCHEMA_HASHES[1]))

    @rule(rate=st.sampled_from([10, 100, 200, 500]), modes=safe_modes)
    def config(self, rate: int, modes: tuple[ValveMode, ...]) -> None:
        self._send(Config(rate_hz=rate, t1_stale_ms=40, t2_watchdog_ms=200, safe_modes=modes))

    @rule()
    def arm(self) -> None:
        self._send(Arm())

    @rule()
    def disarm(self) -> None:
        self._send(Disarm())

    @rule()
    def estop(self) -> None:
        self._send(Estop())

    @rule(v=valves)
    def cmd(self, v: tuple[Valve, ...]) -> None:
        self._send(Cmd(0, v))

    @rule()
    def get_state(self) -> None:
        self._send(Ping(self.now), GetState())  # the 1.0 twin gets a frame it knows

    @rule(dt=st.integers(0, 400_000))
    def time_passes(self, dt: int) -> None:
        self.now += dt
        for twin in (0, 1):
            self._deliver(twin, self.cores[twin].poll(self.now))

    @rule(n=st.integers(1, 3))
    def lose_frames(self, n: int) -> None:
        self.lose += n

    @invariant()
    def every_expanded_state_is_the_full_one(self) -> None:
        for epoch, s in self.got:
            assert s == self.truth.get((epoch, s.sample_seq)), f"sample {s.sample_seq} differs"
        if not self.lost_any:
            assert self.expander.counters.dropped == 0
            assert len(self.got) == len(self.truth)

    def teardown(self) -> None:
        if self.got and not self.lost_any:
            assert self.expander.counters.expanded + self.expander.counters.full == len(
                self.got)


TestTwins = Twins.TestCase
TestTwins.settings = settings(max_examples=120, stateful_step_count=30, deadline=None)


def test_a_compact_stream_at_200_hz_is_mostly_compact_and_loses_nothing() -> None:
    plants = (HeldPlant(), HeldPlant())
    cores = [DeviceCore(p) for p in plants]
    dec, exp = [FrameDecoder(), FrameDecoder()], StateExpander()
    truth: list[State] = []
    got: list[State] = []
    kinds: list[str] = []
    seq = 0
    for minor, core in enumerate(cores):
        caps = dec[minor].feed(core.feed(encode(Hello(1, minor, 3, SCHEMA_HASHES[minor]), 3,
                                                seq), 0))
        assert caps[0].msg.proto_minor == minor  # type: ignore[union-attr]
        exp.expand(caps if minor else [])
    for t in range(0, 3_001_000, 1000):
        for minor, core in enumerate(cores):
            for f in dec[minor].feed(core.poll(t)):
                if minor == 0 and isinstance(f.msg, State):
                    truth.append(f.msg)
                if minor == 1:
                    kinds.append(type(f.msg).__name__)
                    got += [g.msg for g in exp.expand([f]) if isinstance(g.msg, State)]
    assert got == truth and len(truth) == 600
    assert kinds.count("StateCompact") == 600 - 3  # samples 0, 256, 512 are full
