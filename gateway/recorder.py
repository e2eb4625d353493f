"""The session recorder: one MCAP file per session, typed JSON channels, nothing lost.

Every channel's messages carry ``log_time`` = host monotonic time since the session
started (ns) and ``publish_time`` = device time (ns) where there is one.  Session
metadata (config, robot description, firmware caps, code version) goes into MCAP
metadata records, and the robot description and device configuration also into MCAP
attachments, as files a user can take out again.  The writer is flushed every
``flush_every_s`` seconds of log time, so a crash loses at most that much;
:meth:`SessionRecorder.close` writes the summary and the index.

A write that fails (a full disk, an I/O error) raises :class:`RecorderWriteError`, which
says what failed and how much of the session is safely in the file; the recorder is then
*failed*: later writes raise at once, and :meth:`close` only closes the file.  The file is
readable up to its last flush (``replay.reader`` reads a file without an index front to
back).

:class:`SessionRecorder` writes in the calling thread.  The real-time loop uses
:class:`gateway.record_worker.BackgroundRecorder`, which runs one of these in a child
process, so that neither the recording's cost nor its failure reaches the loop.
"""

from __future__ import annotations

import contextlib
import json
import os
import platform
import subprocess
import time
from pathlib import Path
from typing import Any

from mcap.writer import CompressionType, Writer

from gateway.exceptions import RecorderError, RecorderWriteError
from gateway.paths import place_problem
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


def check_log_path(path: str | os.PathLike[str], *, overwrite: bool = False) -> Path:
    """Refuse a session log path that cannot be used, before anything is created.

    Raises :class:`RecorderError` if the file exists (and ``overwrite`` is off), if it
    names a directory, or if its directory cannot be made or written
    (:func:`check_folder_writable`).  The directory is not created here.
    """
    p = Path(path)
    if p.is_dir():
        raise RecorderError(f"{p} is a directory; give a file name for the session log")
    if p.exists() and not overwrite:
        raise RecorderError(f"{p} exists; choose another --log file or remove it")
    check_folder_writable(p)
    return p


def check_folder_writable(path: Path) -> None:
    """Refuse a file whose folder cannot be made or written, before anything is created.

    The nearest folder of ``path`` that exists must be a directory this process may write
    in (a regular file in the way, or a read-only place, raises :class:`RecorderError`).
    """
    problem = place_problem(path)
    if problem is not None:
        raise RecorderError(f"cannot write {path}: {problem}")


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
        self.path = check_log_path(path, overwrite=overwrite)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        except OSError as exc:
            raise RecorderError(f"cannot write session log {self.path}: {exc}") from exc
        self._writer = Writer(self._file, compression=compression, chunk_size=256 * 1024)
        self._channels: dict[str, int] = {}
        self._seq: dict[str, int] = {}
        self._flush_ns = int(flush_every_s * 1e9)
        self._last_flush = 0
        self.messages = 0  #: messages handed to the writer
        self.messages_safe = 0  #: messages in the file as of the last successful flush
        self.bytes_safe = 0  #: file size at the last successful flush
        self.last_log_ns = 0  #: log time of the newest message handed to the writer
        self.safe_log_ns = 0  #: log time of the newest message safely in the file
        self.closed = False
        self.failure: str | None = None  #: what failed, once a write failed
        base = {"code_version": {"version": code_version(), "python": platform.python_version(),
                                 "host": platform.node()}}
        self._guard(lambda: self._writer.start(profile=PROFILE,
                                               library=f"fourphase {code_version()}"))
        for name, data in {**base, **(metadata or {})}.items():
            self.add_metadata(name, data)

    # ------------------------------------------------------------------ failures
    def _guard(self, action: Any) -> Any:
        """Run one writer call; turn an OS error into a failed recorder and a clear error."""
        if self.failure is not None:
            raise RecorderWriteError(f"session recorder failed earlier: {self.failure}",
                                     self.recorded())
        if self.closed:
            raise RecorderError("session recorder is closed")
        try:
            return action()
        except (OSError, ValueError) as exc:
            self.failure = f"writing {self.path} failed: {exc}"
            raise RecorderWriteError(self.failure, self.recorded()) from exc

    def recorded(self) -> str:
        """How much of the session is safely in the file, in words."""
        return (f"{self.messages_safe} of {self.messages} messages "
                f"({self.safe_log_ns / 1e9:.1f} s of the session, {self.bytes_safe} bytes) "
                "are in the file up to its last flush")

    # ------------------------------------------------------------------ writing
    def add_metadata(self, name: str, data: dict[str, Any]) -> None:
        """One metadata record; values that are not strings are stored as JSON."""
        flat = {k: v if isinstance(v, str) else json.dumps(v, sort_keys=True)
                for k, v in data.items()}
        self._guard(lambda: self._writer.add_metadata(name, flat))

    def add_attachment(self, name: str, media_type: str, data: bytes, log_ns: int = 0) -> None:
        """One file stored in the session (e.g. ``robot.toml``), readable with any MCAP tool."""
        now = time.time_ns()
        self._guard(lambda: self._writer.add_attachment(now, log_ns, name, media_type, data))

    def _channel(self, topic: str) -> int:
        cid = self._channels.get(topic)
        if cid is not None:
            return cid
        if topic in RAW_TOPICS:
            cid = self._guard(lambda: self._writer.register_channel(topic, RAW_ENCODING, 0))
        else:
            try:
                schema_name = TOPICS[topic]
            except KeyError:
                raise RecorderError(f"unknown topic {topic!r}; known: {sorted(TOPICS)}") from None
            sid = self._guard(lambda: self._writer.register_schema(
                schema_name, "jsonschema", json.dumps(SCHEMAS[schema_name]).encode()))
            cid = self._guard(lambda: self._writer.register_channel(topic, "json", sid))
        assert isinstance(cid, int)
        self._channels[topic] = cid
        self._seq[topic] = 0
        return cid

    def write(self, topic: str, log_ns: int, data: dict[str, Any] | bytes,
              publish_ns: int | None = None) -> None:
        """Record one message on ``topic`` at host time ``log_ns``.

        ``data`` is a JSON-ready dict, or bytes: the raw link bytes on a raw topic, or the
        message's JSON already encoded on a JSON topic.
        """
        if self.failure is not None or self.closed:
            self._guard(lambda: None)
        cid = self._channel(topic)
        payload = data if isinstance(data, bytes | bytearray) else json.dumps(
            data, separators=(",", ":")).encode()
        seq = self._seq[topic]
        self._seq[topic] = seq + 1
        self._guard(lambda: self._writer.add_message(
            cid, log_time=log_ns, data=bytes(payload),
            publish_time=log_ns if publish_ns is None else publish_ns, sequence=seq))
        self.messages += 1
        self.last_log_ns = max(self.last_log_ns, log_ns)
        if log_ns - self._last_flush >= self._flush_ns:
            self.flush()
            self._last_flush = log_ns

    def event(self, log_ns: int, text: str, level: str = "info", kind: str = "note",
              **data: Any) -> None:
        """One line on ``/events``: ``level`` info/warning/error, ``kind`` a stable tag."""
        record: dict[str, Any] = {"level": level, "kind": kind, "text": text}
        if data:
            record["data"] = data
        self.write("/events", log_ns, record)

    def commit(self) -> None:
        """The end of one loop iteration: nothing to hand over (this recorder writes at
        once); raises if it failed, like :meth:`BackgroundRecorder.commit`."""
        if self.failure is not None:
            raise RecorderWriteError(self.failure, self.recorded())

    def flush(self) -> None:
        """Write everything buffered so far (a crash after this loses nothing before it)."""
        self._guard(self._writer.flush)
        self._guard(self._file.flush)
        self.messages_safe = self.messages
        self.safe_log_ns = self.last_log_ns
        with contextlib.suppress(OSError):
            self.bytes_safe = self._file.tell()

    def close(self, summary: dict[str, Any] | None = None, log_ns: int | None = None) -> None:
        """Write ``summary`` (on ``/summary`` at ``log_ns``, default: the newest log time, and
        as metadata), the index, and close the file.

        A failed recorder only closes its file (whatever the disk still takes is kept).
        Raises :class:`RecorderWriteError` if finishing the file fails now.
        """
        if self.closed:
            return
        if self.failure is not None:
            self._close_file()
            return
        try:
            if summary is not None:
                self.write("/summary", self.last_log_ns if log_ns is None else log_ns, summary)
                self.add_metadata("summary", summary)
            self._guard(self._writer.finish)
            self._guard(self._file.flush)
            self.messages_safe = self.messages
            self.safe_log_ns = self.last_log_ns
            self.bytes_safe = self._file.tell()
        finally:
            self._close_file()

    def _close_file(self) -> None:
        self.closed = True
        try:
            self._file.close()
        except OSError as exc:  # the buffered tail did not fit: the file ends at the last flush
            if self.failure is None:
                self.failure = f"closing {self.path} failed: {exc}"

    def __enter__(self) -> SessionRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
