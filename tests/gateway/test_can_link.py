"""The CAN mapping: chunking and padding, URLs, and a session over a virtual CAN FD bus."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from firmware_proto import FrameDecoder, encode
from firmware_proto.messages import Cmd, State
from gateway.can_link import FD_LENGTHS, chunk_stream, parse_can_url
from gateway.client import DeviceClient
from gateway.exceptions import LinkError
from gateway.link import SerialLink
from hil.plant import HeldPlant
from hil.virtual_device import VirtualDevice


@given(st.binary(max_size=400), st.booleans())
def test_chunks_are_legal_can_payloads_that_rebuild_the_stream(data: bytes, fd: bool) -> None:
    chunks = chunk_stream(data, fd)
    assert all(len(c) in (FD_LENGTHS if fd else (8,)) for c in chunks)
    joined = b"".join(chunks)
    assert joined[: len(data)] == data and set(joined[len(data) :]) <= {0}


@given(st.lists(st.integers(0, 2**32 - 1), min_size=1, max_size=5), st.booleans())
def test_zero_padding_never_disturbs_the_frames(answers: list[int], fd: bool) -> None:
    stream = b"".join(encode(Cmd(a), 1, i) for i, a in enumerate(answers))
    frames = FrameDecoder().feed(b"".join(chunk_stream(stream, fd)))
    assert [f.msg.answers for f in frames] == answers  # type: ignore[union-attr]


def test_a_can_url_names_interface_channel_and_node() -> None:
    spec = parse_can_url("can://socketcan/can0?node=5&fd=0&bitrate=500000")
    assert (spec.interface, spec.channel, spec.node, spec.fd, spec.bitrate) == (
        "socketcan", "can0", 5, False, 500000)


@pytest.mark.parametrize("url, why", [("can:///x", "not a CAN URL"),
                                      ("can://virtual/x?nod=1", "unknown option"),
                                      ("can://virtual/x?node=300", "node must be"),
                                      ("can://socketcan", "names no bus"),
                                      ("can://socketcan/?node=1", "names no bus"),
                                      ("can://virtual/x?node=1&node=2", "more than once")])
def test_a_bad_can_url_is_refused_clearly(url: str, why: str) -> None:
    with pytest.raises(LinkError, match=why):
        parse_can_url(url)


def test_a_session_runs_over_a_virtual_can_fd_bus() -> None:
    url = "can://virtual/fourphase-can-test?node=3"
    device = VirtualDevice(HeldPlant())
    device.serve_can(url)
    try:
        with SerialLink.open(url) as link:
            caps = DeviceClient(link).hello(2)
            assert caps.n_valves == 16
            frame, _ = link.wait_for(lambda f: isinstance(f.msg, State), 1.0)
            assert frame is not None
    finally:
        device.close()


def test_another_node_on_the_same_bus_hears_nothing() -> None:
    device = VirtualDevice(HeldPlant())
    device.serve_can("can://virtual/fourphase-can-nodes?node=1")
    try:
        with SerialLink.open("can://virtual/fourphase-can-nodes?node=2") as link:
            link.send(Cmd(0))  # any frame, to the wrong node
            assert link.receive(0.2) == []
    finally:
        device.close()
