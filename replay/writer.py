"""Write a run of a trace as a session file, in the runner's own format.

A shrunk failure of ``fourphase check`` is kept as an MCAP session that
``fourphase replay`` reads like any recorded one: ``/state`` batches at their host times,
their raw bytes on ``/link/rx`` (device frames, so the wire check applies), ``/cmd`` and
the CMD frames on ``/link/tx``, ``/observation``, ``/timing``, ``/events`` (segment starts,
arming, the operator, degrade / resume / device SAFE, and how the run ended), ``/summary``,
and the configuration as metadata.  The metadata record ``check`` names the property, the
system that failed it (the real one or a :mod:`replay.faults` variant), the example and
the message.  Inputs the run did not get to (after a link-loss stop or an exception) are
recorded after the ``stop`` event, marked ``by: check``, so that the trace can be rebuilt
whole (:func:`replay.trace.trace_from_session` with ``keep_after_stop``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from firmware_proto.messages import Arm, Cmd, Hello
from gateway.recorder import SessionRecorder
from gateway.schemas import JsonEncoder
from replay.engine import TraceRun
from replay.trace import HOLD, LINK_LOST, SEGMENT, STAND, STOP, WALK, Batch, Mark
from replay.wire import encode_cmd, encode_states

__all__ = ["write_run"]


def _metadata(run: TraceRun, check: dict[str, Any]) -> dict[str, dict[str, Any]]:
    cfg = run.trace.config
    robot: dict[str, Any]
    if cfg.robot_text is not None:
        robot = {"name": cfg.robot.name, "description": cfg.robot_text}
    else:
        robot = dict(cfg.robot.source)
    p = cfg.policy
    return {
        "robot": robot,
        "run": {"wci_ms": cfg.wci_ms, "learn": bool(cfg.learn), "seed": cfg.seed},
        "runner": {"miss_window": p.miss_window, "miss_budget": p.miss_budget,
                   "link_loss_s": p.link_loss_s},
        "device_config": {"rate_hz": p.rate_hz},
        "check": check,
    }


def write_run(path: str | Path, run: TraceRun, check: dict[str, Any]) -> Path:
    """Write ``run`` (its whole trace, and what the system did with it) to ``path``."""
    out = Path(path)
    enc = JsonEncoder()
    steps = {s.index: s for s in run.steps}
    seg = -1
    session = 1
    rx_seq = tx_seq = 0
    k = 0  # batch index
    end_ns: int | None = None
    if run.link_lost_ns is not None:
        end_ns = run.link_lost_ns
    with SessionRecorder(out, _metadata(run, {**check, "system": run.system.name}),
                         overwrite=True) as rec:
        last_ns = 0
        for it in run.trace.items:
            if isinstance(it, Mark):
                t = it.t_ns
                if it.kind == SEGMENT:
                    seg += 1
                    session = it.session or 1
                    rec.write("/link/tx", t, encode_cmd(Hello(session=session), session,
                                                        tx_seq))
                    tx_seq += 1
                    rec.event(t, f"segment {seg} starts", kind="segment", segment=seg,
                              session=session)
                elif it.kind == HOLD:
                    rec.write("/link/tx", t, encode_cmd(Arm(), session, tx_seq))
                    tx_seq += 1
                    rec.event(t, "armed", kind="armed")
                elif it.kind in (STAND, WALK):
                    req = "stand" if it.kind == STAND else "walk"
                    rec.event(t, f"operator: {req}", kind="operator", request=req)
                elif it.kind == LINK_LOST:
                    rec.event(t, "link lost (recorded)", "error", "link_lost")
                elif it.kind == STOP:
                    rec.event(t, "stop (recorded)", kind="stop")
                continue
            assert isinstance(it, Batch)
            step = steps.get(k)
            if step is None and end_ns is None:
                end_ns = it.rx_ns  # the run did not get here: an exception, or it stopped
            if end_ns is not None and it.rx_ns >= end_ns and k not in steps and last_ns < end_ns:
                _end(rec, run, end_ns)
                last_ns = end_ns
            _batch(rec, enc, it, step, seg, session, rx_seq)
            rx_seq += len(it.states)
            if step is not None:
                tx_seq = _answer(rec, enc, step, seg, session, tx_seq)
            last_ns = max(last_ns, it.rx_ns)
            k += 1
        if end_ns is not None and last_ns < end_ns:
            _end(rec, run, end_ns)
        summary = None
        if run.error is None and run.core is not None:
            st = run.core.stats
            summary = {"url": "trace://fourphase-check", "stop_reason": "end of the trace",
                       "wall_s": 0.0, "samples": st.samples, "answered": st.answered,
                       "skipped": st.skipped, "lost": st.lost, "late": st.late,
                       "degraded": st.degraded, "standing": st.standing}
        rec.close(summary)
    return out


def _end(rec: SessionRecorder, run: TraceRun, t: int) -> None:
    if run.link_lost_ns is not None:
        rec.event(t, "link lost: no STATE", "error", "link_lost", by="check")
    elif run.error is not None:
        rec.event(t, f"internal error: {type(run.error).__name__}: {run.error}", "error",
                  "internal_error", by="check")
    rec.event(t, "stop", "error", "stop", by="check")


def _batch(rec: SessionRecorder, enc: JsonEncoder, b: Batch, step: Any, seg: int,
           session: int, rx_seq: int) -> None:
    answer = None if step is None else step.decision.answer
    rec.write("/link/rx", b.rx_ns, encode_states(b.states, session, rx_seq)[0])
    for st in b.states:
        rec.write("/state", b.rx_ns, enc.state(st, st is answer, seg), st.t_us * 1000)


def _answer(rec: SessionRecorder, enc: JsonEncoder, step: Any, seg: int, session: int,
            tx_seq: int) -> int:
    d = step.decision
    t = step.batch.rx_ns
    for level, kind, text in d.events:
        rec.event(t, text, level, kind)
    if d.answer is None or d.valves is None or d.result is None:
        return tx_seq
    seq = tx_seq & 0xFFFF
    rec.write("/link/tx", t, encode_cmd(Cmd(d.answer.sample_seq, d.valves), session, seq))
    pub = d.answer.t_us * 1000
    rec.write("/cmd", t, enc.cmd(seq, d.answer.sample_seq, d.valves, seg), pub)
    rec.write("/observation", t, enc.observation(d.result.observation), pub)
    rec.write("/timing", t, (
        f'{{"sample_seq":{d.answer.sample_seq},"ctrl_seq":{d.ctrl_seq},"segment":{seg},'
        f'"rx_us":{t // 1000},"tx_us":{t // 1000},"step_us":0,"skipped":{len(d.skipped)},'
        f'"degraded":{"true" if d.degraded else "false"},'
        f'"stand":{"true" if d.standing else "false"},'
        '"clock_offset_us":null,"clock_drift_ppm":null}').encode())
    return tx_seq + 1
