"""Run a trace through the controller and the runner's decision logic, without I/O.

:func:`iter_run` feeds a :class:`~replay.trace.Trace` to a fresh
:class:`~gateway.loop_core.LoopCore` driving a fresh controller, exactly as the real-time
loop (:mod:`gateway.runner`) does — segment starts, arming, the operator's Stand, batches —
and yields each batch's :class:`~gateway.loop_core.Decision`.  With ``probe_s`` it also
plays the loop's empty reads: between two batches the loop asks
:meth:`~gateway.loop_core.LoopCore.link_lost` every ``probe_s`` of host time and stops at
the first yes (the one safe stop; a session that reconnects starts a new segment).

:func:`run_trace` collects it all in a :class:`TraceRun` for the properties.  What is under
test is a :class:`System`: how to build the controller and the loop core (the real ones by
default; :mod:`replay.faults` has variants with known faults).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

from gateway.controller import Controller
from gateway.jog import JogProgram
from gateway.loop_core import Decision, LoopCore, LoopPolicy, Stepper
from replay.trace import (
    HOLD,
    JOG,
    LEARN,
    LINK_LOST,
    RELEASE,
    SEGMENT,
    STAND,
    STOP,
    WALK,
    Batch,
    Mark,
    RunConfig,
    Trace,
)

__all__ = ["PROBE_S", "REAL", "Step", "System", "TraceRun", "iter_run", "run_trace"]

PROBE_S = 0.02  #: the runner's receive timeout: how often an idle loop checks for link loss


def _controller(cfg: RunConfig) -> Stepper:
    if cfg.program == "io":
        return JogProgram(cfg.robot)
    return Controller(cfg.robot, wci_ms=cfg.wci_ms, learn=cfg.learn, seed=cfg.seed)


def _core(controller: Stepper, policy: LoopPolicy) -> LoopCore:
    return LoopCore(controller, policy)


@dataclass(frozen=True)
class System:
    """What a trace is run through: a controller and a loop core built from the config."""

    name: str = "fourphase"
    controller: Callable[[RunConfig], Stepper] = _controller
    core: Callable[[Stepper, LoopPolicy], LoopCore] = _core
    description: str = "the controller and loop core of this checkout"


REAL = System()


@dataclass(frozen=True, slots=True)
class Step:
    """One batch and what the loop core decided."""

    index: int  #: position among the trace's batches
    batch: Batch
    decision: Decision
    segment: int
    held_since: int  #: index of the step of the last hold() in this segment (-1: none)


@dataclass
class TraceRun:
    """Everything one run of a trace produced."""

    trace: Trace
    system: System
    steps: list[Step] = field(default_factory=list)
    marks: list[Mark] = field(default_factory=list)  #: marks as they were applied
    link_lost_ns: int | None = None  #: when the loop declared the link lost (probing)
    last_rx_ns: int | None = None  #: the last batch before that
    error: BaseException | None = None  #: what the system under test raised, if it did
    controller: Stepper | None = None
    core: LoopCore | None = None

    @property
    def answered(self) -> list[Step]:
        return [s for s in self.steps if s.decision.answer is not None]


def iter_run(trace: Trace, system: System = REAL, *, probe_s: float | None = None,
             run: TraceRun | None = None) -> Iterator[Step]:
    """Yield the decision on every batch of ``trace``; see the module docstring.

    Exceptions raised by the system under test propagate.
    """
    cfg = trace.config
    ctrl = system.controller(cfg)
    core = system.core(ctrl, cfg.policy)
    if run is not None:
        run.controller, run.core = ctrl, core
    segment = -1
    held = -1
    n = 0
    idle_from: int | None = None  # host time from which the loop has been reading nothing
    probe_ns = None if probe_s is None else int(probe_s * 1e9)
    for it in trace.items:
        if type(it) is Batch:
            if probe_ns is not None and idle_from is not None:
                t = idle_from + probe_ns
                while t < it.rx_ns:
                    if core.link_lost(t):
                        if run is not None:
                            run.link_lost_ns = t
                        return
                    t += probe_ns
            d = core.on_states(list(it.states), it.rx_ns)
            step = Step(n, it, d, segment, held)
            n += 1
            if d.stop is not None:
                core.hold()  # the runner holds the device SAFE (or ends the session)
            idle_from = it.rx_ns
            if run is not None:
                run.last_rx_ns = it.rx_ns
            yield step
            continue
        assert isinstance(it, Mark)
        kind = it.kind
        if run is not None:
            run.marks.append(it)
        if kind == SEGMENT:
            core.new_segment(it.t_ns)
            segment += 1
            held = -1
            idle_from = it.t_ns
        elif kind == HOLD:
            core.hold()
            held = n
        elif kind == STAND:
            core.standing = True
        elif kind == WALK:
            core.standing = False
        elif kind == LEARN and hasattr(ctrl, "learning"):
            ctrl.learning = not ctrl.learning  # the operator's learning on/off (the l key)
        elif kind == JOG and it.jog is not None and isinstance(ctrl, JogProgram):
            if core.armed_seen:  # as the runner: a key held before ARM is not remembered
                ctrl.jog(*it.jog)
        elif kind == RELEASE and isinstance(ctrl, JogProgram):
            ctrl.release()
        elif kind == STOP:
            return
        elif kind == LINK_LOST:
            idle_from = None  # the loop is reconnecting, not reading


def run_trace(trace: Trace, system: System = REAL, *, probe_s: float | None = PROBE_S
              ) -> TraceRun:
    """Run ``trace`` to its end (or the first exception of the system, kept in ``error``)."""
    run = TraceRun(trace, system)
    try:
        for step in iter_run(trace, system, probe_s=probe_s, run=run):
            run.steps.append(step)
    except Exception as exc:  # the system under test failed: that is a finding, not a crash
        run.error = exc
    return run
