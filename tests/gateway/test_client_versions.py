"""The host side of version checks: a CAPS from another major or schema is refused clearly.

The far end here is a hand-driven pty that answers HELLO with a chosen CAPS, standing in
for an old or a newer firmware.
"""

from __future__ import annotations

import os
import select
import threading
import tty
from collections.abc import Iterator

import pytest
import serial

from firmware_proto import SCHEMA_HASH, FrameDecoder, encode
from firmware_proto.messages import Caps, Hello
from gateway.client import DeviceClient
from gateway.exceptions import DeviceResetError, HandshakeError, VersionMismatchError
from gateway.link import SerialLink


def _caps(major: int = 1, schema: int = SCHEMA_HASH, boots: int = 1) -> Caps:
    return Caps(major, 0, 0, 1, 0, 1, 16, 16, 12, 10, 500, 128, schema, boots)


class FakeFirmware:
    """Answers every HELLO on a pty with the next CAPS of ``answers`` (or nothing)."""

    def __init__(self, answers: list[Caps | None]) -> None:
        self.master, slave = os.openpty()
        tty.setraw(self.master)
        self.path = os.ttyname(slave)
        self._slave = slave
        self.answers = answers
        self._stop = False
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        dec = FrameDecoder()
        while not self._stop:
            ready, _, _ = select.select([self.master], [], [], 0.05)
            if not ready:
                continue
            for frame in dec.feed(os.read(self.master, 512)):
                if isinstance(frame.msg, Hello) and self.answers:
                    caps = self.answers.pop(0)
                    if caps is not None:
                        os.write(self.master, encode(caps, frame.session, 0))

    def close(self) -> None:
        self._stop = True
        self._thread.join(1)
        os.close(self.master)
        os.close(self._slave)


@pytest.fixture
def fake() -> Iterator[FakeFirmware]:
    f = FakeFirmware([])
    yield f
    f.close()


def _client(fake: FakeFirmware) -> DeviceClient:
    return DeviceClient(SerialLink(serial.Serial(fake.path, timeout=0.05), fake.path),
                        timeout=0.5)


def test_a_caps_of_another_major_is_refused_naming_both_versions(fake: FakeFirmware) -> None:
    fake.answers.append(_caps(major=2))
    with pytest.raises(VersionMismatchError,
                       match=r"device speaks protocol 2\.0, host speaks 1\.0"):
        _client(fake).hello(1)


def test_a_caps_of_another_schema_is_refused_naming_both_hashes(fake: FakeFirmware) -> None:
    fake.answers.append(_caps(schema=0x12345678))
    with pytest.raises(VersionMismatchError, match="0x12345678 differs from host schema"):
        _client(fake).hello(1)


def test_silence_after_hello_is_a_handshake_error_that_says_what_to_check(
    fake: FakeFirmware,
) -> None:
    fake.answers.append(None)
    with pytest.raises(HandshakeError, match="no CAPS within"):
        _client(fake).hello(1)


def test_a_changed_boot_count_on_rehello_is_reported_as_a_reset(fake: FakeFirmware) -> None:
    fake.answers.extend([_caps(boots=7), _caps(boots=8)])
    client = _client(fake)
    assert client.hello(1).boot_count == 7
    with pytest.raises(DeviceResetError, match="boot count now 8"):
        client.hello(2)
