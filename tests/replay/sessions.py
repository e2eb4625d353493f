"""Helpers of the replay tests: the corpus, and rewriting a real session file with a change."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from mcap.reader import make_reader
from mcap.records import ChunkIndex
from mcap.writer import CompressionType, Writer

DATA = Path(__file__).resolve().parents[1] / "data"
RUN = DATA / "run-hilsim.mcap"  #: fourphase run, the simulated robot over hilsim://
SIMAVR = DATA / "run-simavr.mcap"  #: fourphase run, the firmware in simavr
SIMS = sorted(DATA.glob("sim-*.mcap"))  #: fourphase sim, each terrain and learning
CORPUS = [RUN, SIMAVR, *SIMS]
REGRESSIONS = sorted((DATA / "regressions").glob("*.mcap"))

Transform = Callable[[str, int, bytes], bytes | None]


def rewrite(src: Path, dst: Path, transform: Transform | None = None,
            metadata: Callable[[str, dict[str, str]], dict[str, str] | None] | None = None
            ) -> Path:
    """Copy ``src`` to ``dst`` through the official reader and writer, changing messages.

    ``transform(topic, index, data)`` returns the new bytes (None drops the message);
    ``metadata(name, record)`` the new record (None drops it).
    """
    seen: dict[str, int] = {}
    with open(src, "rb") as f, open(dst, "wb") as g:
        reader = make_reader(f)
        w = Writer(g, compression=CompressionType.ZSTD)
        w.start(profile=reader.get_header().profile, library="fourphase tests")
        summary = reader.get_summary()
        assert summary is not None
        schema_ids = {sid: w.register_schema(s.name, s.encoding, s.data)
                      for sid, s in summary.schemas.items()}
        chan_ids = {cid: w.register_channel(c.topic, c.message_encoding,
                                            schema_ids.get(c.schema_id, 0), c.metadata)
                    for cid, c in summary.channels.items()}
        for _, channel, m in reader.iter_messages(log_time_order=False):
            i = seen.get(channel.topic, 0)
            seen[channel.topic] = i + 1
            data = bytes(m.data) if transform is None else transform(channel.topic, i,
                                                                      bytes(m.data))
            if data is not None:
                w.add_message(chan_ids[channel.id], m.log_time, data, m.publish_time,
                              m.sequence)
        for rec in reader.iter_metadata():
            md = dict(rec.metadata) if metadata is None else metadata(rec.name,
                                                                      dict(rec.metadata))
            if md is not None:
                w.add_metadata(rec.name, md)
        for att in reader.iter_attachments():
            w.add_attachment(att.create_time, att.log_time, att.name, att.media_type, att.data)
        w.finish()
    return dst


def chunks(path: Path) -> list[ChunkIndex]:
    """The file's chunk indexes, in file order."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    return sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)


def damage(src: Path, dst: Path, which: list[int], summary: bool = False) -> list[ChunkIndex]:
    """Copy ``src`` to ``dst`` with 16 bytes flipped inside the compressed data of the chunks
    ``which`` (indexes in file order) and, with ``summary``, inside the summary section."""
    data = bytearray(src.read_bytes())
    hit = [chunks(src)[i] for i in which]
    spots = [c.chunk_start_offset + c.chunk_length // 2 for c in hit]
    if summary:  # the footer's summary_start: 8 bytes magic, 4 crc, 8 + 8 offsets before
        spots.append(int.from_bytes(data[-28:-20], "little") + 5)
    for at in spots:
        data[at:at + 16] = bytes(b ^ 0xA5 for b in data[at:at + 16])
    dst.write_bytes(bytes(data))
    return hit


def edit_json(topic: str, index: int, change: Callable[[dict[str, Any]], None]) -> Transform:
    """A transform that changes message ``index`` of ``topic`` (as JSON, re-encoded compactly)."""

    def t(top: str, i: int, data: bytes) -> bytes | None:
        if top == topic and i == index:
            d = json.loads(data)
            change(d)
            return json.dumps(d, separators=(",", ":")).encode()
        return data

    return t


def without(topic: str) -> Transform:
    """A :func:`rewrite` transform that leaves every message of ``topic`` out."""
    return lambda t, i, data: None if t == topic else data
