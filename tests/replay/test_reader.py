"""The session reader gives exactly what the official MCAP reader gives."""

from __future__ import annotations

from pathlib import Path

import pytest
from mcap.reader import make_reader

from replay.reader import load_session

from .sessions import CORPUS, REGRESSIONS


@pytest.mark.parametrize("path", CORPUS + REGRESSIONS[:2], ids=lambda p: p.name)
def test_every_message_is_the_official_readers_in_the_same_order(path: Path) -> None:
    session = load_session(path)
    official: dict[str, list[tuple[int, bytes]]] = {}
    with open(path, "rb") as f:
        for _, channel, m in make_reader(f).iter_messages(log_time_order=False):
            official.setdefault(channel.topic, []).append((m.log_time, bytes(m.data)))
    assert {t: [(a, bytes(b)) for a, b in v] for t, v in session.raw.items()} == official
    assert not session.truncated and not session.damaged
