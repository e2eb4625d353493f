"""DeviceCore's rate limit: configurable (a pty or pipe has no baud rate: a 1 kHz host
benchmark runs the virtual device at 1000 Hz), or the link budget of a given baud rate."""

from __future__ import annotations

from itertools import pairwise

import pytest

from firmware_proto import SCHEMA_HASHES, FrameDecoder, encode
from firmware_proto.expander import StateExpander
from firmware_proto.linkrate import link_max_rate_hz
from firmware_proto.messages import (
    Ack,
    Caps,
    Config,
    Error,
    ErrorCode,
    Hello,
    Message,
    State,
)
from hil.device_core import MAX_RATE_HZ, DeviceCore
from hil.plant import HeldPlant

SESSION = 4


class Host:
    def __init__(self, core: DeviceCore) -> None:
        self.core, self.dec, self.exp, self.seq = core, FrameDecoder(), StateExpander(), 0

    def send(self, msg: Message, now: int) -> list[Message]:
        data = encode(msg, SESSION, self.seq)
        self.seq += 1
        return [f.msg for f in self.exp.expand(self.dec.feed(self.core.feed(data, now)))]

    def poll(self, now: int) -> list[Message]:
        return [f.msg for f in self.exp.expand(self.dec.feed(self.core.poll(now)))]


def opened(core: DeviceCore, minor: int) -> tuple[Host, Caps]:
    host = Host(core)
    caps = host.send(Hello(1, minor, SESSION, SCHEMA_HASHES[minor]), 0)[0]
    assert isinstance(caps, Caps)
    return host, caps


@pytest.mark.parametrize("minor", [0, 1])
def test_configured_for_1000_hz_the_virtual_device_streams_1000_samples_a_second(
    minor: int
) -> None:
    host, caps = opened(DeviceCore(HeldPlant(), max_rate_hz=1000), minor)
    assert caps.max_rate_hz == 1000
    refused = host.send(Config(rate_hz=1001), 10)
    assert isinstance(refused[0], Error) and refused[0].code == ErrorCode.BAD_CONFIG
    assert "rate_hz 1001 outside 1..1000" in refused[0].text
    assert isinstance(host.send(Config(rate_hz=1000), 20)[0], Ack)
    states = [m for t in range(100, 1_000_100, 100) for m in host.poll(t)
              if isinstance(m, State)]
    # (the sample the HELLO scheduled at the default rate comes first, at 5 ms)
    assert len(states) == 996
    assert [s.sample_seq for s in states] == list(range(len(states)))
    assert {b.t_us - a.t_us for a, b in pairwise(states)} == {1000}
    assert host.exp.counters.dropped == 0
    assert (host.exp.counters.expanded > 900) == (minor == 1)


def test_by_default_it_allows_what_the_firmware_does() -> None:
    _, caps = opened(DeviceCore(HeldPlant()), 1)
    assert caps.max_rate_hz == MAX_RATE_HZ == 500


@pytest.mark.parametrize("baud", [57600, 115200, 1_000_000])
@pytest.mark.parametrize("minor", [0, 1])
def test_given_a_baud_rate_it_reports_and_enforces_that_links_budget(baud: int,
                                                                     minor: int) -> None:
    host, caps = opened(DeviceCore(HeldPlant(), baud=baud), minor)
    limit = link_max_rate_hz(baud, minor, MAX_RATE_HZ)
    assert caps.max_rate_hz == limit
    assert isinstance(host.send(Config(rate_hz=limit + 1), 10)[0], Error)
    assert isinstance(host.send(Config(rate_hz=limit), 20)[0], Ack)
