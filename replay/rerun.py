"""The faithful replay: re-run a session's decision logic and controller and compare everything.

The recorded inputs (``/state`` batches and the marks of ``/events``: segment starts at the
exact recorded ns, arming, the operator's Stand and Walk) are fed to a fresh
:class:`~gateway.loop_core.LoopCore` driving a fresh controller configured as recorded
(:mod:`replay.engine`).  Every output is compared with the recording:

- the runner's decisions: which STATE of each batch was answered, ``/timing``'s
  ``ctrl_seq``, ``skipped``, ``degraded`` and ``stand``, the degrade / resume / device-SAFE
  events, link loss at each ``link_lost`` event, and ``/summary``'s counts;
- ``/cmd`` (the command sent) and ``/observation``.

The recorded inputs themselves are checked against the raw bytes that were on the wire by
:mod:`replay.verify` — in a second process when ``jobs`` is 2, while this one re-runs.
The first divergence of each kind is kept (:class:`~replay.divergence.Divergence`); the
earliest one decides the exit code.
"""

from __future__ import annotations

import contextlib
import gc
import json
import multiprocessing
from collections.abc import Callable
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

from gateway.schemas import JsonEncoder, valves_to_json
from replay.divergence import KINDS, Divergence, first_difference
from replay.engine import REAL, System, TraceRun, iter_run
from replay.exceptions import ReplayMismatchError, SessionContentError
from replay.reader import Session, load_session
from replay.trace import (
    LINK_LOST,
    Batch,
    RecordedBatch,
    RunConfig,
    Trace,
    trace_from_session,
)
from replay.verify import WireReport, verify_wire

__all__ = ["ReplayReport", "replay_file", "rerun", "state_from_json"]

from replay.trace import state_from_json


@dataclass
class ReplayReport:
    """What a faithful replay found."""

    steps: int = 0  #: controller steps re-run (answered samples)
    batches: int = 0
    recorded_steps: int = 0  #: answered samples in the recording (``/cmd``)
    divergences: dict[str, Divergence] = field(default_factory=dict)  #: first of each kind
    counts: dict[str, int] = field(default_factory=lambda: dict.fromkeys(KINDS, 0))
    wire: WireReport | None = None
    notes: list[str] = field(default_factory=list)
    compared: dict[str, bool] = field(default_factory=dict)  #: channel -> was compared
    unusable: SessionContentError | None = None  #: a message that stopped the replay
    #: how far a truncated or damaged session was re-run ("up to the gap at log time …")
    partial: str = ""
    run: TraceRun | None = None

    @property
    def first(self) -> Divergence | None:
        """The earliest divergence (by log time, then by kind)."""
        if not self.divergences:
            return None
        return min(self.divergences.values(), key=lambda d: (d.log_ns, KINDS.index(d.kind)))

    @property
    def exact(self) -> bool:
        return not self.divergences and self.steps > 0 and self.unusable is None

    @property
    def first_mismatch(self) -> int | None:
        f = self.first
        return None if f is None else f.step

    def add(self, d: Divergence) -> None:
        self.counts[d.kind] += 1
        if d.kind not in self.divergences:
            self.divergences[d.kind] = d


#: batches between two progress calls of :func:`rerun` (a power of two)
PROGRESS_EVERY = 4096


def _seq_of(data: bytes) -> int | None:
    """``seq`` of a ``/cmd`` record written by the runner's encoder (it comes first)."""
    if data.startswith(b'{"seq":'):
        end = data.find(b",", 7)
        if end > 7:
            try:
                return int(data[7:end])
            except ValueError:
                return None
    return None


def _timing_ok(data: bytes, ctrl_seq: int | None, seg: int, skipped: int, degraded: bool,
               standing: bool) -> bool:
    """The runner's ``/timing`` record says these decisions (its encoder's exact text)."""
    return (f'"ctrl_seq":{ctrl_seq},"segment":{seg},'.encode() in data
            and (f'"skipped":{skipped},"degraded":{"true" if degraded else "false"},'
                 f'"stand":{"true" if standing else "false"},').encode() in data)


def observation_bytes(obs: Any, enc: JsonEncoder) -> bytes:
    """The runner's encoding of an observation (``JsonEncoder.observation``), made faster
    for the fields whose JSON is plain (ints, None, the IW/NIW names)."""
    legs = getattr(obs, "legs", None)
    st, act, rew = (getattr(obs, "learner_state", 0), getattr(obs, "learner_action", 0),
                    getattr(obs, "learner_reward", 0))
    if (legs is None or not hasattr(obs, "pss") or st not in (None, "IW", "NIW")
            or type(act) not in (int, type(None)) or type(rew) not in (int, type(None))
            or type(obs.tick) is not int or type(obs.wci_ms) is not int):
        return enc.observation(obs)
    leg_text = ",".join([enc._leg(leg) for leg in legs])
    q = "null" if obs.q is None else json.dumps([list(r) for r in obs.q], separators=(",", ":"))
    state = "null" if st is None else f'"{st}"'
    return (f'{{"tick":{obs.tick},"sample_seq":{obs.sample_seq},"legs":[{leg_text}],'
            f'"cpp_fired":{"true" if obs.cpp_fired else "false"},"pss":"{obs.pss}",'
            f'"wci_ms":{obs.wci_ms},"learner_state":{state},'
            f'"learner_action":{"null" if act is None else act},'
            f'"learner_reward":{"null" if rew is None else rew},"q":{q}}}').encode()


class _NotJson(Exception):
    def __init__(self, channel: str, index: int, log_ns: int) -> None:
        super().__init__(channel)
        self.channel, self.index, self.log_ns = channel, index, log_ns


def _loads(data: bytes, channel: str = "", index: int = -1, log_ns: int = 0) -> Any:
    try:
        return json.loads(data)
    except ValueError:
        raise _NotJson(channel, index, log_ns) from None


class _Outputs:
    """The recorded outputs, aligned with the answered steps."""

    def __init__(self, session: Session, rep: ReplayReport) -> None:
        self.cmd = session.raw.get("/cmd", [])
        self.obs = session.raw.get("/observation", [])
        self.timing = session.raw.get("/timing", [])
        rep.compared = {"/cmd": bool(self.cmd), "/observation": bool(self.obs),
                        "/timing": bool(self.timing)}
        self.cmd_has_segment = bool(self.cmd) and b'"segment":' in self.cmd[0][1]


def rerun(session: Session, *, strict: bool = False, system: System = REAL,
          config: RunConfig | None = None, trace: Trace | None = None,
          recorded: list[RecordedBatch] | None = None, keep_run: bool = False,
          all_divergences: bool = False,
          progress: Callable[[int, int], None] | None = None) -> ReplayReport:
    """Re-run ``session`` and compare every output; inputs are checked by :func:`replay_file`.

    ``progress(done, total)`` is called every :data:`PROGRESS_EVERY` batches and at the end
    (batches re-run, batches in all).  With ``strict`` the first divergence raises
    :class:`ReplayMismatchError`.  A message
    that cannot be used stops the re-run where it is (:attr:`ReplayReport.unusable`).
    A damaged session is re-run up to its first gap, as a truncated one (the controller's
    state after missing inputs is unknown); a note says what was left out.
    """
    rep = ReplayReport()
    if session.gaps and (trace is None or recorded is None):
        rep.notes.append(_gap_note(session))
        session = session.before_gap()
    try:
        if trace is None or recorded is None:
            trace, recorded = trace_from_session(session, config)
    except SessionContentError as exc:
        rep.unusable = exc
        return rep
    rep.notes.extend(trace.config.notes)
    if session.truncated and recorded:
        # the last batch may have been cut by the truncation: the re-run stops before it
        last = max(i for i, it in enumerate(trace.items) if isinstance(it, Batch))
        trace = Trace(trace.items[:last], trace.config)
        recorded = recorded[:-1]
        rep.notes.append(f"the last batch before {session.cut_by} is not re-run (it may be "
                         "incomplete)")
    if session.truncated:
        last_ns = max((v[-1][0] for v in session.raw.values() if v), default=0)
        rep.partial = f"up to {session.cut_by} (log time {last_ns / 1e9:.3f} s)"
    out = _Outputs(session, rep)
    rep.recorded_steps = len(out.cmd)
    enc = JsonEncoder()
    run = TraceRun(trace, system)
    k = 0  # answered steps so far
    n_cmd, n_obs, n_tim = len(out.cmd), len(out.obs), len(out.timing)
    cmd_seg = out.cmd_has_segment
    add = rep.add
    seen = rep.divergences

    def wanted(kind: str) -> bool:
        return all_divergences or kind not in seen

    n_batches = len(recorded)
    try:
        for step in iter_run(trace, system, run=run):
            if progress is not None and not step.index & (PROGRESS_EVERY - 1):
                progress(step.index, n_batches)
            rb = recorded[step.index]
            d = step.decision
            b = step.batch
            t = b.rx_ns
            rec_ans = rb.answered
            ans = d.answer
            if rec_ans is None:
                if ans is not None and wanted("decision"):
                    add(Divergence("decision", k, ans.sample_seq, "/state", "answered",
                                   None, ans.sample_seq, t,
                                   "the re-run answered a batch the recording did not"))
            elif (ans is None or ans is not b.states[rec_ans]) and wanted("decision"):
                add(Divergence("decision", k, b.states[rec_ans].sample_seq, "/state",
                               "answered", b.states[rec_ans].sample_seq,
                               None if ans is None else ans.sample_seq, t))
            if rb.events or d.events:
                got = [kind for _, kind, _ in d.events]
                if got != rb.events and wanted("decision"):
                    add(Divergence("decision", k, None if ans is None else ans.sample_seq,
                                   "/events", "kind", rb.events, got, t))
            if ans is None or d.valves is None or d.result is None:
                continue
            seg = step.segment
            if k < n_tim and wanted("decision") and not _timing_ok(
                    out.timing[k][1], d.ctrl_seq, seg, len(d.skipped), d.degraded, d.standing):
                tm = _loads(out.timing[k][1], "/timing", k, out.timing[k][0])
                if isinstance(tm, dict):
                    for name, value in (("ctrl_seq", d.ctrl_seq), ("skipped", len(d.skipped)),
                                        ("degraded", d.degraded), ("stand", d.standing)):
                        if name in tm and tm[name] != value:
                            add(Divergence("decision", k, ans.sample_seq, "/timing", name,
                                           tm[name], value, out.timing[k][0]))
                            break
            if k < n_cmd and wanted("command"):
                log_ns, data = out.cmd[k]
                seq = _seq_of(data)
                ok = False
                if seq is not None:
                    ok = (enc.cmd(seq, ans.sample_seq, d.valves, seg) if cmd_seg else
                          (f'{{"seq":{seq},"answers":{ans.sample_seq},"valves":'
                           f'{enc.valves(d.valves)}}}').encode()) == data
                if not ok:
                    rec = _loads(data, "/cmd", k, log_ns)
                    exp: dict[str, Any] = {"answers": ans.sample_seq,
                                           "valves": valves_to_json(d.valves)}
                    got_rec = ({key: rec.get(key) for key in exp} if isinstance(rec, dict)
                               else rec)
                    diff = first_difference(got_rec, exp)
                    if diff is not None:
                        add(Divergence("command", k, ans.sample_seq, "/cmd", diff[0],
                                       diff[1], diff[2], log_ns))
            if k < n_obs and wanted("observation"):
                log_ns, data = out.obs[k]
                if observation_bytes(d.result.observation, enc) != data:
                    rec = _loads(data, "/observation", k, log_ns)
                    mine = json.loads(enc.observation(d.result.observation))
                    diff = first_difference(rec, mine)
                    if diff is not None:
                        add(Divergence("observation", k, ans.sample_seq, "/observation",
                                       diff[0], diff[1], diff[2], log_ns))
            k += 1
            if strict and seen:
                break
    except _NotJson as exc:
        rep.unusable = SessionContentError(
            f"{session.path}: {exc.channel} message {exc.index} (log time "
            f"{exc.log_ns / 1e9:.3f} s) is not valid JSON; the {k} steps before it were "
            "re-run and compared", exc.channel, exc.index, exc.index)
    except Exception as exc:  # the re-run itself failed: say where, as a decision
        add(Divergence("decision", k, None, "(re-run)", "exception", "a step",
                       f"{type(exc).__name__}: {exc}", run.last_rx_ns or 0))
    rep.steps = k
    rep.batches = len(recorded)
    if progress is not None:
        progress(n_batches, n_batches)
    if keep_run:
        run.steps = []
        rep.run = run
    _after(session, trace, run, rep, k)
    if strict and rep.first is not None:
        raise ReplayMismatchError(rep.first.line())
    return rep


def _gap_note(session: Session) -> str:
    """What the re-run of a damaged session leaves out."""
    gap = session.gaps[0]
    after = session.count("/state") - gap.before.get("/state", 0)
    where = "; ".join(g.describe() for g in session.gaps)
    rest = (f"the {after} /state messages read after it are neither checked nor re-run "
            "(the controller's state after missing inputs is unknown)" if after else
            "nothing after it could be read")
    return (f"the session has {len(session.gaps)} gap{'s' if len(session.gaps) > 1 else ''}, "
            f"{where}: its inputs are checked and its re-run compared up to the first; "
            f"{rest}")


def _after(session: Session, trace: Trace, run: TraceRun, rep: ReplayReport, k: int) -> None:
    """Counts at the end: every recorded answer re-run, link loss, the summary."""
    if rep.divergences:
        return
    if k < rep.recorded_steps and not session.truncated:
        log_ns = session.raw["/cmd"][k][0]
        rep.add(Divergence("decision", k, None, "/cmd", "(count)", rep.recorded_steps, k,
                           log_ns, "the recording answered more samples than the re-run"))
        return
    core = run.core
    if core is None:
        return
    for m in run.marks:
        if m.kind == LINK_LOST and m.timeout and not _lost_by(trace, m.t_ns,
                                                              core.policy.link_loss_s):
            rep.add(Divergence("decision", k, None, "/events", "link_lost", True, False,
                               m.t_ns, "no STATE gap of link_loss_s before this event"))
            return
    summary = session.topic("/summary")
    if summary and isinstance(summary[-1][1], dict) and not session.truncated:
        s = summary[-1][1]
        st = core.stats
        for name in ("answered", "skipped", "degraded", "standing"):
            if isinstance(s.get(name), int) and s[name] != getattr(st, name):
                rep.add(Divergence("decision", k, None, "/summary", name, s[name],
                                   getattr(st, name), summary[-1][0]))
                return


def _lost_by(trace: Trace, t_ns: int, link_loss_s: float) -> bool:
    """The loop saw no STATE for ``link_loss_s`` before host time ``t_ns``."""
    last = None
    for it in trace.items:
        t = getattr(it, "rx_ns", None)
        if t is None:
            t = getattr(it, "t_ns", None)
            if getattr(it, "kind", "") != "segment":
                continue
        if t is not None and t <= t_ns:
            last = t
    return last is None or t_ns - last > link_loss_s * 1e9


def _verify_to(session: Session, conn: Connection) -> None:
    """The second process of ``jobs`` 2 (forked with the session loaded): the wire check,
    sent back on ``conn``; a failure is sent as its text (the parent checks again)."""
    try:
        try:
            got: WireReport | str = verify_wire(session)
        except Exception as exc:  # reported by the parent, which checks the same session
            got = f"{type(exc).__name__}: {exc}"
        conn.send(got)
    finally:
        conn.close()


def replay_file(path: str | Path, *, jobs: int = 2, session: Session | None = None,
                system: System = REAL, keep_run: bool = False,
                all_divergences: bool = False,
                progress: Callable[[int, int], None] | None = None
                ) -> tuple[Session, ReplayReport]:
    """Load ``path``, verify its inputs against the wire and re-run it (``progress`` as for
    :func:`rerun`).

    With ``jobs`` 2 the wire check runs in a second process while this one re-runs: a
    bare process forked once the session is loaded (it checks the very session, read
    once) and answering on a pipe; a session without raw bytes has nothing to check
    there and gets no second process.
    Raises :class:`~replay.exceptions.SessionFileError` if the file cannot be read at all.
    """
    proc = None
    answer: Connection | None = None
    gc_was = gc.isenabled()
    gc.disable()  # a session is millions of acyclic objects: collecting them is wasted time
    try:
        if session is None:
            session = load_session(path)
        if jobs > 1 and (session.count("/link/rx") or session.count("/link/tx")):
            ctx = multiprocessing.get_context("fork")
            answer, conn = ctx.Pipe(duplex=False)
            proc = ctx.Process(target=_verify_to, args=(session, conn), daemon=True)
            proc.start()
            conn.close()  # (the child's end)
        rep = rerun(session, system=system, keep_run=keep_run,
                    all_divergences=all_divergences, progress=progress)
        got: WireReport | str = "no answer"
        if answer is not None:
            with contextlib.suppress(EOFError):  # (the child died: checked here instead)
                got = answer.recv()
        wire = got if isinstance(got, WireReport) else verify_wire(session)
    finally:
        if gc_was:
            gc.enable()
        if answer is not None:
            answer.close()
        if proc is not None:
            proc.join()
    rep.wire = wire
    for d in wire.divergences:
        rep.add(d)
    return session, rep
