"""The CAN mapping of the wire protocol, and a serial-port-like view of a python-can bus.

Mapping (documented in ``firmware_proto/spec.md`` section 1): the byte stream of COBS
frames is cut into CAN payloads in order; host → device on standard ID
``0x100 + node``, device → host on ``0x180 + node``.  A payload is padded with 0x00 up
to a legal CAN FD length (0..8, 12, 16, 20, 24, 32, 48, 64), or to 8 bytes on classic
CAN; 0x00 is the frame delimiter and idle fill, so padding is harmless.  CAN delivers a
sender's frames in order, which is all COBS needs: no further rules, and any message
(≤ 130 bytes on the wire) crosses in at most three FD frames.

URL: ``can://INTERFACE/CHANNEL?node=1&fd=1&bitrate=1000000`` (python-can interface
names: ``virtual``, ``socketcan``, ``pcan``, ...).
"""

from __future__ import annotations

import threading
import urllib.parse
from dataclasses import dataclass
from typing import Any

from gateway.bytequeue import ByteQueue
from gateway.exceptions import LinkError

HOST_TO_DEVICE = 0x100
DEVICE_TO_HOST = 0x180
FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)


def padded_length(n: int, fd: bool) -> int:
    """The smallest legal CAN payload length holding ``n`` bytes."""
    if not fd:
        return 8
    for length in FD_LENGTHS:
        if length >= n:
            return length
    raise ValueError(f"{n} bytes do not fit one CAN FD frame")


def chunk_stream(data: bytes, fd: bool) -> list[bytes]:
    """Cut ``data`` into CAN payloads, each padded with 0x00 to a legal length."""
    size = 64 if fd else 8
    out = []
    for i in range(0, len(data), size):
        part = data[i : i + size]
        out.append(part + b"\x00" * (padded_length(len(part), fd) - len(part)))
    return out


@dataclass(frozen=True)
class CanUrl:
    interface: str
    channel: str
    node: int = 1
    fd: bool = True
    bitrate: int | None = None


def parse_can_url(url: str) -> CanUrl:
    parts = urllib.parse.urlsplit(url)
    if parts.scheme != "can" or not parts.netloc:
        raise LinkError(f"not a CAN URL: {url!r} (want can://INTERFACE/CHANNEL?node=1&fd=1)")
    query = urllib.parse.parse_qs(parts.query)
    unknown = set(query) - {"node", "fd", "bitrate"}
    if unknown:
        raise LinkError(f"{url!r}: unknown option(s) {sorted(unknown)}; known: bitrate, fd, node")
    try:
        node = int(query.get("node", ["1"])[0])
        fd = query.get("fd", ["1"])[0] not in ("0", "false", "no")
        bitrate = int(query["bitrate"][0]) if "bitrate" in query else None
    except ValueError as exc:
        raise LinkError(f"{url!r}: {exc}") from None
    if not 0 <= node <= 0x7F:
        raise LinkError(f"{url!r}: node must be 0..127")
    return CanUrl(parts.netloc, parts.path.lstrip("/") or "0", node, fd, bitrate)


def open_bus(spec: CanUrl) -> Any:
    import can

    kwargs: dict[str, Any] = {"interface": spec.interface, "channel": spec.channel,
                              "fd": spec.fd}
    if spec.bitrate is not None:
        kwargs["bitrate"] = spec.bitrate
    try:
        return can.Bus(**kwargs)
    except (can.CanError, OSError, ValueError, ImportError) as exc:
        raise LinkError(f"cannot open CAN bus {spec.interface}/{spec.channel}: {exc}") from exc


class CanStreamPort:
    """A pyserial-like port (read/write/in_waiting/timeout) over a python-can bus.

    ``tx_id``/``rx_id`` select the direction: the host uses the defaults, a device
    swaps them.  A background thread moves received payloads into a byte buffer.
    """

    def __init__(self, bus: Any, *, node: int = 1, fd: bool = True, device_side: bool = False,
                 timeout: float | None = 0.05) -> None:
        self.bus = bus
        self.fd = fd
        self.tx_id = (DEVICE_TO_HOST if device_side else HOST_TO_DEVICE) + node
        self.rx_id = (HOST_TO_DEVICE if device_side else DEVICE_TO_HOST) + node
        self.timeout = timeout
        self.portstr = f"can node {node}"
        self._rx = ByteQueue()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._rx_loop, name="can-rx", daemon=True)
        self._thread.start()

    def _rx_loop(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.bus.recv(0.05)
            except Exception:  # a bus that dies (any backend error) ends the stream
                return
            if msg is None or msg.arbitration_id != self.rx_id or msg.is_error_frame:
                continue
            self._rx.write(bytes(msg.data))

    def write(self, data: bytes) -> int:
        import can

        for payload in chunk_stream(bytes(data), self.fd):
            try:
                self.bus.send(can.Message(arbitration_id=self.tx_id, data=payload,
                                          is_fd=self.fd, is_extended_id=False,
                                          bitrate_switch=self.fd))
            except can.CanError as exc:
                raise OSError(f"CAN send failed: {exc}") from exc
        return len(data)

    @property
    def in_waiting(self) -> int:
        return len(self._rx)

    def read(self, size: int = 1) -> bytes:
        return self._rx.read(size, self.timeout)

    def reset_input_buffer(self) -> None:
        self._rx.clear()

    def close(self) -> None:
        self._stop.set()
        self._rx.close()
        self._thread.join(timeout=1.0)
        self.bus.shutdown()


def open_can_port(url: str, timeout: float = 0.05) -> CanStreamPort:
    spec = parse_can_url(url)
    return CanStreamPort(open_bus(spec), node=spec.node, fd=spec.fd, timeout=timeout)
