"""The CAN mapping of the wire protocol, and a serial-port-like view of a python-can bus.

Mapping (documented in ``firmware_proto/spec.md`` section 1): the byte stream of COBS
frames is cut into CAN payloads in order; host → device on standard ID
``0x100 + node``, device → host on ``0x180 + node``.  A payload is padded with 0x00 up
to a legal CAN FD length (0..8, 12, 16, 20, 24, 32, 48, 64), or to 8 bytes on classic
CAN; 0x00 is the frame delimiter and idle fill, so padding is harmless.  CAN delivers a
sender's frames in order, which is all COBS needs: no further rules, and any message
(≤ 130 bytes on the wire) crosses in at most three FD frames.

URL: ``can://INTERFACE/CHANNEL?node=1&fd=1&bitrate=1000000`` (python-can interface
names: ``virtual``, ``socketcan``, ``pcan``, ``udp_multicast``, ...).

``udp_multicast`` is python-can's software bus between processes (and hosts on one LAN):
CHANNEL is a multicast group (``239.74.163.2``, or an IPv6 ``ff..`` group) and ``port=``
its UDP port (default 43113).  A bus is its *port*: python-can binds every member to
``("", port)``, and Linux delivers a multicast datagram to every socket on that port that
any member joined a group for, so two groups on one port see each other's frames.  Give
two sessions on one machine two ports.
"""

from __future__ import annotations

import ipaddress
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
    port: int | None = None  #: the UDP port of a ``udp_multicast`` bus


def _check_multicast_group(url: str, group: str) -> None:
    try:
        multicast = ipaddress.ip_address(group).is_multicast
    except ValueError:
        multicast = False
    if not multicast:
        raise LinkError(f"{url!r}: a udp_multicast channel is a multicast group address "
                        f"(224.0.0.0/4 or ff00::/8), e.g. 239.74.163.2; got {group!r}")


def parse_can_url(url: str) -> CanUrl:
    parts = urllib.parse.urlsplit(url)
    if parts.scheme != "can" or not parts.netloc:
        raise LinkError(f"not a CAN URL: {url!r} (want can://INTERFACE/CHANNEL?node=1&fd=1)")
    query = urllib.parse.parse_qs(parts.query)
    unknown = set(query) - {"node", "fd", "bitrate", "port"}
    if unknown:
        raise LinkError(f"{url!r}: unknown option(s) {sorted(unknown)}; known: bitrate, fd, "
                        "node, port (udp_multicast)")
    twice = sorted(k for k, values in query.items() if len(values) > 1)
    if twice:
        raise LinkError(f"{url!r}: {', '.join(twice)} given more than once; give each once")
    try:
        node = int(query.get("node", ["1"])[0])
        fd = query.get("fd", ["1"])[0] not in ("0", "false", "no")
        bitrate = int(query["bitrate"][0]) if "bitrate" in query else None
        port = int(query["port"][0]) if "port" in query else None
    except ValueError as exc:
        raise LinkError(f"{url!r}: node, bitrate and port must be integers ({exc})") from None
    if not 0 <= node <= 0x7F:
        raise LinkError(f"{url!r}: node must be 0..127")
    channel = parts.path.lstrip("/")
    if not channel:
        raise LinkError(f"{url!r} names no bus: want can://{parts.netloc}/CHANNEL?node=1 "
                        "(e.g. can://socketcan/can0, can://virtual/0)")
    if parts.netloc == "udp_multicast":
        _check_multicast_group(url, channel)
        if port is not None and not 1 <= port <= 65535:
            raise LinkError(f"{url!r}: port must be 1..65535")
    elif port is not None:
        raise LinkError(f"{url!r}: port= is an option of udp_multicast only")
    return CanUrl(parts.netloc, channel, node, fd, bitrate, port)


def open_bus(spec: CanUrl) -> Any:
    import can

    kwargs: dict[str, Any] = {"interface": spec.interface, "channel": spec.channel,
                              "fd": spec.fd}
    if spec.bitrate is not None:
        kwargs["bitrate"] = spec.bitrate
    if spec.port is not None:
        kwargs["port"] = spec.port
    try:
        return can.Bus(**kwargs)
    except (can.CanError, OSError, ValueError, ImportError, RuntimeError) as exc:
        why = str(exc)
        if exc.__cause__ is not None and str(exc.__cause__) not in why:
            why += f": {exc.__cause__}"  # python-can puts the OS error in the cause
        if spec.interface == "udp_multicast" and "No such device" in why:
            why += (" (no route for multicast on this machine: sudo ip route add "
                    f"{spec.channel}/32 dev lo keeps the bus on this machine)")
        if spec.interface == "socketcan":
            why += (" (no SocketCAN here? it needs the can modules and the interface up: "
                    f"sudo ip link set {spec.channel} up type can bitrate 1000000)")
        raise LinkError(f"cannot open CAN bus {spec.interface}/{spec.channel}: {why}") from exc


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
