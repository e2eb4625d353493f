"""Check a session's recorded inputs against the raw bytes that were on the wire.

``/state`` is what the re-run is fed; ``/link/rx`` is what the device sent, chunk by chunk
as the host read it.  :func:`verify_wire` decodes the device's byte stream (through
:mod:`replay.wire`, the one place that knows the wire format), keeps the STATEs of the
session's own connections, and compares them one by one, in order, with ``/state``; it
does the same for ``/cmd`` against the frames on ``/link/tx``.  The first difference of
each channel is a :class:`~replay.divergence.Divergence` of kind ``input`` naming the
message, the field and both values.  A session without raw bytes (``fourphase sim``) is
reported as not verifiable, not as wrong.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

from firmware_proto import DecoderCounters
from firmware_proto.codec import Frame
from firmware_proto.expander import ExpanderCounters
from gateway.schemas import JsonEncoder, cmd_to_json, state_to_json
from replay.divergence import Divergence, first_difference
from replay.reader import Session
from replay.wire import WireCmd, WireState, decode_tx, rx_states, tx_cmds

__all__ = ["WireReport", "verify_wire"]


@dataclass
class WireReport:
    """What the wire check found."""

    states_checked: int = 0
    cmds_checked: int = 0
    divergences: list[Divergence] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    rx_dropped: int = 0  #: frames the host's decoders dropped (corrupt, foreign bytes)

    @property
    def verified(self) -> bool:
        return self.states_checked > 0 and not self.divergences


def _sessions(session: Session) -> tuple[list[int], list[int]]:
    """Session ids of the recorded connections, and the log times they started at."""
    ids: list[int] = []
    starts: list[int] = []
    for t, e in session.events():
        if e.get("kind") == "segment":
            data = e.get("data") or {}
            sid = data.get("session") if isinstance(data, dict) else None
            if isinstance(sid, int):
                ids.append(sid)
                starts.append(t)
    return ids, starts


def _loads(data: bytes) -> Any:
    try:
        return json.loads(data)
    except ValueError:
        return "<not JSON>"


def verify_wire(session: Session, *, stop_at_first: bool = True) -> WireReport:
    """Compare ``/state`` with ``/link/rx`` and ``/cmd`` with ``/link/tx`` (of a damaged
    session: up to its first gap, see :meth:`~replay.reader.Session.before_gap`)."""
    session = session.before_gap()
    rep = WireReport()
    ids, starts = _sessions(session)
    tx = decode_tx(session.raw.get("/link/tx", [])) if ids else None
    if not ids and (session.count("/link/rx") or session.count("/link/tx")):
        rep.notes.append("no segment events (session ids) recorded: the STATEs and CMDs on "
                         "the wire cannot be told from another session's")
    if not session.count("/link/rx"):
        rep.notes.append("no raw bytes recorded (/link/rx): the recorded STATEs cannot be "
                         "checked against the wire")
    elif ids:
        _check_states(session, ids, starts, rep, stop_at_first, tx)
    if session.count("/link/tx") and ids:
        requests: list[tuple[int, str, int]] = []
        _check_cmds(session, set(ids), rep, stop_at_first, requests, tx)
        _check_requests(session, ids, rep, requests)
    elif session.count("/cmd") and not session.count("/link/tx"):
        rep.notes.append("no raw bytes recorded (/link/tx): the recorded commands cannot be "
                         "checked against the wire")
    return rep


def _check_states(session: Session, ids: list[int], starts: list[int], rep: WireReport,
                  stop_at_first: bool, tx: list[list[Frame]] | None) -> None:
    own = set(ids)
    counters: list[DecoderCounters] = []
    expanders: list[ExpanderCounters] = []
    opened = [t for t, e in session.events() if e.get("kind") == "link_open"]
    restarts = opened if opened else starts[1:]  # (sessions before link_open events)
    wire: list[WireState] = [w for w in rx_states(session.raw["/link/rx"], restarts,
                                                  counters, tx=session.raw.get("/link/tx", []),
                                                  expanders=expanders, tx_decoded=tx)
                             if w.session in own]
    rep.rx_dropped = sum(c.dropped for c in counters)
    if not session.count("/link/tx") and any(e.dropped for e in expanders):
        # compact samples name the host's CMDs: without /link/tx they cannot be expanded
        rep.notes.append("the compact STATEs on /link/rx refer to the CMDs on /link/tx, "
                         "which is not recorded: the recorded STATEs cannot be checked "
                         "against the wire")
        return
    records = session.raw.get("/state", [])
    enc = JsonEncoder()
    wi = 0
    for i, (log_ns, data) in enumerate(records):
        d = None
        if wi >= len(wire) and session.truncated:
            rep.notes.append(f"{len(records) - i} /state messages after the last STATE on "
                             f"/link/rx: cut off by {session.cut_by}")
            return
        if wi >= len(wire):
            rep.divergences.append(Divergence(
                "input", i, None, "/state", "(whole)", "recorded", "not on the wire", log_ns,
                f"{len(records) - i} /state messages after the last STATE on /link/rx"))
            return
        w = wire[wi].state
        # the fast path: the bytes the runner's encoder makes of the wire's STATE
        answered = b'"answered":true' in data
        seg_at = data.rfind(b'"segment":')
        segment = int(data[seg_at + 10:-1]) if seg_at > 0 and data.endswith(b"}") else 0
        try:
            exact = enc.state(w, answered, segment) == data
        except (ValueError, IndexError):
            exact = False
        if not exact:
            d = _loads(data)
            if not isinstance(d, dict):
                rep.divergences.append(Divergence("input", i, w.sample_seq, "/state",
                                                  "(whole)", d, "a STATE", log_ns))
                if stop_at_first:
                    return
                wi += 1
                continue
            expect = state_to_json(w, bool(d.get("answered", True)), d.get("segment"))
            if "segment" not in d:
                expect.pop("segment", None)
            diff = first_difference(d, expect)
            if diff is not None:
                rep.divergences.append(Divergence("input", i, w.sample_seq, "/state",
                                                  diff[0], diff[1], diff[2], log_ns))
                if stop_at_first:
                    return
        rep.states_checked += 1
        wi += 1
    if wi < len(wire) and session.truncated:
        rep.notes.append(f"{len(wire) - wi} STATEs on /link/rx after the last /state: cut off "
                         f"by {session.cut_by}")
    elif wi < len(wire):
        w2 = wire[wi]
        rep.divergences.append(Divergence(
            "input", len(records), w2.state.sample_seq, "/state", "(whole)",
            "not recorded", "on the wire", w2.log_ns,
            f"{len(wire) - wi} STATEs of this session on /link/rx are not on /state"))


def _check_requests(session: Session, ids: list[int], rep: WireReport,
                    requests: list[tuple[int, str, int]]) -> None:
    """Each recorded connection (``segment`` event) had its HELLO on the wire, and every
    ``armed`` event its ARM (the loop core's ``new_segment`` and ``hold`` are inputs too)."""
    hellos: list[int] = []
    arms = 0
    for _, name, sid in requests:
        if name == "HELLO":
            hellos.append(sid)
        elif name == "ARM":
            arms += 1
    it = iter(hellos)
    for k, sid in enumerate(ids):
        if not any(h == sid for h in it):
            t = _segment_times(session)[k]
            rep.divergences.append(Divergence(
                "input", k, None, "/events", "segment.session", sid, "no HELLO on /link/tx",
                t, "a segment whose session was never opened on the wire"))
            return
    armed = [t for t, e in session.events() if e.get("kind") == "armed"]
    if arms < len(armed) and not session.truncated:
        rep.divergences.append(Divergence(
            "input", arms, None, "/events", "armed", len(armed), f"{arms} ARM frames",
            armed[arms], "an armed event without its ARM frame on /link/tx"))


def _segment_times(session: Session) -> list[int]:
    return [t for t, e in session.events() if e.get("kind") == "segment"]


def _check_cmds(session: Session, own: set[int], rep: WireReport, stop_at_first: bool,
                requests: list[tuple[int, str, int]], tx: list[list[Frame]] | None) -> None:
    wire: list[WireCmd] = [w for w in tx_cmds(session.raw["/link/tx"], requests, tx)
                           if w.session in own]
    records = session.raw.get("/cmd", [])
    enc = JsonEncoder()
    for i, (log_ns, data) in enumerate(records):
        if i >= len(wire) and session.truncated:
            rep.notes.append(f"{len(records) - i} /cmd messages after the last CMD on "
                             f"/link/tx: cut off by {session.cut_by}")
            return
        if i >= len(wire):
            rep.divergences.append(Divergence(
                "input", i, None, "/cmd", "(whole)", "recorded", "not on the wire", log_ns,
                f"{len(records) - i} /cmd messages after the last CMD on /link/tx"))
            return
        w = wire[i]
        seg_at = data.rfind(b'"segment":')
        segment = int(data[seg_at + 10:-1]) if seg_at > 0 and data.endswith(b"}") else 0
        if enc.cmd(w.seq, w.cmd.answers, w.cmd.valves, segment) != data:
            d = _loads(data)
            expect = cmd_to_json(w.cmd, w.seq, d.get("segment") if isinstance(d, dict)
                                 else None)
            diff = first_difference(d, expect) if isinstance(d, dict) else ("(whole)", d,
                                                                             expect)
            if diff is not None:
                rep.divergences.append(Divergence("input", i, w.cmd.answers, "/cmd", diff[0],
                                                  diff[1], diff[2], log_ns))
                if stop_at_first:
                    return
        rep.cmds_checked += 1
    if len(wire) > len(records) and session.truncated:
        rep.notes.append(f"{len(wire) - len(records)} CMDs on /link/tx after the last /cmd: "
                         f"cut off by {session.cut_by}")
    elif wire and not records:  # the channel is missing, as in the re-run's "not recorded"
        rep.notes.append(f"no /cmd recorded: the {len(wire)} CMDs on /link/tx are not "
                         "compared")
    elif len(wire) > len(records):
        w2 = wire[len(records)]
        rep.divergences.append(Divergence(
            "input", len(records), w2.cmd.answers, "/cmd", "(whole)", "not recorded",
            "on the wire", w2.log_ns,
            f"{len(wire) - len(records)} CMDs on /link/tx are not on /cmd"))
