"""The Subsumption Architecture framework of thesis 5.2.1-5.2.2, generic and reusable.

The thesis builds a behaviour-based controller from components:

* a **trigger component** (TC) — here any callable ``trigger(ctx) -> bool``;
* an **action component** (AC) — :class:`Action`, which picks a multi-stage :class:`Program`
  when its behaviour takes over; every :class:`Stage` has an output, an optional completion
  condition and a timeout in ticks, so no action can hang;
* an **executor component** (EC) — :class:`Executor`, shared by all behaviours of one
  Subsumption object, running one program at a time;
* a **behaviour** — :class:`Behaviour`: a one-bit ID, a suppression mask (the IDs it may
  suppress), its trigger and its action;
* the **Subsumption object** — :class:`Subsumption`, which evaluates its behaviours and lets
  them take over the executor.

"Parallel" is synchronous here: :meth:`Subsumption.step` evaluates every trigger of every
behaviour once per tick, in the fixed order the behaviours were given, against the same
context object (the sensor snapshot).  The semantics are the thesis's:

* a triggered behaviour that can suppress the active one (its mask contains the active ID)
  takes over: its program is put into the executor, overwriting the running one;
* re-triggering the active behaviour is ignored (its program keeps running);
* when the executor finishes a program it clears the active behaviour and the behaviour's
  ``on_finish`` hook runs; then the triggers are evaluated again against the same snapshot
  and the winner (the finished behaviour too, if still triggered) takes over in the same
  tick, so there is no idle tick between two actions.  A behaviour whose program ends in the
  very tick it started is not restarted in that tick (so a step always terminates).

Nothing here knows about legs or robots: ``ctx`` is whatever the user passes and ``Out`` is
whatever the stages output.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Generic, TypeVar

from gateway.exceptions import ControllerError

__all__ = ["Action", "Behaviour", "Executor", "Program", "Stage", "Subsumption"]

C = TypeVar("C")  #: the context (snapshot) type triggers and stages read
Out = TypeVar("Out")  #: the output type stages produce


@dataclass(frozen=True, slots=True, eq=False)
class Stage(Generic[C, Out]):
    """One stage of an action program.

    ``output(ctx)`` is the output while the stage runs; ``done(ctx)`` ends it when its
    completion condition holds; the stage ends anyway once it has run ``timeout`` ticks.  A
    stage without ``done`` is a timed stage: running its ``timeout`` is its normal end, and
    only a stage *with* a condition that runs out of time counts as timed out.
    """

    name: str
    output: Callable[[C], Out]
    done: Callable[[C], bool] | None
    timeout: int  #: ticks, >= 1

    def __post_init__(self) -> None:
        if self.timeout < 1:
            raise ControllerError(f"stage {self.name!r}: timeout {self.timeout} must be >= 1 tick")


@dataclass(frozen=True, slots=True, eq=False)
class Program(Generic[C, Out]):
    """An ordered sequence of stages; ``tag`` is an opaque value for the user (e.g. a code)."""

    name: str
    stages: tuple[Stage[C, Out], ...]
    tag: int = 0

    def __post_init__(self) -> None:
        if not self.stages:
            raise ControllerError(f"program {self.name!r} has no stages")


class Action(Generic[C, Out]):
    """Action component: the program(s) a behaviour runs.

    With one program the action is fixed; with several, ``select(ctx)`` returns the index of
    the one to run, decided from the snapshot at the moment the behaviour takes over.
    """

    __slots__ = ("programs", "select")

    def __init__(
        self,
        programs: Program[C, Out] | Sequence[Program[C, Out]],
        select: Callable[[C], int] | None = None,
    ) -> None:
        self.programs: tuple[Program[C, Out], ...] = (
            (programs,) if isinstance(programs, Program) else tuple(programs)
        )
        if not self.programs:
            raise ControllerError("an action needs at least one program")
        if len(self.programs) > 1 and select is None:
            raise ControllerError("an action with several programs needs a select function")
        self.select = select

    def program(self, ctx: C) -> Program[C, Out]:
        if self.select is None:
            return self.programs[0]
        return self.programs[self.select(ctx)]


class Executor(Generic[C, Out]):
    """Executor component: runs one program stage by stage; ``idle`` is output when empty."""

    __slots__ = ("idle", "index", "output", "program", "since", "timed_out")

    def __init__(self, idle: Out) -> None:
        self.idle = idle
        self.output: Out = idle
        self.program: Program[C, Out] | None = None
        self.index = 0  #: current stage
        self.since = 0  #: tick the current stage started
        self.timed_out = False  #: a conditioned stage of the current / last program timed out

    @property
    def stage(self) -> Stage[C, Out] | None:
        return None if self.program is None else self.program.stages[self.index]

    def load(self, program: Program[C, Out], now: int) -> None:
        """Put a program in (overwriting the running one); its first stage starts at ``now``."""
        self.program = program
        self.index = 0
        self.since = now
        self.timed_out = False

    def clear(self) -> None:
        self.program = None
        self.index = 0
        self.output = self.idle

    def run(self, ctx: C, now: int) -> bool:
        """Advance one tick; sets :attr:`output`. Returns True when the program finished."""
        program = self.program
        if program is None:
            self.output = self.idle
            return False
        stages = program.stages
        while True:
            st = stages[self.index]
            done = st.done
            if done is not None and done(ctx):
                pass
            elif now - self.since >= st.timeout:
                if done is not None:
                    self.timed_out = True
            else:
                self.output = st.output(ctx)
                return False
            self.index += 1
            self.since = now
            if self.index == len(stages):
                self.program = None
                self.index = 0
                self.output = self.idle
                return True


@dataclass(eq=False, slots=True)
class Behaviour(Generic[C, Out]):
    """A behaviour: one-bit ``id``, suppression ``mask`` (IDs it may suppress), TC and AC.

    ``on_start(ctx)`` runs when it takes over; ``on_finish(ctx, timed_out)`` when its program
    completes (not when it is suppressed).
    """

    name: str
    id: int
    mask: int
    trigger: Callable[[C], bool]
    action: Action[C, Out]
    on_start: Callable[[C], None] | None = None
    on_finish: Callable[[C, bool], None] | None = None

    def __post_init__(self) -> None:
        if self.id <= 0 or self.id & (self.id - 1):
            raise ControllerError(f"behaviour {self.name!r}: id {self.id} is not a single bit")
        if self.mask < 0:
            raise ControllerError(f"behaviour {self.name!r}: mask {self.mask} is negative")
        if self.mask & self.id:
            raise ControllerError(f"behaviour {self.name!r}: its mask suppresses itself")

    def can_suppress(self, other: Behaviour[C, Out]) -> bool:
        return bool(self.mask & other.id)


@dataclass(eq=False, slots=True)
class Subsumption(Generic[C, Out]):
    """One Subsumption object: behaviours sharing one executor.

    After :meth:`step`: :attr:`active` is the active behaviour (or None), :attr:`fired` the
    bitmask of behaviour IDs whose trigger held, :attr:`finished` the behaviour whose program
    completed this tick (or None) with :attr:`finished_timed_out`.
    """

    name: str
    behaviours: tuple[Behaviour[C, Out], ...]
    executor: Executor[C, Out]
    active: Behaviour[C, Out] | None = None
    fired: int = 0
    finished: Behaviour[C, Out] | None = None
    finished_timed_out: bool = False
    #: optional: all the triggers at once, ``triggers(ctx) -> fired mask``; it must equal
    #: the OR of the IDs of the behaviours whose own ``trigger(ctx)`` holds (one call per
    #: tick instead of one per behaviour; the behaviours' triggers stay the definition)
    triggers: Callable[[C], int] | None = None
    _started: int = field(default=-1, repr=False)  #: tick the active behaviour took over
    #: key(fired, active id, exclude) -> winner: arbitration is a function of these alone;
    #: the key packs the three masks into one int (:meth:`_key`), cheaper to hash than a tuple
    _winners: dict[int, Behaviour[C, Out] | None] = field(default_factory=dict, repr=False)
    _ids: int = field(default=0, init=False, repr=False)  #: OR of all behaviour IDs
    _shift: int = field(default=0, init=False, repr=False)  #: bits of a mask in the key

    def __post_init__(self) -> None:
        seen = 0
        for b in self.behaviours:
            if seen & b.id:
                raise ControllerError(f"{self.name}: behaviour id {b.id} ({b.name}) used twice")
            seen |= b.id
        self._ids = seen
        self._shift = seen.bit_length()
        for b in self.behaviours:
            if b.mask & ~seen:
                raise ControllerError(
                    f"{self.name}: behaviour {b.name!r} mask {b.mask} names unknown ids "
                    f"{b.mask & ~seen}"
                )

    def by_name(self, name: str) -> Behaviour[C, Out]:
        for b in self.behaviours:
            if b.name == name:
                return b
        raise KeyError(f"{self.name}: no behaviour {name!r}")

    def reset(self) -> None:
        self.active = None
        self.fired = 0
        self.finished = None
        self.finished_timed_out = False
        self.executor.clear()

    def arbitrate(
        self, ctx: C, active: Behaviour[C, Out] | None, exclude: int = 0
    ) -> Behaviour[C, Out] | None:
        """Evaluate every trigger in order; return the behaviour that ends up active.

        Each triggered behaviour, in order, takes over from the current winner if there is
        none or it can suppress it; the active behaviour re-triggered is ignored, and so are
        behaviours whose ID is in ``exclude``.  Sets :attr:`fired`.
        """
        triggers = self.triggers
        if triggers is None:
            fired = 0
            for b in self.behaviours:
                if b.trigger(ctx):
                    fired |= b.id
        else:
            fired = triggers(ctx)
        self.fired = fired
        return self._winner(fired, active, exclude)

    def _winner(
        self, fired: int, active: Behaviour[C, Out] | None, exclude: int
    ) -> Behaviour[C, Out] | None:
        """The winner of :meth:`arbitrate` once the triggers gave ``fired`` (cached)."""
        shift = self._shift
        key = fired | (0 if active is None else active.id) << shift | (
            exclude & self._ids
        ) << (2 * shift)
        try:
            return self._winners[key]
        except KeyError:
            pass
        winner = active
        for b in self.behaviours:
            if (
                fired & b.id
                and b is not winner
                and not b.id & exclude
                and (winner is None or b.mask & winner.id)
            ):
                winner = b
        self._winners[key] = winner
        return winner

    def _take_over(self, b: Behaviour[C, Out], ctx: C, now: int) -> None:
        self.active = b
        self._started = now
        self.executor.load(b.action.program(ctx), now)
        if b.on_start is not None:
            b.on_start(ctx)

    def _finish(self, done: Behaviour[C, Out], ctx: C, *, first: bool) -> None:
        self.active = None
        if first:
            self.finished = done
            self.finished_timed_out = self.executor.timed_out
        if done.on_finish is not None:
            done.on_finish(ctx, self.executor.timed_out)

    def step(self, ctx: C, now: int) -> Out:
        """One tick: arbitrate, run the executor, handle completion. Returns the output."""
        self.finished = None
        active = self.active
        triggers = self.triggers
        if triggers is None:
            winner = self.arbitrate(ctx, active)
        else:  # arbitrate() inline, its cache hit first (the hot path)
            fired = self.fired = triggers(ctx)
            try:
                winner = self._winners[fired | (0 if active is None else active.id) << self._shift]
            except KeyError:
                winner = self._winner(fired, active, 0)
        if winner is not active and winner is not None:
            self._take_over(winner, ctx, now)
        ex = self.executor
        if self.active is None:
            ex.output = ex.idle
            return ex.idle
        if ex.run(ctx, now):
            done = self.active
            self._finish(done, ctx, first=True)
            # The next winner takes over in the same tick (the finished behaviour itself may
            # restart if still triggered).  A program may end in the very tick it starts;
            # then arbitration is repeated without the behaviours that did so, which
            # terminates: each behaviour is excluded at most once.
            fired = self.fired
            finished = done.id if self._started == now else 0
            while True:
                nxt = self.arbitrate(ctx, None, finished)
                if nxt is None:
                    break
                self._take_over(nxt, ctx, now)
                if not ex.run(ctx, now):
                    break
                finished |= nxt.id
                self._finish(nxt, ctx, first=False)
            self.fired = fired
        return ex.output
