"""The host side of STATE_COMPACT: turn compact samples back into full :class:`State`s.

A protocol 1.1 device sends most samples as STATE_COMPACT (spec.md 4): the low 24 bits
of ``t_us``, the low 8 bits of ``sample_seq``, the A/D packed in 10 bits, and instead of
the applied valve block the ``cmd_seq`` of the CMD whose outputs are driven (or a bit
saying they are the safe outputs) with a 16-bit digest of them.  :class:`StateExpander`
rebuilds the full ``State`` from what the host itself sent (its CMDs by header seq, its
CONFIGs' safe modes once acknowledged) and from the last full STATE, and checks the
digest.  Everything downstream (controller, recorder, replay) keeps seeing ``State``.

A compact sample it cannot vouch for is never turned into a ``State``: it is dropped
and counted in :class:`ExpanderCounters` (``unanchored``, ``unknown_cmd``,
``digest_mismatch``), and :meth:`StateExpander.take_request` says when to ask the
device for a full STATE (GET_STATE) to start again from.  A compact sample of no session
the host knows (before its CAPS, or of another session: what an earlier host's session
left in the port) is not the host's to vouch for: it is counted as ``foreign``.

Sans-I/O and stdlib only: live, :class:`gateway.link.SerialLink` calls :meth:`~StateExpander.
sent` for every frame it sends and :meth:`~StateExpander.expand` on what it receives;
offline, :meth:`~StateExpander.feed_tx` and :meth:`~StateExpander.feed_rx` take the raw
``/link/tx`` and ``/link/rx`` bytes of a recorded session in the order they were logged.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field

from firmware_proto.codec import Frame, FrameDecoder
from firmware_proto.fields import Valve, ValveMode, safe_valves, valve_digest
from firmware_proto.messages import (
    CMD_AGE_UNKNOWN,
    Ack,
    Caps,
    Cmd,
    Config,
    DeviceState,
    MsgType,
    State,
    StateCompact,
)

#: A compact sample is expanded only if at most this many device frames were sent since
#: the sample it counts from (so ``sample_seq`` and ``t_us`` unwrap exactly; spec.md 4).
MAX_FRAME_GAP = 128
#: After a GET_STATE, wait this many compact samples for the full one before asking again.
REQUEST_PATIENCE = 32


@dataclass
class ExpanderCounters:
    """What :class:`StateExpander` did with the samples it received."""

    full: int = 0  #: full STATEs passed through (they need no expansion)
    expanded: int = 0  #: compact STATEs turned into verified States
    unanchored: int = 0  #: dropped: no full STATE of this session to count from, or a gap
    unknown_cmd: int = 0  #: dropped: ``cmd_seq`` (or its time) is none the host can vouch for
    digest_mismatch: int = 0  #: dropped: the outputs the host expected are not those driven
    requests: int = 0  #: times a full STATE was asked for (GET_STATE)
    foreign: int = 0  #: not expanded: of no session this host knows (before its CAPS)

    @property
    def dropped(self) -> int:
        """Compact samples of the host's session not turned into a State (each counted
        once; ``foreign`` ones are not the host's and not in this sum)."""
        return self.unanchored + self.unknown_cmd + self.digest_mismatch


@dataclass(frozen=True, slots=True)
class _Anchor:
    session: int
    frame_seq: int  #: header seq of the device frame that carried the sample
    sample_seq: int
    t_us: int


_DEFAULT_SAFE = safe_valves(tuple(ValveMode.LOCK for _ in range(16)))
_DIGESTS: dict[int, tuple[tuple[Valve, ...], int]] = {}


def _digest(valves: tuple[Valve, ...]) -> int:
    """:func:`valve_digest`, remembered by the tuple's identity (decoded valve blocks are
    interned, so the same outputs are the same tuple; the tuple is kept alive with it)."""
    hit = _DIGESTS.get(id(valves))
    if hit is not None and hit[0] is valves:
        return hit[1]
    digest = valve_digest(valves)
    if len(_DIGESTS) >= 4096:
        _DIGESTS.clear()
    _DIGESTS[id(valves)] = (valves, digest)
    return digest


@dataclass
class StateExpander:
    """Expands STATE_COMPACT frames into ``State`` frames (see the module docstring).

    ``history`` bounds how many of the host's CMDs are remembered (by header seq).
    """

    history: int = 1024
    counters: ExpanderCounters = field(default_factory=ExpanderCounters)
    #: the host's CMDs by header seq: their outputs (digests are computed when asked for)
    _cmds: OrderedDict[int, tuple[Valve, ...]] = field(default_factory=OrderedDict)
    _configs: OrderedDict[int, tuple[Valve, ...]] = field(default_factory=OrderedDict)
    _safe: tuple[tuple[Valve, ...], int] = (_DEFAULT_SAFE, valve_digest(_DEFAULT_SAFE))
    _anchor: _Anchor | None = None
    _session: int | None = None  # from CAPS, or from a full STATE if no CAPS came first
    _cmd_time: tuple[int, int] | None = None  # (cmd_seq, cmd_t_us) last seen exactly
    _want_full: bool = False
    _since_request: int | None = None
    _tx: FrameDecoder = field(default_factory=FrameDecoder)
    _rx: FrameDecoder = field(default_factory=FrameDecoder)

    # ------------------------------------------------------------------ host to device
    def sent(self, frame: Frame) -> None:
        """A frame the host sent (its CMDs and CONFIGs are what compact samples refer to)."""
        msg = frame.msg
        if isinstance(msg, Cmd):
            self._cmds[frame.seq] = msg.valves
            self._cmds.move_to_end(frame.seq)
            while len(self._cmds) > self.history:
                self._cmds.popitem(last=False)
        elif isinstance(msg, Config):
            self._configs[frame.seq] = safe_valves(msg.safe_modes)
            while len(self._configs) > 16:
                self._configs.popitem(last=False)

    # ------------------------------------------------------------------ device to host
    def expand(self, frames: list[Frame]) -> list[Frame]:
        """The received ``frames`` with every compact sample replaced by its ``State``
        (or left out, and counted, if it cannot be verified); other frames unchanged."""
        out: list[Frame] = []
        for f in frames:
            msg = f.msg
            if isinstance(msg, StateCompact):
                state = self._expand(f, msg)
                if state is not None:
                    out.append(Frame(f.session, f.seq, state, f.ver))
                continue
            if isinstance(msg, State):
                self._full(f, msg)
            elif isinstance(msg, Caps):
                self._new_session()
                self._session = f.session
            elif isinstance(msg, Ack) and msg.ref_type == MsgType.CONFIG:
                safe = self._configs.pop(msg.ref_seq, None)
                if safe is not None and msg.status == 0:
                    self._safe = (safe, valve_digest(safe))
            out.append(f)
        return out

    def take_request(self) -> bool:
        """True (once) when the host should send GET_STATE: a sample was dropped and no
        full STATE has come since (asked again after ``REQUEST_PATIENCE`` samples)."""
        if not self._want_full or self._since_request is not None:
            return False
        self._since_request = 0
        self.counters.requests += 1
        return True

    # ------------------------------------------------------------------ offline
    def feed_tx(self, data: bytes) -> None:
        """Raw bytes the host sent (a recorded ``/link/tx`` chunk)."""
        for f in self._tx.feed(data):
            self.sent(f)

    def feed_rx(self, data: bytes) -> list[Frame]:
        """Raw bytes the host received (a recorded ``/link/rx`` chunk): the frames in it,
        compact samples expanded."""
        return self.expand(self._rx.feed(data))

    # ------------------------------------------------------------------ internals
    def _new_session(self) -> None:
        self._cmds.clear()
        self._configs.clear()
        self._safe = (_DEFAULT_SAFE, valve_digest(_DEFAULT_SAFE))
        self._anchor = None
        self._cmd_time = (0, 0)  # a new session has applied no CMD yet
        self._want_full = False
        self._since_request = None

    def _full(self, f: Frame, st: State) -> None:
        if self._session is None:  # (a recording that starts after its CAPS)
            self._session = f.session
        elif f.session != self._session:
            return  # another session's: passed on as it is, no anchor of ours
        self.counters.full += 1
        self._anchor = _Anchor(f.session, f.seq, st.sample_seq, st.t_us)
        self._cmd_time = (st.cmd_seq, st.cmd_t_us)
        if st.state in (DeviceState.SAFE, DeviceState.CONFIGURED):
            # there the applied outputs are the safe outputs by definition (spec.md 4)
            self._safe = (st.applied, _digest(st.applied))
        self._want_full = False
        self._since_request = None

    def _drop(self, counter: str) -> None:
        setattr(self.counters, counter, getattr(self.counters, counter) + 1)
        self._want_full = True

    def _expand(self, f: Frame, c: StateCompact) -> State | None:
        if f.session != self._session:
            self.counters.foreign += 1
            return None
        if self._since_request is not None:
            self._since_request += 1
            if self._since_request > REQUEST_PATIENCE:
                self._since_request = None  # the request (or its answer) was lost: ask again
        a = self._anchor
        gap = (f.seq - a.frame_seq) & 0xFFFF if a is not None else 0
        if a is None or a.session != f.session or not 0 < gap <= MAX_FRAME_GAP:
            self._drop("unanchored")
            return None
        advance = ((c.seq8 - a.sample_seq - 1) & 0xFF) + 1
        if advance > gap:  # more samples than frames since the anchor: not this stream
            self._drop("unanchored")
            return None
        sample_seq = a.sample_seq + advance
        t_us = a.t_us + ((c.t_us24 - a.t_us) & 0xFFFFFF)
        self._anchor = _Anchor(f.session, f.seq, sample_seq, t_us)
        if c.cmd_age_us < CMD_AGE_UNKNOWN and c.cmd_age_us <= t_us:
            cmd_t_us = t_us - c.cmd_age_us
        elif self._cmd_time is not None and self._cmd_time[0] == c.cmd_seq:
            cmd_t_us = self._cmd_time[1]
        else:
            self._drop("unknown_cmd")
            return None
        if c.safe_outputs:
            applied, digest = self._safe
        else:
            known = self._cmds.get(c.cmd_seq)
            if known is None:
                self._drop("unknown_cmd")
                return None
            applied, digest = known, _digest(known)
        if digest != c.digest:
            self._drop("digest_mismatch")
            return None
        self._cmd_time = (c.cmd_seq, cmd_t_us)
        self.counters.expanded += 1
        return State(t_us, sample_seq, c.adc, c.di, c.cmd_seq, cmd_t_us, applied, c.state,
                     c.flags)
