"""The session recorder in a child process, so that the real-time loop never pays for it.

:class:`BackgroundRecorder` has the interface of :class:`~gateway.recorder.SessionRecorder`
but only packs each message into a buffer and, once per tick (:meth:`~BackgroundRecorder.commit`),
hands the buffer to a child process through a pipe without blocking.  The child
(``python -m gateway.record_worker``) runs a :class:`~gateway.recorder.SessionRecorder`:
JSON to MCAP records, zstd compression, file writes.  So

- the loop's cost of recording is packing bytes (measured in ``bench/bench_gateway.py``);
- a full disk or an I/O error fails the child, not the loop: the loop learns of it at its
  next :meth:`~BackgroundRecorder.commit` as :class:`~gateway.exceptions.RecorderWriteError`
  and takes its safe-stop path;
- nothing is dropped: a pipe that is full keeps the bytes in the parent until the child
  takes them (past ``backlog_limit`` bytes the recorder is declared failed, never silent);
- the child ignores the terminal's signals and finishes the file (summary, index) when the
  parent closes the pipe, even if the parent was killed.

The same child serves the live view (``live=(host, port)``, :mod:`gateway.live`): every
JSON record it gets is also handed to a Foxglove WebSocket server, so the loop pays
nothing more for watching a session live.  With ``path=None`` the child only serves the
live view and writes nothing to disk (``fourphase run --log none --live``); the loop's side
is the same either way.  A live view that fails stops serving and never fails the file.

Pipe records, parent → child: ``kind u8, length u32`` then the body (see ``_pack_*``).
Status, child → parent: one JSON object per line.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import select
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any, BinaryIO

from gateway.exceptions import GatewayError, RecorderError, RecorderWriteError
from gateway.recorder import SessionRecorder, check_log_path

if TYPE_CHECKING:
    from gateway.live import LiveView

_HEAD = struct.Struct("<BI")
_MSG = struct.Struct("<qq")
_MSG_KIND, _META_KIND, _ATTACH_KIND, _FLUSH_KIND, _CLOSE_KIND = 1, 2, 3, 4, 5
_F_SETPIPE_SZ = 1031  # Linux fcntl
_PIPE_SIZE = 1 << 20


class BackgroundRecorder:
    """A :class:`SessionRecorder` in a child process; the parent only packs and hands over.

    Parameters
    ----------
    path, metadata, overwrite, flush_every_s
        As for :class:`~gateway.recorder.SessionRecorder`; ``path=None`` records nothing to
        disk (then ``live`` must be given).
    live
        ``(host, port)`` to serve the session live to Foxglove from the child (port 0: a
        free one, see :attr:`live_address`); None: no live view.
    backlog_limit
        Bytes the parent may hold for a child that cannot keep up before the recorder is
        declared failed.
    start_timeout_s
        How long the child may take to create the file.
    """

    def __init__(
        self,
        path: str | os.PathLike[str] | None,
        metadata: dict[str, dict[str, Any]] | None = None,
        *,
        overwrite: bool = False,
        flush_every_s: float = 1.0,
        backlog_limit: int = 256 << 20,
        start_timeout_s: float = 20.0,
        live: tuple[str, int] | None = None,
    ) -> None:
        if path is None and live is None:
            raise RecorderError("nothing to do: no session file and no live view")
        self.path = None if path is None else check_log_path(path, overwrite=overwrite)
        self.live = live
        self.live_address: str | None = None  #: HOST:PORT the live view listens on
        self.backlog_limit = backlog_limit
        self.failure: str | None = None
        self.closed = False
        self.messages = 0  #: messages handed over
        self._status: dict[str, Any] = {}
        self._buf = bytearray()
        self._pending = bytearray()
        self._lines = b""
        self._commits = 0
        argv = [sys.executable, "-m", "gateway.record_worker",
                *([] if self.path is None else [str(self.path)]),
                "--flush-every", repr(flush_every_s)]
        if overwrite:
            argv.append("--overwrite")
        if live is not None:
            from gateway.live import format_address

            argv += ["--live", format_address(*live)]
        try:
            self._proc = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                          start_new_session=True, close_fds=True)
        except OSError as exc:
            raise RecorderError(f"cannot start the session recorder: {exc}") from exc
        assert self._proc.stdin is not None and self._proc.stdout is not None
        self._out = self._proc.stdin.fileno()
        self._in = self._proc.stdout.fileno()
        with contextlib.suppress(OSError):
            fcntl.fcntl(self._out, _F_SETPIPE_SZ, _PIPE_SIZE)
        deadline = time.monotonic() + start_timeout_s
        while "ready" not in self._status and "error" not in self._status:
            remaining = deadline - time.monotonic()
            if remaining <= 0 or (self._proc.poll() is not None and not self._read_status(0)):
                self._kill()
                what = self.path if self.path is not None else "the live view"
                raise RecorderError(f"the session recorder for {what} did not start"
                                    f" (exit code {self._proc.returncode})")
            self._read_status(min(remaining, 0.1))
        if "error" in self._status:
            self._kill()
            raise RecorderError(str(self._status["error"]))
        live_at = self._status.get("live")
        self.live_address = str(live_at) if live_at else None
        for fd in (self._out, self._in):
            os.set_blocking(fd, False)
        for name, data in (metadata or {}).items():
            self.add_metadata(name, data)

    # ------------------------------------------------------------------ packing
    def _put(self, kind: int, body: bytes) -> None:
        if self.closed:
            raise RecorderError("session recorder is closed")
        self._buf += _HEAD.pack(kind, len(body))
        self._buf += body

    def write(self, topic: str, log_ns: int, data: dict[str, Any] | bytes,
              publish_ns: int | None = None) -> None:
        """As :meth:`SessionRecorder.write`; bytes on a JSON topic are JSON already encoded."""
        payload = data if isinstance(data, bytes | bytearray) else json.dumps(
            data, separators=(",", ":")).encode()
        t = topic.encode()
        self._buf += _HEAD.pack(_MSG_KIND, 1 + len(t) + 16 + len(payload))
        self._buf.append(len(t))
        self._buf += t
        self._buf += _MSG.pack(log_ns, -1 if publish_ns is None else publish_ns)
        self._buf += payload
        self.messages += 1

    def event(self, log_ns: int, text: str, level: str = "info", kind: str = "note",
              **data: Any) -> None:
        record: dict[str, Any] = {"level": level, "kind": kind, "text": text}
        if data:
            record["data"] = data
        self.write("/events", log_ns, record)

    def add_metadata(self, name: str, data: dict[str, Any]) -> None:
        self._put(_META_KIND, json.dumps({"name": name, "data": data}).encode())

    def add_attachment(self, name: str, media_type: str, data: bytes, log_ns: int = 0) -> None:
        head = json.dumps({"name": name, "media_type": media_type, "log_ns": log_ns}).encode()
        self._put(_ATTACH_KIND, struct.pack("<I", len(head)) + head + data)

    def flush(self) -> None:
        """Ask the child to flush its file now (it also does so every ``flush_every_s``)."""
        self._put(_FLUSH_KIND, b"")
        self.commit()

    # ------------------------------------------------------------------ handing over
    def commit(self) -> None:
        """Hand what was packed to the child without blocking; raise if the child failed.

        Raises
        ------
        RecorderWriteError
            The child reported a failed write, died, or cannot keep up.
        """
        if self.failure is not None:
            raise RecorderWriteError(self.failure, self.recorded())
        if self._buf:
            self._pending += self._buf
            self._buf.clear()
        self._commits += 1
        if self._pending:
            try:
                n = os.write(self._out, self._pending)
                del self._pending[:n]
            except BlockingIOError:
                pass
            except OSError as exc:  # the child is gone
                self._fail(f"the session recorder process stopped ({exc})")
            if len(self._pending) > self.backlog_limit:
                self._fail(f"the session recorder cannot keep up ({len(self._pending)} bytes "
                           "waiting)")
        if self._commits % 50 == 0 or self.failure is not None:
            self._check()
        if self.failure is not None:
            raise RecorderWriteError(self.failure, self.recorded())

    def _check(self) -> None:
        self._read_status(0)
        if "failed" in self._status and self.failure is None:
            self.failure = str(self._status["failed"])
        if self.failure is None and self._proc.poll() is not None:
            self._read_status(0)
            if "failed" in self._status:
                self.failure = str(self._status["failed"])
            else:
                self.failure = (f"the session recorder process died (exit code "
                                f"{self._proc.returncode})")

    def _fail(self, why: str) -> None:
        if self.failure is None:
            self.failure = why

    def _read_status(self, timeout: float) -> bool:
        """Read status lines that arrived (waiting up to ``timeout``); True if any did."""
        got = False
        try:
            ready, _, _ = select.select([self._in], [], [], timeout)
        except (OSError, ValueError):
            return False
        while ready:
            try:
                chunk = os.read(self._in, 65536)
            except BlockingIOError:
                break
            except OSError:
                break
            if not chunk:
                break
            self._lines += chunk
            got = True
            if os.get_blocking(self._in):
                break
        while b"\n" in self._lines:
            line, self._lines = self._lines.split(b"\n", 1)
            with contextlib.suppress(ValueError):
                self._status.update(json.loads(line))
        return got

    def recorded(self) -> str:
        """How much of the session is safely in the file, as the child last reported it."""
        text = self._status.get("recorded")
        return str(text) if text else "nothing is known to be in the file"

    @property
    def messages_safe(self) -> int:
        return int(self._status.get("safe", 0))

    # ------------------------------------------------------------------ closing
    def close(self, summary: dict[str, Any] | None = None, log_ns: int | None = None,
              timeout_s: float = 60.0) -> None:
        """Hand over the rest and the summary, let the child write the index, wait for it.

        Raises :class:`RecorderWriteError` if the file could not be finished (the failure
        and how much was recorded are in the message).
        """
        if self.closed:
            return
        body = json.dumps({"summary": summary, "log_ns": log_ns}).encode()
        self._buf += _HEAD.pack(_CLOSE_KIND, len(body)) + body
        self._pending += self._buf
        self._buf.clear()
        self.closed = True
        deadline = time.monotonic() + timeout_s
        while self._pending and time.monotonic() < deadline:
            try:
                n = os.write(self._out, self._pending)
                del self._pending[:n]
            except BlockingIOError:
                select.select([], [self._out], [], 0.05)
            except OSError:
                break
        with contextlib.suppress(OSError):
            os.close(self._out)
        with contextlib.suppress(OSError, ValueError):
            assert self._proc.stdin is not None
            self._proc.stdin.close()
        while self._proc.poll() is None and time.monotonic() < deadline:
            self._read_status(0.05)
        self._read_status(0)
        if self._proc.poll() is None:
            self._kill()
            self._fail("the session recorder did not finish the file in time")
        if "failed" in self._status:
            self._fail(str(self._status["failed"]))
        elif not self._status.get("closed"):
            self._fail(f"the session recorder process died (exit code {self._proc.returncode})")
        with contextlib.suppress(OSError, ValueError):
            assert self._proc.stdout is not None
            self._proc.stdout.close()
        if self.failure is not None:
            raise RecorderWriteError(self.failure, self.recorded())

    def _kill(self) -> None:
        with contextlib.suppress(OSError):
            self._proc.kill()
        with contextlib.suppress(subprocess.TimeoutExpired):
            self._proc.wait(5)

    def __enter__(self) -> BackgroundRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ---------------------------------------------------------------------- the child
def _status(out: BinaryIO, **fields: Any) -> None:
    with contextlib.suppress(OSError):
        out.write(json.dumps(fields).encode() + b"\n")
        out.flush()


def _read_exact(inp: BinaryIO, n: int) -> bytes | None:
    data = inp.read(n)
    if data is None or len(data) < n:
        return None
    return data


def worker_main(argv: list[str] | None = None) -> int:
    """The child: read records from stdin, write them with a SessionRecorder, report."""
    import argparse

    p = argparse.ArgumentParser(prog="python -m gateway.record_worker")
    p.add_argument("path", type=Path, nargs="?", default=None,
                   help="the session file (none: serve the live view only)")
    p.add_argument("--flush-every", type=float, default=1.0)
    p.add_argument("--overwrite", action="store_true")
    p.add_argument("--live", default=None, metavar="HOST:PORT",
                   help="also serve the session live to Foxglove (gateway.live)")
    args = p.parse_args(argv)
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, signal.SIG_IGN)  # the parent decides when the session ends
    inp = sys.stdin.buffer
    out = sys.stdout.buffer
    if args.path is None and args.live is None:
        _status(out, error="the recorder needs a session file, --live, or both")
        return 2
    live = None
    rec: SessionRecorder | None = None
    try:
        if args.live is not None:  # first: an address in use must leave no file behind
            from gateway.live import LiveView, parse_live_address

            live = LiveView(*parse_live_address(args.live))
        if args.path is not None:
            rec = SessionRecorder(args.path, overwrite=args.overwrite,
                                  flush_every_s=args.flush_every)
    except GatewayError as exc:
        if live is not None:
            live.close()
        _status(out, error=str(exc))
        return 2
    _status(out, ready=True, live=None if live is None else live.address)
    try:
        return _serve(inp, out, rec, live)
    finally:
        if live is not None:
            live.close()


def _serve(inp: BinaryIO, out: BinaryIO, rec: SessionRecorder | None,
           live: LiveView | None) -> int:
    """Hand every record to the file and to the live view until the parent closes the pipe."""
    if rec is None:
        _status(out, recorded="nothing is recorded to disk (live view only)")
    reported_safe = -1
    summary: dict[str, Any] | None = None
    close_log_ns: int | None = None
    while True:
        head = _read_exact(inp, _HEAD.size)
        if head is None:
            break  # the parent is gone or closed the pipe: finish the file
        kind, length = _HEAD.unpack(head)
        body = _read_exact(inp, length) if length else b""
        if body is None:
            break
        if kind == _CLOSE_KIND:
            closing = json.loads(body)
            summary, close_log_ns = closing.get("summary"), closing.get("log_ns")
            break
        if live is not None and kind == _MSG_KIND:
            live = _serve_live(live, body, out)
        if rec is None or rec.failure is not None:
            continue  # drain, so that the parent never blocks on a failed child
        try:
            _record(rec, kind, body)
        except RecorderWriteError as exc:
            _status(out, failed=str(exc), recorded=exc.recorded, safe=rec.messages_safe)
            continue
        if rec.messages_safe != reported_safe:
            reported_safe = rec.messages_safe
            _status(out, safe=rec.messages_safe, recorded=rec.recorded())
    if live is not None and summary is not None:
        with contextlib.suppress(Exception):
            live.write("/summary", close_log_ns or 0, summary)
    if rec is None:
        _status(out, closed=True, safe=0, recorded="nothing was recorded to disk (live view "
                "only)")
        return 0
    try:
        rec.close(summary, close_log_ns)
    except RecorderWriteError as exc:
        _status(out, failed=str(exc), recorded=exc.recorded, safe=rec.messages_safe)
        return 1
    if rec.failure is not None:
        _status(out, failed=rec.failure, recorded=rec.recorded(), safe=rec.messages_safe)
        return 1
    _status(out, closed=True, safe=rec.messages_safe, recorded=rec.recorded())
    return 0


def _record(rec: SessionRecorder, kind: int, body: bytes) -> None:
    """One pipe record into the session file."""
    if kind == _MSG_KIND:
        tlen = body[0]
        topic = body[1:1 + tlen].decode()
        log_ns, publish_ns = _MSG.unpack_from(body, 1 + tlen)
        rec.write(topic, log_ns, body[1 + tlen + 16:], None if publish_ns < 0 else publish_ns)
    elif kind == _META_KIND:
        meta = json.loads(body)
        rec.add_metadata(meta["name"], meta["data"])
    elif kind == _ATTACH_KIND:
        (hlen,) = struct.unpack_from("<I", body)
        info = json.loads(body[4:4 + hlen])
        rec.add_attachment(info["name"], info["media_type"], body[4 + hlen:], info["log_ns"])
    elif kind == _FLUSH_KIND:
        rec.flush()


def _serve_live(live: LiveView, body: bytes, out: BinaryIO) -> LiveView | None:
    """One message record to the live view; a live view that fails is dropped (the file
    goes on): returns the live view, or None once it failed."""
    tlen = body[0]
    topic = body[1:1 + tlen].decode()
    if topic not in live.topics:
        return live
    log_ns, _ = _MSG.unpack_from(body, 1 + tlen)
    try:
        live.write(topic, log_ns, body[1 + tlen + 16:])
    except Exception as exc:  # any failure of the live server must not reach the file
        why = f"the live view stopped: {type(exc).__name__}: {exc}"
        _status(out, live_failed=why)
        print(f"fourphase: {why} (the session and its recording go on)", file=sys.stderr)
        with contextlib.suppress(Exception):
            live.close()
        return None
    return live


if __name__ == "__main__":
    sys.exit(worker_main())
