"""Sans-I/O framing: ``encode(msg) -> bytes`` and a streaming :class:`FrameDecoder`.

A decoded frame is ``ver u8 | type u8 | session u16 | seq u16 | payload | crc32c u32``
(little-endian, CRC over everything before it), COBS-encoded and ended by one 0x00.
Stdlib only: no clocks, no I/O.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

from firmware_proto.cobs import cobs_decode, cobs_encode, max_encoded_len
from firmware_proto.crc import crc32c
from firmware_proto.exceptions import FrameError, PayloadError
from firmware_proto.messages import FRAME_VERSION, MESSAGE_TYPES, Message

HEADER = struct.Struct("<BBHH")
_CRC = struct.Struct("<I")
#: message classes by type code (a dict lookup instead of constructing a ``MsgType``)
_CLASSES = {int(t): cls for t, cls in MESSAGE_TYPES.items()}
HEADER_SIZE = HEADER.size  # 6
CRC_SIZE = 4
MTU = 128  #: largest decoded frame (header + payload + CRC), bytes
MAX_PAYLOAD = MTU - HEADER_SIZE - CRC_SIZE  # 118
MAX_ENCODED = max_encoded_len(MTU) + 1  #: largest frame on the wire, delimiter included (131)


@dataclass(frozen=True, slots=True)
class Frame:
    """One decoded frame: the header fields and the typed message."""

    session: int
    seq: int
    msg: Message
    ver: int = FRAME_VERSION


def encode(msg: Message, session: int = 0, seq: int = 0) -> bytes:
    """One whole frame for ``msg``, COBS-encoded, the 0x00 delimiter included.

    Raises
    ------
    PayloadError
        If a field does not fit its wire layout.
    """
    payload = msg.pack()
    if len(payload) > MAX_PAYLOAD:
        raise PayloadError(f"{msg.TYPE.name}: payload {len(payload)} > {MAX_PAYLOAD} bytes")
    if not (0 <= session <= 0xFFFF and 0 <= seq <= 0xFFFF):
        raise PayloadError(f"session {session} / seq {seq} outside 0..65535")
    body = HEADER.pack(FRAME_VERSION, int(msg.TYPE), session, seq) + payload
    body += struct.pack("<I", crc32c(body))
    return cobs_encode(body) + b"\x00"


def decode_frame(block: bytes) -> Frame:
    """Decode one COBS block (without its delimiter) to a :class:`Frame`.

    Raises
    ------
    FrameError
        On bad COBS, a short or oversize frame, a bad CRC, another frame version or an
        unknown type.
    PayloadError
        If the CRC is good but the payload does not match its type's layout.
    """
    raw = cobs_decode(block)
    n = len(raw)
    if n < HEADER_SIZE + CRC_SIZE:
        raise FrameError(f"frame of {n} bytes is shorter than header + CRC")
    if n > MTU:
        raise FrameError(f"frame of {n} bytes exceeds the MTU of {MTU}", "oversize")
    (crc,) = _CRC.unpack_from(raw, n - CRC_SIZE)
    if crc32c(raw[:-CRC_SIZE]) != crc:
        raise FrameError("CRC mismatch", "crc")
    ver, typ, session, seq = HEADER.unpack_from(raw)
    if ver != FRAME_VERSION:
        raise FrameError(f"frame version {ver}, expected {FRAME_VERSION}", "version")
    cls = _CLASSES.get(typ)
    if cls is None:
        raise FrameError(f"unknown message type 0x{typ:02x}", "type")
    return Frame(session, seq, cls.unpack(raw[HEADER_SIZE:-CRC_SIZE]), ver)


@dataclass
class DecoderCounters:
    """What :class:`FrameDecoder` has seen; every dropped frame is counted once."""

    frames: int = 0  #: frames decoded and returned
    crc_errors: int = 0
    cobs_errors: int = 0  #: malformed COBS, or a frame too short to hold header + CRC
    unknown_types: int = 0
    bad_payloads: int = 0  #: CRC good but payload length or values wrong
    bad_versions: int = 0
    oversize: int = 0  #: more than MAX_ENCODED bytes without a delimiter
    seq_gaps: int = 0  #: frames missing between two consecutive good frames (same session)
    bytes_in: int = 0

    @property
    def dropped(self) -> int:
        return (self.crc_errors + self.cobs_errors + self.unknown_types + self.bad_payloads
                + self.bad_versions + self.oversize)


@dataclass
class FrameDecoder:
    """Streaming decoder: ``feed(data)`` returns the frames completed by ``data``.

    Garbage never raises: it is dropped, counted in :attr:`counters`, and the decoder
    resynchronises at the next 0x00 delimiter.
    """

    counters: DecoderCounters = field(default_factory=DecoderCounters)
    _buf: bytearray = field(default_factory=bytearray)
    _overflow: bool = False
    _last: tuple[int, int] | None = None  # (session, seq) of the last good frame

    def feed(self, data: bytes) -> list[Frame]:
        out: list[Frame] = []
        c = self.counters
        c.bytes_in += len(data)
        start = 0
        limit = MAX_ENCODED - 1
        while True:
            end = data.find(0, start)
            if end == -1:
                self._append(data[start:])
                return out
            if not self._buf and not self._overflow and end - start <= limit:
                # the common case, a whole block in ``data``: decoded from ``data`` itself,
                # as the buffered path below would (``_append`` then the same checks)
                if end > start:
                    frame = self._decode(data[start:end])
                    if frame is not None:
                        out.append(frame)
                start = end + 1
                continue
            self._append(data[start:end])
            start = end + 1
            if self._overflow:
                self._overflow = False
                self._buf.clear()
                continue
            if not self._buf:
                continue  # idle delimiters are legal padding
            block = bytes(self._buf)
            self._buf.clear()
            frame = self._decode(block)
            if frame is not None:
                out.append(frame)

    def _append(self, chunk: bytes) -> None:
        if self._overflow or not chunk:
            return
        self._buf += chunk
        if len(self._buf) > MAX_ENCODED - 1:
            self.counters.oversize += 1
            self._overflow = True
            self._buf.clear()

    def _decode(self, block: bytes) -> Frame | None:
        c = self.counters
        try:
            frame = decode_frame(block)
        except PayloadError:
            c.bad_payloads += 1
            return None
        except FrameError as exc:
            kind = exc.kind
            if kind == "crc":
                c.crc_errors += 1
            elif kind == "type":
                c.unknown_types += 1
            elif kind == "version":
                c.bad_versions += 1
            elif kind == "oversize":
                c.oversize += 1
            else:
                c.cobs_errors += 1
            return None
        c.frames += 1
        if self._last is not None and self._last[0] == frame.session:
            gap = (frame.seq - self._last[1] - 1) & 0xFFFF
            if 0 < gap < 0x8000:
                c.seq_gaps += gap
        self._last = (frame.session, frame.seq)
        return frame

    @property
    def between_frames(self) -> bool:
        """No partial frame is buffered: what is fed next is decoded as by a new decoder."""
        return not self._buf and not self._overflow

    def reset(self) -> None:
        """Forget a partial frame (e.g. after reopening the port); counters are kept."""
        self._buf.clear()
        self._overflow = False
        self._last = None
