"""Read a fourphase MCAP session back with the official ``mcap`` reader.

A complete file is read through its index (``mcap.reader.make_reader``).  A file whose
end is missing (the recorder died) is read front to back with
``mcap.stream_reader.StreamReader`` up to the damage: everything flushed before it is
recovered and :attr:`Session.truncated` says so.

Messages are kept as the bytes that were recorded (``Session.raw``); JSON topics are
decoded on first use (:meth:`Session.topic`), and a message that is not valid JSON raises
:class:`~replay.exceptions.SessionContentError` naming the topic, the message and how
many before it were usable.  Every way a file can be unusable gives a
:class:`~replay.exceptions.SessionFileError` whose text says what is wrong.
"""

from __future__ import annotations

import io
import json
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Chunk, Header, Message, Metadata
from mcap.stream_reader import StreamReader, get_chunk_data_stream
from zstandard import ZstdError

from replay.exceptions import SessionContentError, SessionFileError

__all__ = ["MCAP_MAGIC", "RAW_TOPICS", "Session", "load_session"]

MCAP_MAGIC = b"\x89MCAP0\r\n"
RAW_TOPICS = ("/link/rx", "/link/tx")
_READ_ERRORS = (McapError, ValueError, EOFError, struct.error, KeyError, IndexError,
                AssertionError, TypeError, ZstdError)  # (a damaged chunk fails to decompress)


@dataclass
class Session:
    """One recorded session.

    ``raw`` maps each topic to its ``(log_ns, bytes)`` in recording order; ``metadata``
    each metadata record's name to its values (JSON values decoded); ``attachments`` each
    attachment's name to its bytes.
    """

    path: Path
    metadata: dict[str, dict[str, Any]] = field(default_factory=dict)
    raw: dict[str, list[tuple[int, bytes]]] = field(default_factory=dict)
    attachments: dict[str, bytes] = field(default_factory=dict)
    truncated: bool = False
    problem: str = ""
    size: int = 0  #: bytes in the file
    _decoded: dict[str, list[tuple[int, Any]]] = field(default_factory=dict, repr=False)

    # ------------------------------------------------------------------ topics
    @property
    def topics(self) -> list[str]:
        return sorted(self.raw)

    def count(self, name: str) -> int:
        return len(self.raw.get(name, ()))

    def topic(self, name: str) -> list[tuple[int, Any]]:
        """``(log_ns, message)`` of one topic: JSON decoded, raw topics as bytes."""
        hit = self._decoded.get(name)
        if hit is not None:
            return hit
        raw = self.raw.get(name, [])
        if name in RAW_TOPICS:
            out: list[tuple[int, Any]] = list(raw)
        else:
            out = []
            loads = json.loads
            for i, (t, data) in enumerate(raw):
                try:
                    out.append((t, loads(data)))
                except (ValueError, UnicodeDecodeError) as exc:
                    raise SessionContentError(
                        f"{self.path}: {name} message {i} (log time {t / 1e9:.3f} s) is not "
                        f"valid JSON ({exc}); the {i} {name} messages before it are usable",
                        name, i, i) from None
        self._decoded[name] = out
        return out

    @property
    def messages(self) -> dict[str, list[tuple[int, Any]]]:
        """Every topic decoded (see :meth:`topic`)."""
        return {name: self.topic(name) for name in self.raw}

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

    def events(self) -> list[tuple[int, dict[str, Any]]]:
        """``/events`` records that are objects (anything else is skipped)."""
        return [(t, e) for t, e in self.topic("/events") if isinstance(e, dict)]

    def describe(self) -> str:
        """What the file holds, in one line (for messages about it)."""
        parts = [f"{self.count(t)} {t}" for t in self.topics]
        return ", ".join(parts) if parts else "no messages"


def _read_messages(reader: Any, raw: dict[str, list[tuple[int, bytes]]]) -> None:
    """Every message through the official reader's ``iter_messages`` (file order)."""
    for _, channel, message in reader.iter_messages(log_time_order=False):
        lst = raw.get(channel.topic)
        if lst is None:
            lst = raw[channel.topic] = []
        lst.append((message.log_time, message.data))


_RECORD = struct.Struct("<BQ")
_MESSAGE = struct.Struct("<HIQQ")
_OP_CHANNEL, _OP_MESSAGE = 0x04, 0x05


def _read_chunks(f: Any, summary: Any, raw: dict[str, list[tuple[int, bytes]]]) -> None:
    """The same messages as :func:`_read_messages`, faster.

    The official reader finds the chunks (the summary's chunk index), reads each Chunk
    record and decompresses it (``Chunk.read``, ``get_chunk_data_stream``); only the
    message records inside a decompressed chunk are split here, by their fixed layout
    (opcode u8, length u64, channel u16, sequence u32, log time u64, publish time u64,
    data) — the official ``breakup_chunk`` does the same one field at a time.
    ``tests/replay/test_reader.py`` checks both give the same messages on every file of
    the corpus.
    """
    lists: dict[int, list[tuple[int, bytes]]] = {}
    for cid, ch in summary.channels.items():
        lists[cid] = raw.setdefault(ch.topic, [])
    head, msg = _RECORD.unpack_from, _MESSAGE.unpack_from
    for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
        f.seek(ci.chunk_start_offset + 1 + 8)
        chunk = Chunk.read(ReadDataStream(f))
        stream, n = get_chunk_data_stream(chunk)
        data = stream.read(n)
        pos = 0
        while pos < n:
            op, length = head(data, pos)
            pos += 9
            if op == _OP_MESSAGE:
                cid, _, log_time, _ = msg(data, pos)
                lists[cid].append((log_time, data[pos + 22:pos + length]))
            elif op == _OP_CHANNEL:
                ch = Channel.read(ReadDataStream(io.BytesIO(data[pos:pos + length])))
                if ch.id not in lists:
                    lists[ch.id] = raw.setdefault(ch.topic, [])
            pos += length
        if pos != n:
            raise McapError(f"chunk at {ci.chunk_start_offset}: records overrun its data")


def _meta(record: Metadata) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in record.metadata.items():
        try:
            out[k] = json.loads(v)
        except (ValueError, TypeError):
            out[k] = v
    return out


def load_session(path: str | Path) -> Session:
    """Read ``path``; raises :class:`SessionFileError` with the reason if it cannot."""
    p = Path(path)
    try:
        size = p.stat().st_size
        if p.is_dir():
            raise SessionFileError(f"{p} is a directory, not a session file")
        with open(p, "rb") as f:
            head = f.read(len(MCAP_MAGIC))
    except OSError as exc:
        raise SessionFileError(f"cannot read session {p}: {exc.strerror or exc}") from exc
    if size == 0:
        raise SessionFileError(f"{p} is empty (0 bytes): nothing was recorded")
    if head != MCAP_MAGIC:
        raise SessionFileError(f"{p} is not an MCAP file (bad magic {head[:8]!r}; "
                               f"{size} bytes)")
    if size == len(MCAP_MAGIC):
        raise SessionFileError(f"{p} holds only the MCAP magic ({size} bytes): no header, "
                               "no messages; nothing was recorded")
    session = Session(p, size=size)
    profile: str | None = None
    try:
        with open(p, "rb") as f:
            reader = make_reader(f)
            profile = reader.get_header().profile
            if reader.get_summary() is None:
                raise McapError("no summary section")
            summary = reader.get_summary()
            assert summary is not None
            if summary.chunk_indexes:
                _read_chunks(f, summary, session.raw)
                for topic in [t for t, v in session.raw.items() if not v]:
                    del session.raw[topic]
            else:
                _read_messages(reader, session.raw)
            for record in reader.iter_metadata():
                session.metadata[record.name] = _meta(record)
            for att in reader.iter_attachments():
                session.attachments[att.name] = bytes(att.data)
    except OSError as exc:
        raise SessionFileError(f"cannot read session {p}: {exc}") from exc
    except _READ_ERRORS as exc:
        session, profile = _read_stream(p, size, exc)
    if profile is not None and profile != "fourphase":
        raise SessionFileError(f"{p} is an MCAP file but not a fourphase session "
                               f"(profile {profile!r})")
    if "/state" not in session.raw:
        found = f"it holds {session.describe()}" if session.raw else "it holds no messages"
        why = f" ({session.problem})" if session.truncated else ""
        raise SessionFileError(f"{p} holds no /state channel, so nothing can be replayed: "
                               f"{found}{why}")
    return session


def _read_stream(p: Path, size: int, cause: Exception) -> tuple[Session, str | None]:
    session = Session(p, truncated=True, size=size,
                      problem=f"index unreadable ({type(cause).__name__}: {cause!s:.80}); "
                              "read front to back")
    channels: dict[int, Channel] = {}
    profile: str | None = None
    offset = 0
    try:
        with open(p, "rb") as f:
            for record in StreamReader(f, skip_magic=False).records:
                offset = f.tell()
                if isinstance(record, Header):
                    profile = record.profile
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message) and record.channel_id in channels:
                    ch = channels[record.channel_id]
                    session.raw.setdefault(ch.topic, []).append((record.log_time, record.data))
                elif isinstance(record, Metadata):
                    session.metadata[record.name] = _meta(record)
                elif isinstance(record, Attachment):
                    session.attachments[record.name] = bytes(record.data)
    except _READ_ERRORS as exc:
        session.problem += (f"; stopped at damage near byte {offset} of {size} "
                            f"({type(exc).__name__})")
    except OSError as exc:
        raise SessionFileError(f"cannot read session {p}: {exc}") from exc
    n = sum(len(v) for v in session.raw.values())
    last = max((v[-1][0] for v in session.raw.values() if v), default=0)
    session.problem += f"; recovered {n} messages (up to log time {last / 1e9:.2f} s)"
    return session, profile
