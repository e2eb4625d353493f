"""The one place where raw link bytes become typed messages (``/link/rx``, ``/link/tx``).

Everything in :mod:`replay` that looks at the bytes that were on the wire goes through
:func:`rx_states` and :func:`tx_cmds`.  A protocol 1.1 session streams STATE_COMPACT
samples, which only say which of the host's CMDs is driven (``cmd_seq`` and a digest):
:func:`rx_states` expands them as the host did, with a
:class:`~firmware_proto.expander.StateExpander` fed with both streams in the order the
bytes were read and written (every raw chunk is logged at its own read or write time), so
the STATEs it yields are the ones the loop saw.

It also encodes the other way (:func:`encode_states`, :func:`encode_cmd`), for sessions
written from traces (``fourphase check``'s shrunk failures).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass

from firmware_proto import DecoderCounters, FrameDecoder, encode
from firmware_proto.codec import Frame
from firmware_proto.expander import ExpanderCounters, StateExpander
from firmware_proto.messages import Cmd, Message, State

__all__ = ["WireCmd", "WireState", "decode_tx", "encode_cmd", "encode_states", "rx_states",
           "tx_cmds"]


@dataclass(frozen=True, slots=True)
class WireState:
    """One STATE frame decoded from ``/link/rx``: its header session and the sample."""

    session: int
    state: State
    log_ns: int  #: log time of the chunk whose bytes completed the frame


@dataclass(frozen=True, slots=True)
class WireCmd:
    """One CMD frame decoded from ``/link/tx``: its header session and seq and the command."""

    session: int
    seq: int
    cmd: Cmd
    log_ns: int


def rx_states(chunks: Iterable[tuple[int, bytes]], restarts: Iterable[int] = (),
              counters: list[DecoderCounters] | None = None, *,
              tx: Iterable[tuple[int, bytes]] = (),
              expanders: list[ExpanderCounters] | None = None,
              tx_decoded: Sequence[list[Frame]] | None = None) -> Iterator[WireState]:
    """The STATE frames in the device's byte stream, in the order they were received, with
    every compact sample expanded (or left out, as the host left it out).

    Parameters
    ----------
    chunks
        ``(log_ns, bytes)`` of ``/link/rx`` (chunks as read, each at its read time).
    restarts
        Log times at which the host opened a new link (a new decoder and expander): every
        chunk recorded after one of them is decoded afresh, as the runner did.
    counters
        If given, the decoder counters of each link are appended to it (what was dropped).
    tx
        ``(log_ns, bytes)`` of ``/link/tx`` (each frame at its write time): the CMDs and
        CONFIGs compact samples refer to.  A session of full STATEs needs none.
    expanders
        If given, the expander counters of each link are appended to it.
    tx_decoded
        :func:`decode_tx` of ``tx``, if it is not ``None``: the frames of each chunk,
        decoded once for this and :func:`tx_cmds` instead of once each.
    """
    marks = sorted(restarts)
    k = 0
    dec = FrameDecoder()
    exp = StateExpander()
    # both streams in the order they happened: a write before a read at the same ns
    stream = sorted([(t, 0, i, d) for i, (t, d) in enumerate(tx)]
                    + [(t, 1, i, d) for i, (t, d) in enumerate(chunks)])
    for log_ns, is_rx, i, data in stream:
        if k < len(marks) and log_ns > marks[k]:
            while k < len(marks) and log_ns > marks[k]:
                k += 1
            if counters is not None:
                counters.append(dec.counters)
            if expanders is not None:
                expanders.append(exp.counters)
            dec, exp = FrameDecoder(), StateExpander()
        if not is_rx:
            if tx_decoded is None:
                exp.feed_tx(data)
            else:
                for f in tx_decoded[i]:
                    exp.sent(f)
            continue
        for frame in exp.expand(dec.feed(data)):
            if type(frame.msg) is State:
                yield WireState(frame.session, frame.msg, log_ns)
    if counters is not None:
        counters.append(dec.counters)
    if expanders is not None:
        expanders.append(exp.counters)


def decode_tx(chunks: Iterable[tuple[int, bytes]]) -> list[list[Frame]] | None:
    """The frames of each ``/link/tx`` chunk, or ``None`` if a chunk ends inside a frame.

    The link writes one whole frame per chunk, so no decoder carries bytes from one chunk
    to the next: the frames of a chunk are then the same whatever decoder reads it (one
    for the whole session as in :func:`tx_cmds`, or a new one at each link restart as the
    expander of :func:`rx_states` has), and one decoding serves both.  Otherwise the
    callers decode as before, each with its own decoders.
    """
    dec = FrameDecoder()
    out = []
    for _, data in chunks:
        out.append(dec.feed(data))
        if not dec.between_frames:
            return None
    return out


def tx_cmds(frames: Iterable[tuple[int, bytes]],
            requests: list[tuple[int, str, int]] | None = None,
            decoded: Sequence[list[Frame]] | None = None) -> Iterator[WireCmd]:
    """The CMD frames the host wrote (``/link/tx``: one whole frame per message).

    If ``requests`` is given, ``(log_ns, type name, header session)`` of every other
    frame (HELLO, ARM, ...) is appended to it.  ``decoded`` is :func:`decode_tx` of
    ``frames`` if it was not ``None``.
    """
    dec = FrameDecoder()
    for i, (log_ns, data) in enumerate(frames):
        for frame in (dec.feed(data) if decoded is None else decoded[i]):
            if type(frame.msg) is Cmd:
                yield WireCmd(frame.session, frame.seq, frame.msg, log_ns)
            elif requests is not None:
                requests.append((log_ns, frame.msg.TYPE.name, frame.session))


def encode_states(states: Iterable[State], session: int, first_seq: int = 0) -> tuple[bytes, int]:
    """The device's frames for ``states`` (one chunk) and the next header seq."""
    out = bytearray()
    seq = first_seq
    for st in states:
        out += encode(st, session, seq & 0xFFFF)
        seq += 1
    return bytes(out), seq


def encode_cmd(cmd: Message, session: int, seq: int) -> bytes:
    """The host's frame for ``cmd`` (a CMD, HELLO, ARM, ...) as the link writes it (a
    leading delimiter)."""
    return b"\x00" + encode(cmd, session, seq & 0xFFFF)
