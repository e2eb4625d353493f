"""Read a fourphase MCAP session back with the official ``mcap`` reader.

A complete file is read through its index (``mcap.reader.make_reader``).  A file whose
end is missing (the recorder died) is read front to back with
``mcap.stream_reader.StreamReader`` up to the damage: everything flushed before it is
recovered and :attr:`Session.truncated` says so.
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Message, Metadata
from mcap.stream_reader import StreamReader

from replay.exceptions import SessionFileError

MCAP_MAGIC = b"\x89MCAP0\r\n"


@dataclass
class Session:
    """One recorded session.  Lists hold ``(log_ns, payload)`` in recording order."""

    path: Path
    metadata: dict[str, dict[str, Any]] = field(default_factory=dict)
    messages: dict[str, list[tuple[int, Any]]] = field(default_factory=dict)
    truncated: bool = False
    problem: str = ""

    def topic(self, name: str) -> list[tuple[int, Any]]:
        return self.messages.get(name, [])

    @property
    def states(self) -> list[dict[str, Any]]:
        return [m for _, m in self.topic("/state")]

    @property
    def answered_states(self) -> list[dict[str, Any]]:
        return [m for m in self.states if m.get("answered", True)]

    @property
    def cmds(self) -> list[dict[str, Any]]:
        return [m for _, m in self.topic("/cmd")]

    @property
    def observations(self) -> list[dict[str, Any]]:
        return [m for _, m in self.topic("/observation")]


def _decode(channel: Channel, message: Message) -> Any:
    if channel.message_encoding == "json":
        return json.loads(message.data)
    return bytes(message.data)


def _meta(record: Metadata) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in record.metadata.items():
        try:
            out[k] = json.loads(v)
        except json.JSONDecodeError:
            out[k] = v
    return out


def load_session(path: str | Path) -> Session:
    """Read ``path``; raises :class:`SessionFileError` with the reason if it cannot."""
    p = Path(path)
    try:
        with open(p, "rb") as f:
            head = f.read(len(MCAP_MAGIC))
    except OSError as exc:
        raise SessionFileError(f"cannot read session {p}: {exc}") from exc
    if head != MCAP_MAGIC:
        raise SessionFileError(f"{p} is not an MCAP file (bad magic {head!r})")
    session = Session(p)
    try:
        with open(p, "rb") as f:
            reader = make_reader(f)
            header = reader.get_header()
            summary = reader.get_summary()
            if summary is None:
                raise McapError("no summary section")
            for schema_channel_message in reader.iter_messages(log_time_order=False):
                _, channel, message = schema_channel_message
                session.messages.setdefault(channel.topic, []).append(
                    (message.log_time, _decode(channel, message)))
            for record in reader.iter_metadata():
                session.metadata[record.name] = _meta(record)
    except (McapError, ValueError, EOFError, OSError, struct.error) as exc:
        session = _read_stream(p, exc)
        header = None
    if header is not None and header.profile != "fourphase":
        raise SessionFileError(f"{p} is an MCAP file but not a fourphase session "
                               f"(profile {header.profile!r})")
    if "/state" not in session.messages and not session.truncated:
        raise SessionFileError(f"{p} holds no /state channel: not a fourphase session")
    return session


def _read_stream(p: Path, cause: Exception) -> Session:
    session = Session(p, truncated=True, problem=f"index unreadable ({cause!s:.80}); "
                                                    "read front to back")
    channels: dict[int, Channel] = {}
    try:
        with open(p, "rb") as f:
            for record in StreamReader(f, skip_magic=False).records:
                if isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message) and record.channel_id in channels:
                    ch = channels[record.channel_id]
                    session.messages.setdefault(ch.topic, []).append(
                        (record.log_time, _decode(ch, record)))
                elif isinstance(record, Metadata):
                    session.metadata[record.name] = _meta(record)
    except (McapError, ValueError, EOFError, struct.error) as exc:
        session.problem += f"; stopped at damage: {type(exc).__name__}"
    except OSError as exc:
        raise SessionFileError(f"cannot read session {p}: {exc}") from exc
    n = sum(len(v) for v in session.messages.values())
    session.problem += f"; recovered {n} messages"
    return session
