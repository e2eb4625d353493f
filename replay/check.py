"""Run every property over perturbations of recorded sessions (``fourphase check``, the plugin).

For each session and each property, Hypothesis searches the perturbed traces of
:mod:`replay.strategies` for one that breaks the property (``hypothesis.find`` with a seeded
``random``, no example database, so a run is reproducible from its seed) and shrinks it.
The recorded trace itself, unperturbed and whole, is checked first.  Runs are cached by
example, so the properties of one session share the runs of the examples they draw alike.
Each shrunk failure can be written as a session file (:mod:`replay.writer`) that
``fourphase replay`` reads, re-runs and re-checks (:func:`recheck_session`).
"""

from __future__ import annotations

import random
from collections import OrderedDict
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hypothesis import HealthCheck, Phase, find, settings
from hypothesis.errors import Flaky, HypothesisException, NoSuchExample, Unsatisfiable

from replay.engine import REAL, System, TraceRun, run_trace
from replay.exceptions import CheckError
from replay.faults import system_named
from replay.perturb import Perturbed
from replay.properties import PROPERTIES, Property, by_name
from replay.reader import Session
from replay.strategies import perturbed
from replay.trace import Trace, trace_from_session
from replay.writer import write_run

__all__ = ["Failure", "Recheck", "Verdict", "check_trace", "iter_check", "recheck_session",
           "session_trace"]


@dataclass
class Failure:
    """A shrunk example that breaks a property."""

    prop: str
    message: str
    example: Perturbed
    trace: Trace
    run: TraceRun
    session: Path | None = None  #: where it was written


@dataclass
class Verdict:
    """One property over one session."""

    source: str
    prop: str
    examples: int
    failure: Failure | None = None

    @property
    def holds(self) -> bool:
        return self.failure is None

    @property
    def word(self) -> str:
        return "holds" if self.failure is None else "FAILS"


class _Runs:
    """Runs of examples, most recent first kept (an example is run once per session)."""

    def __init__(self, base: Trace, system: System, size: int = 64) -> None:
        self.base, self.system, self.size = base, system, size
        self._cache: OrderedDict[Perturbed, TraceRun] = OrderedDict()
        self.runs = 0

    def __call__(self, ex: Perturbed) -> TraceRun:
        hit = self._cache.get(ex)
        if hit is not None:
            self._cache.move_to_end(ex)
            return hit
        run = run_trace(ex.build(self.base), self.system)
        self.runs += 1
        self._cache[ex] = run
        if len(self._cache) > self.size:
            self._cache.popitem(last=False)
        return run


@dataclass
class _Search:
    count: int = 0
    phase: str = "generate"
    messages: dict[Perturbed, str] = field(default_factory=dict)


def _settings(examples: int) -> settings:
    return settings(max_examples=max(1, examples), database=None, deadline=None,
                    suppress_health_check=list(HealthCheck),
                    phases=(Phase.generate, Phase.shrink))


def check_trace(base: Trace, *, source: str = "", properties: Sequence[Property] = PROPERTIES,
                examples: int = 100, seed: int = 0, system: System = REAL,
                max_ops: int = 4, min_len: int = 20, max_len: int | None = None,
                progress: Callable[[str, str], None] | None = None) -> list[Verdict]:
    """Every property over ``examples`` perturbations of ``base``; a verdict each.

    ``progress(property, phase)`` is called once per example run (phase ``"generate"``
    until a failure is found, then ``"shrink"``).
    """
    return list(iter_check(base, source=source, properties=properties, examples=examples,
                           seed=seed, system=system, max_ops=max_ops, min_len=min_len,
                           max_len=max_len, progress=progress))


def iter_check(base: Trace, *, source: str = "", properties: Sequence[Property] = PROPERTIES,
               examples: int = 100, seed: int = 0, system: System = REAL,
               max_ops: int = 4, min_len: int = 20, max_len: int | None = None,
               progress: Callable[[str, str], None] | None = None) -> Iterator[Verdict]:
    """:func:`check_trace`, each verdict as soon as its property's search ends (so an
    interrupted check keeps the verdicts it reached)."""
    if not base.batches:
        raise CheckError(f"{source or 'the trace'} has no STATE batch to perturb")
    runs = _Runs(base, system)
    whole = Perturbed()
    for prop in properties:
        strategy = perturbed(base, max_ops=max_ops, min_len=min_len, max_len=max_len,
                             focus=prop.exercises)
        state = _Search()

        def fails(ex: Perturbed, prop: Property = prop, state: _Search = state) -> bool:
            state.count += 1
            if progress is not None:
                progress(prop.name, state.phase)
            msg = prop(runs(ex))
            if msg is not None:
                state.messages[ex] = msg
            return msg is not None

        messages = state.messages
        found: Perturbed | None = whole if fails(whole) else None
        rng = random.Random(f"{seed}:{prop.name}:{source}")
        flaky = False
        try:  # search (or, when the recording itself fails, shrink it to a short window)
            found = find(strategy, fails, settings=_settings(examples - 1), random=rng)
        except (NoSuchExample, Unsatisfiable):
            pass
        except (Flaky, HypothesisException, ExceptionGroup):
            # the property failed but not again on the same example: the system under test
            # is not deterministic; keep the last failing example as it was
            flaky = True
            if messages:  # the shortest failing example seen
                found = min(messages, key=lambda e: (e.length, len(e.perturbations)))
        if found is None:
            yield Verdict(source, prop.name, state.count)
            continue
        state.phase = "shrink"
        run = runs(found)
        msg = messages.get(found) or prop(run) or "fails"
        if flaky:
            msg += " (not reproducible on the same example: the system is not deterministic)"
        yield Verdict(source, prop.name, state.count,
                      Failure(prop.name, msg, found, run.trace, run))


def write_failure(failure: Failure, path: str | Path, *, source: str = "",
                  seed: int = 0) -> Path:
    """Write ``failure`` as a session file (see :mod:`replay.writer`)."""
    failure.session = write_run(path, failure.run, {
        "property": failure.prop, "message": failure.message,
        "example": failure.example.describe(), "source": source, "seed": seed})
    return failure.session


@dataclass(frozen=True)
class Recheck:
    """A written failure's property, evaluated again on its trace."""

    prop: str
    system: str
    message: str | None

    @property
    def fails(self) -> bool:
        return self.message is not None

    def line(self) -> str:
        if self.message is None:
            return (f"check: property {self.prop} now holds on this trace "
                    f"(system {self.system})")
        return f"check: property {self.prop} still fails (system {self.system}): " \
               f"{self.message}"


def recheck_session(session: Session, system: System | None = None) -> Recheck:
    """Rebuild the trace of a session written by ``fourphase check`` and re-check it.

    Raises :class:`CheckError` if the session does not say what to check.
    """
    meta: dict[str, Any] = session.metadata.get("check", {})
    name = meta.get("property")
    if not isinstance(name, str):
        raise CheckError(f"{session.path}: not written by fourphase check (no property named)")
    try:
        prop = by_name([name])[0]
        sysm = system or system_named(str(meta.get("system", REAL.name)))
    except KeyError as exc:
        raise CheckError(f"{session.path}: {exc.args[0]}") from None
    trace, _ = trace_from_session(session, keep_after_stop=True)
    return Recheck(name, sysm.name, prop(run_trace(trace, sysm)))


def session_trace(path: str | Path) -> tuple[Trace, str | None]:
    """The trace ``fourphase check`` perturbs for the session file at ``path``, and a note
    when it is not the whole session.

    A damaged session (a chunk inside it unreadable, :attr:`Session.gaps`) is checked up to
    its first gap, as the replay re-runs it: across missing inputs the controller's state is
    unknown, and a gap read as if nothing were missing would be a link loss that never
    happened.

    Raises
    ------
    ReplayError
        The file cannot be used at all.
    """
    from replay.reader import load_session

    session = load_session(path)
    note = None
    if session.damaged:
        gap, whole = session.gaps[0], len(session.raw.get("/state", []))
        session = session.before_gap()
        kept = len(session.raw.get("/state", []))
        note = (f"{path}: damaged ({gap.describe()}): checked up to its first gap, {kept} of "
                f"{whole} /state messages")
    trace, _ = trace_from_session(session)
    return trace, note
