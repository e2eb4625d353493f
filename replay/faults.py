"""Controllers and loop cores with known faults: proof that the properties can fail.

Each :class:`~replay.engine.System` here is the real controller or loop core with one
rule broken, by wrapping or subclassing (nothing in ``gateway/`` is changed).  The test
suite runs every property over perturbed recorded sessions against each of them and
requires the property named in :data:`CAUGHT_BY` to fail (and the real system to pass).
``fourphase replay`` uses them to re-run a session that ``fourphase check`` wrote for a
faulty system (its metadata names the system).
"""

from __future__ import annotations

import os
from dataclasses import replace
from typing import Any

import numpy as np

from firmware_proto.messages import State, Valve, ValveMode
from gateway.controller import Controller, StepResult
from gateway.controller.cpp import CentralPatternProducer
from gateway.loop_core import Decision, LoopCore, LoopPolicy, Stepper
from replay.engine import REAL, System
from replay.trace import RunConfig

__all__ = ["CAUGHT_BY", "FAULTS", "system_named"]

STAND, BACKWARD, FORWARD, BALANCE, LEGDOWN, PROTECT = 1, 2, 4, 8, 16, 32


def _controller(cfg: RunConfig) -> Controller:
    return Controller(cfg.robot, wci_ms=cfg.wci_ms, learn=cfg.learn, seed=cfg.seed)


def _masks(ctrl: Controller, changes: dict[str, int]) -> Controller:
    for sub in ctrl.legs:
        for b in sub.behaviours:
            if b.name in changes:
                b.mask = changes[b.name]
    return ctrl


def suppression_swapped(cfg: RunConfig) -> Stepper:
    """Forward and Balance swapped in the suppression order (Forward suppresses Balance)."""
    return _masks(_controller(cfg), {"Forward": STAND | BACKWARD | BALANCE,
                                     "Balance": STAND | BACKWARD})


def protect_loses(cfg: RunConfig) -> Stepper:
    """Protect cannot suppress Balance or LegDown (its mask lacks them)."""
    return _masks(_controller(cfg), {"Protect": STAND | BACKWARD | FORWARD})


class _SkippingCpp(CentralPatternProducer):
    def tick(self, now: int) -> bool:
        fired = super().tick(now)
        if fired and self.index % 2 == 1:  # every other firing jumps a PSS
            self.index = (self.index + 1) % 4
            from gateway.robot import LEGAL_PSS

            self.pss = LEGAL_PSS[self.index]
            self.phases = self._phases(self.pss)
        return fired


def pss_skips(cfg: RunConfig) -> Stepper:
    """The CPP skips a phase signal set now and then (a leg jumps two phases)."""
    ctrl = _controller(cfg)
    ctrl.cpp = _SkippingCpp(cfg.robot.cpp.initial_pss)
    return ctrl


def wci_unbounded(cfg: RunConfig) -> Stepper:
    """The learner's last action is 2 s, far outside the thesis's 465..600 ms."""
    ctrl = _controller(cfg)
    acts = list(ctrl.learner.actions_ms)
    acts[-1] = 2000
    ctrl.learner.actions_ms = tuple(acts)
    return ctrl


class _DivergingController(Controller):
    def step(self, state: Any) -> StepResult:
        with np.errstate(all="ignore"):
            res = super().step(state)
        if self.learning and self.learner.steps and self.learner.reward == -1:
            self.learner.q[self.learner.state, self.learner.action] = float("inf")
        return res


def q_diverges(cfg: RunConfig) -> Stepper:
    """A learner update that overflows: Q(s, a) becomes infinite after a negative reward."""
    return _DivergingController(cfg.robot, wci_ms=cfg.wci_ms, learn=True, seed=cfg.seed)


class _NoisyController(Controller):
    _previous = 0  # two controllers in a row never glitch at the same step

    def __init__(self, *a: Any, **kw: Any) -> None:
        super().__init__(*a, **kw)
        glitch = _NoisyController._previous
        while glitch == _NoisyController._previous:
            glitch = 1 + os.urandom(1)[0] % 8  # a step chosen by the OS, not the trace
        _NoisyController._previous = self._glitch = glitch
        self._n = 0

    def step(self, state: Any) -> StepResult:
        res = super().step(state)
        self._n += 1
        if self._n == self._glitch:
            cmd = list(res.command)
            full = Valve(ValveMode.EXTEND, self.robot.duty.full)
            cmd[0] = full if cmd[0] != full else Valve(ValveMode.LOCK, 0)
            return StepResult(tuple(cmd), res.observation)
        return res


def nondeterministic(cfg: RunConfig) -> Stepper:
    """A controller whose output depends on something outside the trace (the OS's entropy)."""
    return _NoisyController(cfg.robot, wci_ms=cfg.wci_ms, learn=cfg.learn, seed=cfg.seed)


class _ExtendsAfterSafe(LoopCore):
    """Keeps commanding the last command when the device reports SAFE (never stops)."""

    _last: Decision | None = None

    def on_states(self, states: list[State], rx_ns: int) -> Decision:
        d = super().on_states(states, rx_ns)
        if d.stop is not None and self._last is not None:
            return replace(self._last, answer=states[-1], events=(), stop=None,
                           skipped=(), unanswered=())
        if d.answer is not None:
            self._last = d
        return d


class _NoMissBudget(LoopCore):
    def __init__(self, controller: Stepper, policy: LoopPolicy | None = None) -> None:
        p = policy or LoopPolicy()
        super().__init__(controller, replace(p, miss_budget=p.miss_window))


class _DeafToLinkLoss(LoopCore):
    def link_lost(self, now_ns: int) -> bool:
        return False


class _OldLoopCore(LoopCore):
    """The loop core before it learnt to ignore samples older than the last answered one."""

    def on_states(self, states: list[State], rx_ns: int) -> Decision:
        self._last_answered = None
        return super().on_states(states, rx_ns)


def _sys(name: str, doc: str, **kw: Any) -> System:
    return System(name=f"fault:{name}", description=doc, **kw)


FAULTS: dict[str, System] = {s.name: s for s in (
    _sys("suppression_swapped", "Forward and Balance swapped in the suppression order",
         controller=suppression_swapped),
    _sys("protect_loses", "Protect cannot suppress Balance or LegDown", controller=protect_loses),
    _sys("pss_skips", "the CPP skips a PSS every other firing", controller=pss_skips),
    _sys("wci_unbounded", "a learner action of 2000 ms", controller=wci_unbounded),
    _sys("q_diverges", "Q becomes infinite after a negative reward", controller=q_diverges),
    _sys("nondeterministic", "one command depends on the OS's entropy",
         controller=nondeterministic),
    _sys("extends_after_safe", "the loop keeps commanding (a valve extending) after SAFE",
         core=_ExtendsAfterSafe),
    _sys("no_miss_budget", "the loop never degrades to Stand", core=_NoMissBudget),
    _sys("deaf_to_link_loss", "the loop never declares the link lost", core=_DeafToLinkLoss),
    _sys("answers_old_samples", "the loop answers a sample older than the last answered one",
         core=_OldLoopCore),
)}

#: which property must catch each faulty system
CAUGHT_BY: dict[str, str] = {
    "fault:suppression_swapped": "one_behaviour_per_leg",
    "fault:protect_loses": "protect_wins",
    "fault:pss_skips": "pss_sequence",
    "fault:wci_unbounded": "wci_in_range",
    "fault:q_diverges": "learner_q_finite",
    "fault:nondeterministic": "deterministic",
    "fault:extends_after_safe": "actuates_only_when_armed",
    "fault:no_miss_budget": "stand_on_miss_budget",
    "fault:deaf_to_link_loss": "safe_stop_on_link_loss",
    "fault:answers_old_samples": "loop_never_raises",
}


def system_named(name: str) -> System:
    """The real system (``fourphase``) or a faulty one by its name; KeyError if unknown."""
    if name == REAL.name:
        return REAL
    try:
        return FAULTS[name]
    except KeyError:
        raise KeyError(f"unknown system {name!r}; known: {REAL.name}, "
                       f"{', '.join(FAULTS)}") from None
