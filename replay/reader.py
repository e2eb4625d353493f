"""Read a fourphase MCAP session back with the official ``mcap`` reader.

A complete file is read through its index (``mcap.reader.make_reader``), chunk by chunk;
a chunk that does not decompress or fails its CRC is skipped and the rest is read: each
skipped chunk is a :class:`Gap` in :attr:`Session.gaps` (its bytes, its log times, the
messages it held).  A file whose end or index is missing (the recorder died) is read front
to back with ``mcap.stream_reader.StreamReader`` up to the damage: everything before it is
recovered, and :attr:`Session.truncated` says the end is missing, or a :class:`Gap` that
the damage is inside the file (a whole record that cannot be read, with bytes after it).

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
from mcap.records import (
    Attachment,
    Channel,
    Chunk,
    ChunkIndex,
    Header,
    Message,
    MessageIndex,
    Metadata,
)
from mcap.stream_reader import StreamReader, get_chunk_data_stream
from zstandard import ZstdError

from replay.exceptions import SessionContentError, SessionFileError

__all__ = ["MCAP_MAGIC", "RAW_TOPICS", "Gap", "Session", "load_session"]

MCAP_MAGIC = b"\x89MCAP0\r\n"
RAW_TOPICS = ("/link/rx", "/link/tx")
_READ_ERRORS = (McapError, ValueError, EOFError, struct.error, KeyError, IndexError,
                AssertionError, TypeError, ZstdError)  # (a damaged chunk fails to decompress)


@dataclass(frozen=True)
class Gap:
    """Bytes of a session file that could not be read, inside the file."""

    byte_start: int
    byte_end: int  #: (exclusive)
    log_start_ns: int | None = None  #: the log times of its messages, when the index says
    log_end_ns: int | None = None
    lost: int | None = None  #: messages in it, when its message indexes say
    #: messages of each topic read before it (the intact part that precedes it)
    before: dict[str, int] = field(default_factory=dict)
    why: str = ""

    def describe(self) -> str:
        """``bytes 52242-68615 (log time 0.615-1.000 s, 499 messages; ZstdError)``."""
        parts = []
        if self.log_start_ns is not None and self.log_end_ns is not None:
            parts.append(f"log time {self.log_start_ns / 1e9:.3f}-{self.log_end_ns / 1e9:.3f} s")
        if self.lost is not None:
            parts.append(f"{self.lost} messages")
        if self.why:
            parts.append(self.why)
        return f"bytes {self.byte_start}-{self.byte_end}" + (f" ({'; '.join(parts)})"
                                                             if parts else "")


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
    truncated: bool = False  #: the file's end is missing (read front to back up to it)
    gaps: list[Gap] = field(default_factory=list)  #: damage inside the file, in file order
    problem: str = ""  #: what is wrong with a truncated or damaged file, and what was read
    size: int = 0  #: bytes in the file
    cut_by: str = "the truncation"  #: what cut a :attr:`truncated` session's end (for notes)
    _decoded: dict[str, list[tuple[int, Any]]] = field(default_factory=dict, repr=False)

    @property
    def damaged(self) -> bool:
        """Bytes inside the file could not be read (see :attr:`gaps`)."""
        return bool(self.gaps)

    def before_gap(self) -> Session:
        """The part of a damaged session before its first gap, as a truncated session
        (what can be re-run and checked in one piece); ``self`` when it has no gap."""
        if not self.gaps:
            return self
        gap = self.gaps[0]
        raw = {t: v[:gap.before.get(t, 0)] for t, v in self.raw.items()}
        return Session(self.path, self.metadata, {t: v for t, v in raw.items() if v},
                       self.attachments, truncated=True, problem=self.problem,
                       size=self.size, cut_by="the gap")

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


def _read_chunks(f: Any, summary: Any, raw: dict[str, list[tuple[int, bytes]]]
                 ) -> list[Gap]:
    """The same messages as :func:`_read_messages`, faster, skipping damaged chunks.

    The official reader finds the chunks (the summary's chunk index), reads each Chunk
    record and decompresses it, checking its CRC (``Chunk.read``,
    ``get_chunk_data_stream``); only the message records inside a decompressed chunk are
    split here, by their fixed layout (opcode u8, length u64, channel u16, sequence u32,
    log time u64, publish time u64, data) — the official ``breakup_chunk`` does the same
    one field at a time.  ``tests/replay/test_reader.py`` checks both give the same
    messages on every file of the corpus.  A chunk that cannot be read adds nothing and
    is returned as a :class:`Gap`.
    """
    lists: dict[int, list[tuple[int, bytes]]] = {}
    for cid, ch in summary.channels.items():
        lists[cid] = raw.setdefault(ch.topic, [])
    gaps: list[Gap] = []
    for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
        had = {id(v): len(v) for v in lists.values()}
        try:
            _read_chunk(f, ci, lists, raw)
        except _READ_ERRORS as exc:
            for v in lists.values():
                del v[had.get(id(v), 0):]
            gaps.append(Gap(ci.chunk_start_offset, ci.chunk_start_offset + ci.chunk_length,
                            ci.message_start_time, ci.message_end_time, _count(f, ci),
                            {t: len(v) for t, v in raw.items()}, type(exc).__name__))
    return gaps


def _read_chunk(f: Any, ci: ChunkIndex, lists: dict[int, list[tuple[int, bytes]]],
                raw: dict[str, list[tuple[int, bytes]]]) -> None:
    head, msg = _RECORD.unpack_from, _MESSAGE.unpack_from
    f.seek(ci.chunk_start_offset + 1 + 8)
    chunk = Chunk.read(ReadDataStream(f))
    stream, n = get_chunk_data_stream(chunk, validate_crc=True)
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


def _count(f: Any, ci: ChunkIndex) -> int | None:
    """Messages in a chunk, from its message indexes (``None`` if they are unreadable)."""
    try:
        n = 0
        for offset in ci.message_index_offsets.values():
            f.seek(offset + 1 + 8)
            n += len(MessageIndex.read(ReadDataStream(f)).records)
        return n
    except _READ_ERRORS:
        return None


def _damage_text(gaps: list[Gap], recovered: int, total: int | None) -> str:
    lost = "; ".join(g.describe() for g in gaps)
    of = f" of {total}" if total is not None else ""
    return (f"{len(gaps)} damaged chunk{'s' if len(gaps) > 1 else ''} skipped: {lost}; "
            f"the rest read through the index, {recovered}{of} messages recovered")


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
                session.gaps = _read_chunks(f, summary, session.raw)
                for topic in [t for t, v in session.raw.items() if not v]:
                    del session.raw[topic]
                if session.gaps:
                    stats = summary.statistics
                    session.problem = _damage_text(
                        session.gaps, sum(len(v) for v in session.raw.values()),
                        stats.message_count if stats is not None else None)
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
        why = f" ({session.problem})" if session.problem else ""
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
        end = _whole_record_end(p, offset, size)
        if end is not None:  # a whole record that cannot be read, with bytes after it
            session.truncated = False
            session.gaps = [Gap(offset, end, before={t: len(v) for t, v in session.raw.items()},
                                why=type(exc).__name__)]
            session.problem += (f"; damaged at bytes {offset}-{end} of {size} "
                                f"({type(exc).__name__}), not at the end: read up to the "
                                "damage, the rest cannot be found without the index")
        else:
            session.problem += (f"; stopped at damage near byte {offset} of {size} "
                                f"({type(exc).__name__})")
    except OSError as exc:
        raise SessionFileError(f"cannot read session {p}: {exc}") from exc
    n = sum(len(v) for v in session.raw.values())
    last = max((v[-1][0] for v in session.raw.values() if v), default=0)
    session.problem += f"; recovered {n} messages (up to log time {last / 1e9:.2f} s)"
    return session, profile


def _whole_record_end(p: Path, offset: int, size: int) -> int | None:
    """The end of the record at ``offset`` if it is wholly in the file with bytes after it
    (damage inside the file, not a missing end), else ``None``."""
    with open(p, "rb") as f:
        f.seek(offset)
        head = f.read(_RECORD.size)
    if len(head) < _RECORD.size:
        return None
    end = offset + _RECORD.size + _RECORD.unpack(head)[1]
    return end if end < size else None
