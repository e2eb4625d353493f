"""The Python virtual device: :class:`~hil.device_core.DeviceCore` in real time.

A thin I/O shell around the sans-I/O core.  Device time is the wall clock (monotonic)
since the device started, paused while the device's thread is starved by a loaded
machine (:data:`STALL_US`: a microcontroller is never descheduled, so the host must not
be blamed with a watchdog trip for the simulator's stall); a thread sleeps until the
core's next deadline or until the host sends bytes.  Two ways in:

- :class:`VirtualDevice` with :meth:`VirtualDevice.open_pipe` gives an in-process byte
  pipe; the ``hilsim://`` pyserial URL handler (:mod:`hil.urlhandler`) uses it.
- :meth:`VirtualDevice.serve_pty` serves the device on a real pty pair, so any serial
  program (pyserial, minicom, the gateway) can open ``device.pty_path``.
"""

from __future__ import annotations

import contextlib
import errno
import os
import select
import threading
import time
import tty
from collections.abc import Callable
from pathlib import Path
from typing import Any

from firmware_proto.messages import ResetCause
from gateway.bytequeue import ByteQueue
from hil.device_core import MAX_RATE_HZ, DeviceCore
from hil.exceptions import HilError
from hil.plant import HeldPlant, Plant

#: A wake-up later than this (the thread was starved) pauses the device clock by the delay:
#: a real microcontroller is never descheduled, and the host must not be blamed for it.
STALL_US = 15_000


def _now_us() -> int:
    return time.monotonic_ns() // 1000


class PipeEnd:
    """The host's end of an in-process link: what the ``hilsim://`` port reads and writes."""

    def __init__(self, to_device: ByteQueue, from_device: ByteQueue) -> None:
        self._tx = to_device
        self._rx = from_device

    def write(self, data: bytes) -> int:
        if self._tx.closed:
            raise HilError("virtual device link is closed")
        self._tx.write(data)
        return len(data)

    def read(self, size: int, timeout: float | None) -> bytes:
        return self._rx.read(size, timeout)

    @property
    def in_waiting(self) -> int:
        return len(self._rx)

    def reset_input(self) -> None:
        self._rx.clear()

    @property
    def device_gone(self) -> bool:
        """The device closed its end (it was closed or unplugged) and nothing is left."""
        return self._rx.closed and len(self._rx) == 0

    def close(self) -> None:
        self._tx.close()



def point_link(link: Path, target: str) -> None:
    """Make ``link`` a symlink to ``target``, replacing an old one atomically (as udev
    names a USB board): a gateway reconnecting through ``link`` never finds it missing.

    Raises
    ------
    OSError
        The link cannot be made (no such folder, no permission), or ``link`` is something
        other than a symlink (a file of the user's): that is never replaced.  Its
        ``filename`` is ``link`` and its ``strerror`` says what is wrong with that path (the
        temporary name the link is made under is never the user's business).
    """
    if os.path.lexists(link) and not os.path.islink(link):
        what = "a folder" if os.path.isdir(link) else "not a symlink"
        raise FileExistsError(errno.EEXIST, f"it exists and is {what} (left alone)", str(link))
    folder = link.parent
    if not folder.exists():
        raise FileNotFoundError(errno.ENOENT, f"its folder {folder} does not exist", str(link))
    if not folder.is_dir():
        raise NotADirectoryError(errno.ENOTDIR, f"{folder} is not a folder", str(link))
    tmp = link.with_name(f"{link.name}.{os.getpid()}.tmp")
    try:
        tmp.unlink(missing_ok=True)
        os.symlink(target, tmp)
        os.replace(tmp, link)
    except OSError as exc:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
        raise OSError(exc.errno, f"{exc.strerror or exc} (in {folder})", str(link)) from None


class VirtualDevice:
    """The device of ``firmware_proto/spec.md`` in Python, in real time.

    Parameters
    ----------
    plant
        What stands behind the inputs and coils (a :class:`~hil.plant.HeldPlant` by default).
    max_rate_hz, baud
        The highest sample rate it accepts, and optionally the line rate whose link budget
        limits it further (see :class:`~hil.device_core.DeviceCore`).
    """

    def __init__(self, plant: Plant | None = None, *, boot_count: int = 1,
                 max_rate_hz: int = MAX_RATE_HZ, baud: int | None = None) -> None:
        self.plant: Plant = plant if plant is not None else HeldPlant()
        self._t0 = _now_us()
        self.stalls = 0  #: times this device's thread was starved past STALL_US
        self.stalled_us = 0  #: device time paused for those stalls, in all
        self._lock = threading.RLock()
        self.core = DeviceCore(self.plant, boot_count=boot_count, max_rate_hz=max_rate_hz,
                               baud=baud)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._to_device: ByteQueue | None = None
        self._from_device: ByteQueue | None = None
        self._pty_master: int | None = None
        self._pty_slave: int | None = None
        self.pty_path: str | None = None
        self._write: Callable[[bytes], None] | None = None
        self._stream_port: Any = None

    def now_us(self) -> int:
        """Device time: microseconds since this device was created."""
        return _now_us() - self._t0

    # ------------------------------------------------------------------ transports
    def open_pipe(self) -> PipeEnd:
        """Start the device on an in-process pipe and return the host's end of it."""
        self._require_stopped()
        self._to_device, self._from_device = ByteQueue(), ByteQueue()
        from_device = self._from_device
        self._write = from_device.write
        self._start(self._run_pipe)
        return PipeEnd(self._to_device, self._from_device)

    def serve_pty(self, link: Path | None = None) -> str:
        """Start the device on a new pty pair; returns the path a serial program opens.

        With ``link``, also make that path a symlink to the pty (:func:`point_link`): a
        stable name for a device that is unplugged and plugged in again.
        """
        self._require_stopped()
        master, slave = os.openpty()
        tty.setraw(master)
        tty.setraw(slave)
        self._pty_master, self._pty_slave = master, slave
        self.pty_path = os.ttyname(slave)

        def write(data: bytes) -> None:
            view = memoryview(data)
            while view:
                try:
                    n = os.write(master, view)
                except BlockingIOError:
                    time.sleep(0.0005)
                    continue
                view = view[n:]

        self._write = write
        self._start(self._run_pty)
        if link is not None:
            try:
                point_link(link, self.pty_path)
            except OSError:
                self.close()
                raise
        return self.pty_path

    def serve_stream(self, port: Any) -> None:
        """Start the device on any port-like object (``read``/``write``/``in_waiting``/
        ``timeout``), e.g. the device side of :class:`gateway.can_link.CanStreamPort`."""
        self._require_stopped()
        self._write = port.write
        self._stream_port = port
        self._start(self._run_stream)

    def serve_can(self, url: str) -> None:
        """Serve the device on a python-can bus, as ``can://INTERFACE/CHANNEL?node=N``."""
        from gateway.can_link import CanStreamPort, open_bus, parse_can_url

        spec = parse_can_url(url)
        self.serve_stream(CanStreamPort(open_bus(spec), node=spec.node, fd=spec.fd,
                                        device_side=True))

    def _require_stopped(self) -> None:
        if self._thread is not None:
            raise HilError("virtual device is already running")

    def _start(self, target: Callable[[], None]) -> None:
        self._stop.clear()
        self._thread = threading.Thread(target=target, name="virtual-device", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ loops
    def _timeout(self) -> float:
        with self._lock:
            dt = self.core.next_deadline_us() - self.now_us()
        return min(max(dt / 1e6, 0.0), 0.05)

    def _emit(self, data: bytes) -> None:
        if data and self._write is not None:
            self._write(data)

    def _serve(self, read: Callable[[float], bytes]) -> None:
        """The device loop: wait for host bytes or the next deadline, feed or poll, emit.

        ``read(timeout)`` returns what the host sent (possibly nothing) and raises
        :class:`OSError` when the transport is gone, which ends the loop.
        """
        while not self._stop.is_set():
            timeout = self._timeout()
            asleep = _now_us()
            try:
                data = read(timeout)
            except OSError:
                return
            late = _now_us() - asleep - round(timeout * 1e6)
            if late > STALL_US:
                # This thread was not run for a while (a loaded machine): a microcontroller
                # never is. Its clock pauses for that time, as if it had been frozen, so
                # that the host is not blamed (a watchdog trip) for the simulator's stall.
                with self._lock:
                    self._t0 += late
                    self.stalls += 1
                    self.stalled_us += late
            with self._lock:
                now = self.now_us()
                out = self.core.feed(data, now) if data else self.core.poll(now)
            try:
                self._emit(out)
            except OSError:
                return

    def _run_pipe(self) -> None:
        pipe = self._to_device
        assert pipe is not None

        def read(timeout: float) -> bytes:
            if pipe.closed:
                raise OSError("pipe closed")
            return pipe.read_available(timeout)

        self._serve(read)

    def _run_stream(self) -> None:
        port = self._stream_port

        def read(timeout: float) -> bytes:
            port.timeout = timeout
            data: bytes = port.read(1)
            if data and port.in_waiting:
                data += port.read(port.in_waiting)
            return data

        self._serve(read)

    def _run_pty(self) -> None:
        master = self._pty_master
        assert master is not None

        def read(timeout: float) -> bytes:
            try:
                ready, _, _ = select.select([master], [], [], timeout)
            except ValueError as exc:
                raise OSError(str(exc)) from exc
            return os.read(master, 4096) if ready else b""

        self._serve(read)

    # ------------------------------------------------------------------ control
    def reset(self, cause: ResetCause = ResetCause.EXTERNAL) -> None:
        """Reset the device as its reset pin would: it reboots SAFE with boot_count + 1."""
        with self._lock:
            self.core.reset(self.now_us(), cause)

    def close(self) -> None:
        self._stop.set()
        if self._to_device is not None:
            self._to_device.close()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        for fd in (self._pty_master, self._pty_slave):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._pty_master = self._pty_slave = None
        if self._stream_port is not None:
            with contextlib.suppress(Exception):
                self._stream_port.close()
            self._stream_port = None
        if self._from_device is not None:
            self._from_device.close()

    def __enter__(self) -> VirtualDevice:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
