"""The session recorder: one MCAP file per session, typed JSON channels, nothing lost.

Every channel's messages carry ``log_time`` = host monotonic time since the session
started (ns) and ``publish_time`` = device time (ns) where there is one.  Session
metadata (config, robot description, firmware caps, code version) goes into MCAP
metadata records.  The writer is flushed every ``flush_every_s`` seconds of log time,
so a crash loses at most that much; :meth:`SessionRecorder.close` writes the summary
and index.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
from pathlib import Path
from typing import Any

from mcap.writer import CompressionType, Writer

from gateway.exceptions import RecorderError
from gateway.schemas import RAW_ENCODING, RAW_TOPICS, SCHEMAS, TOPICS

PROFILE = "fourphase"


def code_version() -> str:
    """The package version plus the git commit it runs from, if it runs from a checkout."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        v = version("fourphase")
    except PackageNotFoundError:
        v = "unknown"
    try:
        here = Path(__file__).resolve().parent
        rev = subprocess.run(["git", "-C", str(here), "rev-parse", "--short", "HEAD"],
                             capture_output=True, text=True, timeout=2, check=False)
        if rev.returncode == 0 and rev.stdout.strip():
            v += f"+g{rev.stdout.strip()}"
    except (OSError, subprocess.SubprocessError):
        pass
    return v


class SessionRecorder:
    """Writes one session to ``path`` (an ``.mcap`` file).

    Parameters
    ----------
    path
        Output file; its directory is created.  An existing file is refused unless
        ``overwrite`` is set, so no earlier session is lost by accident.
    metadata
        Name → JSON-serialisable dict, each written as one MCAP metadata record.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        metadata: dict[str, dict[str, Any]] | None = None,
        *,
        overwrite: bool = False,
        flush_every_s: float = 1.0,
        compression: CompressionType = CompressionType.ZSTD,
    ) -> None:
        self.path = Path(path)
        if self.path.exists() and not overwrite:
            raise RecorderError(f"{self.path} exists; choose another --log file or remove it")
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        except OSError as exc:
            raise RecorderError(f"cannot write session log {self.path}: {exc}") from exc
        self._writer = Writer(self._file, compression=compression, chunk_size=256 * 1024)
        self._writer.start(profile=PROFILE, library=f"fourphase {code_version()}")
        self._channels: dict[str, int] = {}
        self._seq: dict[str, int] = {}
        self._flush_ns = int(flush_every_s * 1e9)
        self._last_flush = 0
        self.messages = 0
        self.closed = False
        base = {"code_version": {"version": code_version(), "python": platform.python_version(),
                                 "host": platform.node()}}
        for name, data in {**base, **(metadata or {})}.items():
            self.add_metadata(name, data)

    def add_metadata(self, name: str, data: dict[str, Any]) -> None:
        """One metadata record; values that are not strings are stored as JSON."""
        flat = {k: v if isinstance(v, str) else json.dumps(v, sort_keys=True)
                for k, v in data.items()}
        self._writer.add_metadata(name, flat)

    def _channel(self, topic: str) -> int:
        cid = self._channels.get(topic)
        if cid is not None:
            return cid
        if topic in RAW_TOPICS:
            cid = self._writer.register_channel(topic, RAW_ENCODING, 0)
        else:
            try:
                schema_name = TOPICS[topic]
            except KeyError:
                raise RecorderError(f"unknown topic {topic!r}; known: {sorted(TOPICS)}") from None
            sid = self._writer.register_schema(
                schema_name, "jsonschema", json.dumps(SCHEMAS[schema_name]).encode())
            cid = self._writer.register_channel(topic, "json", sid)
        self._channels[topic] = cid
        self._seq[topic] = 0
        return cid

    def write(self, topic: str, log_ns: int, data: dict[str, Any] | bytes,
              publish_ns: int | None = None) -> None:
        """Record one message on ``topic`` at host time ``log_ns``."""
        if self.closed:
            raise RecorderError("session recorder is closed")
        cid = self._channel(topic)
        payload = data if isinstance(data, bytes) else json.dumps(
            data, separators=(",", ":")).encode()
        seq = self._seq[topic]
        self._seq[topic] = seq + 1
        self._writer.add_message(cid, log_time=log_ns, data=payload,
                                 publish_time=log_ns if publish_ns is None else publish_ns,
                                 sequence=seq)
        self.messages += 1
        if log_ns - self._last_flush >= self._flush_ns:
            self.flush()
            self._last_flush = log_ns

    def event(self, log_ns: int, text: str, level: str = "info") -> None:
        self.write("/events", log_ns, {"level": level, "text": text})

    def flush(self) -> None:
        """Write everything buffered so far (a crash after this loses nothing before it)."""
        self._writer.flush()  # type: ignore[no-untyped-call]

    def close(self, summary: dict[str, Any] | None = None, log_ns: int = 0) -> None:
        if self.closed:
            return
        if summary is not None:
            self.write("/summary", log_ns, summary)
            self.add_metadata("summary", summary)
        self._writer.finish()  # type: ignore[no-untyped-call]
        self._file.close()
        self.closed = True

    def __enter__(self) -> SessionRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
