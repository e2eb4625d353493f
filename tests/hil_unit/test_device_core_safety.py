"""The virtual device's safety logic as a state machine, driven by random host behaviour.

Hypothesis plays a host that sends any message in any order (also corrupt frames,
old sessions, stale sequence numbers) and lets arbitrary time pass; the invariants are
the spec's safety rules, checked after every step.
"""

from __future__ import annotations

from hypothesis import settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, initialize, invariant, rule

from firmware_proto import SCHEMA_HASH, FrameDecoder, encode
from firmware_proto.messages import (
    Arm,
    Cmd,
    Config,
    DeviceState,
    Disarm,
    Estop,
    Hello,
    Ping,
    State,
    StateFlags,
    Valve,
    ValveMode,
)
from hil.device_core import DeviceCore
from hil.plant import HeldPlant

ACTIVE = tuple(Valve(ValveMode.EXTEND, 60) for _ in range(16))
valves = st.tuples(*[st.builds(Valve, st.sampled_from(list(ValveMode)),
                               st.integers(0, 100))] * 16)


class HostAgainstDevice(RuleBasedStateMachine):
    @initialize()
    def boot(self) -> None:
        self.plant = HeldPlant()
        self.core = DeviceCore(self.plant)
        self.now = 0
        self.session = 0
        self.seq = 0
        self.decoder = FrameDecoder()
        self.states: list[State] = []
        self.last_valid_cmd_us: int | None = None
        self.latched_by_us = False

    def _send(self, msg: object, session: int | None = None, seq: int | None = None) -> None:
        s = self.session if session is None else session
        q = self.seq if seq is None else seq
        self.seq = (self.seq + 1) & 0xFFFF
        # like the gateway's link, lead with a delimiter so earlier noise cannot swallow the frame
        self._receive(self.core.feed(b"\x00" + encode(msg, s, q), self.now))  # type: ignore[arg-type]

    def _receive(self, data: bytes) -> None:
        for frame in self.decoder.feed(data):
            if isinstance(frame.msg, State):
                self.states.append(frame.msg)

    @rule(session=st.integers(1, 5))
    def hello(self, session: int) -> None:
        self.session = session
        self._send(Hello(session=session, schema_hash=SCHEMA_HASH), session=session)
        assert self.core.state == DeviceState.CONFIGURED
        assert all(v.mode == ValveMode.LOCK for v in self.core.outputs)

    @rule()
    def arm(self) -> None:
        before = self.core.state
        self._send(Arm())
        if self.core.session and self.session == self.core.session and before in (
                DeviceState.SAFE, DeviceState.CONFIGURED):
            assert self.core.state == DeviceState.ARMED

    @rule()
    def disarm(self) -> None:
        c = self.core
        before = (c.state, c.latched, c.flag_estop, c.flag_wdt, c.session)
        self._send(Disarm())
        if c.session and self.session == c.session:
            if before[0] == DeviceState.SAFE:  # latched SAFE: DISARM changes nothing
                assert (c.state, c.latched, c.flag_estop, c.flag_wdt, c.session) == before
                assert c.latched
            else:
                assert c.state == DeviceState.CONFIGURED and not c.latched

    @rule()
    def estop(self) -> None:
        self._send(Estop())
        assert self.core.state == DeviceState.SAFE and self.core.latched

    @rule(v=valves, reuse_seq=st.booleans(), wrong_session=st.booleans())
    def cmd(self, v: tuple[Valve, ...], reuse_seq: bool, wrong_session: bool) -> None:
        before_state = self.core.state
        before_out = self.core.outputs
        seq = (self.seq - 2) & 0xFFFF if reuse_seq else None
        self._send(Cmd(0, v), session=self.session + 100 if wrong_session else None, seq=seq)
        if before_state not in (DeviceState.ARMED, DeviceState.STALE) or wrong_session:
            assert self.core.outputs == before_out, "a CMD actuated outside ARMED/STALE"
            assert self.core.state == before_state

    @rule(v=valves, flip=st.integers(0, 200))
    def corrupt_cmd(self, v: tuple[Valve, ...], flip: int) -> None:
        wire = bytearray(encode(Cmd(0, v), self.session, self.seq))
        i = flip % (len(wire) - 1)
        wire[i] ^= 0x24
        before = self.core.outputs
        self._receive(self.core.feed(bytes(wire), self.now))
        if self.core.outputs != before:
            # a flip that keeps the frame valid is impossible with CRC-32C for one byte
            raise AssertionError("a corrupt CMD actuated")

    @rule(garbage=st.binary(max_size=64))
    def garbage(self, garbage: bytes) -> None:
        self._receive(self.core.feed(garbage, self.now))

    @rule()
    def ping(self) -> None:
        self._send(Ping(self.now))

    @rule(cfg=st.builds(Config, st.integers(0, 600), st.integers(0, 200), st.integers(0, 400),
                        st.integers(0, 50), st.integers(0, 60)))
    def config(self, cfg: Config) -> None:
        self._send(cfg)

    @rule(dt=st.integers(0, 300_000))
    def time_passes(self, dt: int) -> None:
        self.now += dt
        self._receive(self.core.poll(self.now))

    @rule()
    def reset(self) -> None:
        self.core.reset(self.now)
        self.session = 0
        assert self.core.state == DeviceState.SAFE

    @invariant()
    def outputs_are_safe_unless_armed(self) -> None:
        if self.core.state in (DeviceState.SAFE, DeviceState.CONFIGURED):
            assert all(v.mode == ValveMode.LOCK for v in self.core.outputs)
            assert self.plant.drive == (0.0,) * 16, "the plant is still driven"

    @invariant()
    def the_watchdog_is_never_overdue(self) -> None:
        c = self.core
        if c.state in (DeviceState.ARMED, DeviceState.STALE):
            assert self.now - c.last_valid_us < c.config.t2_watchdog_ms * 1000
        if c.state == DeviceState.ARMED:
            assert self.now - c.last_valid_us < c.config.t1_stale_ms * 1000

    @invariant()
    def every_state_frame_is_consistent(self) -> None:
        for s in self.states:
            if s.state == DeviceState.SAFE and StateFlags.LATCHED in s.flags:
                assert all(v.mode == ValveMode.LOCK for v in s.applied)
            if StateFlags.STALE in s.flags:
                assert s.state == DeviceState.STALE
        self.states.clear()

    @invariant()
    def the_stream_is_never_corrupt(self) -> None:
        assert self.decoder.counters.dropped == 0


TestHostAgainstDevice = HostAgainstDevice.TestCase
TestHostAgainstDevice.settings = settings(max_examples=150, stateful_step_count=40,
                                          deadline=None)


def test_a_starved_virtual_device_pauses_its_clock_instead_of_tripping_its_watchdog() -> None:
    import sys
    import threading
    import time as _time

    from gateway.controller import Controller
    from gateway.link import SerialLink
    from gateway.robot import load_robot
    from gateway.runner import GatewayRunner, RunnerConfig
    from hil.plant import HeldPlant
    from hil.virtual_device import VirtualDevice

    dev = VirtualDevice(HeldPlant())
    path = dev.serve_pty()
    try:
        with SerialLink.open(path) as link:

            def starve() -> None:  # hold the interpreter lock from this thread for 0.3 s
                _time.sleep(0.8)
                end = _time.perf_counter() + 0.3
                sys.setswitchinterval(1.0)
                while _time.perf_counter() < end:
                    pass
                sys.setswitchinterval(0.005)

            threading.Thread(target=starve, daemon=True).start()
            summary = GatewayRunner(link, Controller(load_robot()), None,
                                    RunnerConfig(duration_s=2.0, link_loss_s=1.0)).run()
        assert summary.outcome == "completed", summary.stop_reason
        assert dev.core.counters.wdt_trips == 0
        assert dev.stalls >= 1 and dev.stalled_us >= 100_000
    finally:
        dev.close()
