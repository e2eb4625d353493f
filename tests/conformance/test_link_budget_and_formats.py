"""Issue 16 against every target: the rate the link carries (CAPS, CONFIG), protocol 1.1's
compact STATE as the host expands it, GET_STATE, COUNTERS_EXT, and a 1.0 host's full STATE."""

from __future__ import annotations

import pytest

from firmware_proto import SCHEMA_HASHES
from firmware_proto.linkrate import link_max_rate_hz
from firmware_proto.messages import (
    Config,
    Counters,
    CountersExt,
    DeviceState,
    ErrorCode,
    GetState,
    State,
)
from gateway.client import DeviceClient
from gateway.exceptions import DeviceRefusedError
from gateway.link import SerialLink
from hil.conformance import Dut

from ..realtime import realtime
from .helpers import EXTEND_HALF, answer_with, collect_states


@pytest.mark.parametrize("minor", [0, 1])
def test_caps_reports_the_rate_the_link_carries_and_config_above_it_is_refused(
    client: DeviceClient, dut: Dut, minor: int
) -> None:
    caps = client.hello(20 + minor, minor=minor)
    assert (caps.proto_minor, caps.schema_hash) == (minor, SCHEMA_HASHES[minor])
    assert 1 <= caps.max_rate_hz <= link_max_rate_hz(dut.baudrate, minor, 0xFFFF)
    limit = caps.max_rate_hz
    with pytest.raises(DeviceRefusedError, match=rf"rate_hz {limit + 1} outside 1\.\.{limit}\b"
                       ) as info:
        client.configure(Config(rate_hz=limit + 1))
    assert info.value.code == ErrorCode.BAD_CONFIG
    client.configure(Config(rate_hz=limit))


@realtime
@pytest.mark.parametrize("minor", [0, 1])
def test_at_the_caps_rate_every_sample_arrives_and_none_is_dropped(
    client: DeviceClient, link: SerialLink, minor: int
) -> None:
    caps = client.hello(22 + minor, minor=minor)
    client.configure(Config(rate_hz=caps.max_rate_hz))
    states = collect_states(link, 0.4)
    seqs = [s.sample_seq for s in states if s.sample_seq > 0]  # after the CONFIG's restart
    assert len(seqs) >= 0.25 * caps.max_rate_hz, f"{len(seqs)} samples in 0.4 s"
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), "a sample is missing"
    assert link.states.counters.dropped == 0
    counters = client.counters()
    assert isinstance(counters, CountersExt) == (minor == 1)
    if isinstance(counters, CountersExt):
        assert counters.tx_dropped == 0


def test_a_1_1_session_streams_compact_states_the_host_expands_and_verifies(
    client: DeviceClient, link: SerialLink
) -> None:
    client.hello(24)
    client.arm()
    states = collect_states(link, 0.3, answer_with(EXTEND_HALF))
    assert states[-1].state == DeviceState.ARMED and states[-1].applied == EXTEND_HALF
    c = link.states.counters
    assert c.expanded >= 0.8 * len(states), c  # compact: all but the full ones
    assert 1 <= c.full <= 3, c  # the sample after CONFIG/ARM's restart, maybe one at seq 256
    assert c.dropped == 0, c
    before = c.full
    link.send(GetState())
    more = collect_states(link, 0.1, answer_with(EXTEND_HALF))
    assert link.states.counters.full == before + 1, "GET_STATE: the next sample in full"
    assert all(s.applied == EXTEND_HALF for s in more)


def test_a_1_0_host_gets_full_states_and_1_0_counters(
    client: DeviceClient, link: SerialLink
) -> None:
    link.proto_minor = 0
    caps = client.hello(25)
    assert (caps.proto_minor, caps.schema_hash) == (0, SCHEMA_HASHES[0])
    client.arm()
    states = collect_states(link, 0.3, answer_with(EXTEND_HALF))
    assert states and states[-1].applied == EXTEND_HALF
    c = link.states.counters
    assert (c.full, c.expanded, c.dropped) == (len(states), 0, 0)
    counters = client.counters()
    assert type(counters) is Counters
    assert all(isinstance(s, State) for s in states)
