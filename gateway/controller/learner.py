"""The CPP's learner (thesis 4.4, 5.3): Sarsa over the walking cycle interval.

States IW (ideal walking, index 0) and NIW (index 1); actions are walking cycle intervals,
by default WCI(i) = 450 + i·15 ms for i = 1..10 (index 0..9).  One learning step per PSS:

    Q(s, a) ← Q(s, a) + α [r + γ Q(s', a') − Q(s, a)]

with r = +1 if the cycle just walked was IW, −1 otherwise, and a' chosen ε-greedily from s'
(ties between equal Q values broken by the seeded RNG).  Q starts at 0.  After ``steps``
learning steps Q is frozen and the greedy action is taken.

Beyond the thesis (its chapter 7), both off by default:

* Sarsa(λ) with accumulating eligibility traces: e(s, a) += 1; Q += α δ e; e ← γ λ e.
  With λ = 0 this is exactly one-step Sarsa.
* Coarse-to-fine refinement of the action grid: every ``refine_every`` learning steps the
  grid is re-centred on the greedy IW action with half the spacing (integer ms, down to
  ``refine_min_step_ms``), kept inside the original action range; each new action starts
  from the Q values of the nearest old action, and the traces are cleared.
"""

from __future__ import annotations

import random

import numpy as np

from gateway.exceptions import ControllerError
from gateway.robot import LearnerDescription

__all__ = ["IW", "NIW", "STATE_NAMES", "SarsaLearner"]

IW, NIW = 0, 1
STATE_NAMES: tuple[str, str] = ("IW", "NIW")


class SarsaLearner:
    """Sarsa(λ) over (IW, NIW) × WCI actions, driven once per CPP firing.

    Attributes
    ----------
    q : numpy.ndarray
        Shape (2, n_actions), float64: Q[state, action].
    actions_ms : tuple of int
        The WCI of each action index (changes only with refinement).
    history : list of (step, state, action, reward)
        One row per learning step: the state s' reached, the action a' chosen for it, the
        reward r received.
    """

    def __init__(self, cfg: LearnerDescription, *, seed: int | None = None) -> None:
        self.cfg = cfg
        self.seed = cfg.seed if seed is None else seed
        n = cfg.n_actions
        self._lo = cfg.action_ms(0)
        self._hi = cfg.action_ms(n - 1)
        self.reset()

    def reset(self) -> None:
        cfg = self.cfg
        n = cfg.n_actions
        self.rng = random.Random(self.seed)
        self.q = np.zeros((2, n), dtype=np.float64)
        self.e = np.zeros((2, n), dtype=np.float64)
        self.actions_ms: tuple[int, ...] = tuple(cfg.action_ms(i) for i in range(n))
        self.step_ms = cfg.wci_step_ms
        self.history: list[tuple[int, int, int, int]] = []
        self.steps = 0  #: learning steps done
        self.state = NIW  #: s (before the first cycle the robot has not walked yet)
        self.action = self.choose(NIW)  #: a
        self.reward: int | None = None  #: the last reward

    @property
    def frozen(self) -> bool:
        """True once ``steps`` learning steps have been made (Q no longer changes)."""
        return self.steps >= self.cfg.steps

    @property
    def wci_ms(self) -> int:
        """The WCI of the current action."""
        return self.actions_ms[self.action]

    def greedy(self, state: int) -> int:
        row = self.q[state]
        return int(np.argmax(row))

    def choose(self, state: int) -> int:
        """ε-greedy action for ``state`` (greedy, first maximum, once frozen)."""
        if self.steps >= self.cfg.steps:
            return self.greedy(state)
        rng = self.rng
        n = len(self.actions_ms)
        if rng.random() < self.cfg.epsilon:
            return rng.randrange(n)
        row = self.q[state]
        best = row.max()
        ties = np.flatnonzero(row == best)
        return int(ties[0]) if len(ties) == 1 else int(ties[rng.randrange(len(ties))])

    def update(self, s: int, a: int, r: float, s2: int, a2: int) -> float:
        """One Sarsa(λ) update; returns the TD error δ."""
        cfg = self.cfg
        q = self.q
        delta = r + cfg.gamma * q[s2, a2] - q[s, a]
        lam = cfg.trace_lambda
        if lam == 0.0:
            q[s, a] += cfg.alpha * delta
        else:
            e = self.e
            e[s, a] += 1.0
            q += cfg.alpha * delta * e
            e *= cfg.gamma * lam
        return float(delta)

    def learn(self, state: int) -> int:
        """A cycle ended in ``state``: reward, choose a', update Q; returns a' (the new action).

        Once frozen, only the greedy action is returned and Q is left unchanged.
        """
        if state not in (IW, NIW):
            raise ControllerError(f"learner state {state} is neither IW (0) nor NIW (1)")
        reward = 1 if state == IW else -1
        self.reward = reward
        if self.frozen:
            self.state = state
            self.action = self.greedy(state)
            return self.action
        a2 = self.choose(state)
        self.update(self.state, self.action, reward, state, a2)
        self.steps += 1
        self.history.append((self.steps, state, a2, reward))
        self.state, self.action = state, a2
        cfg = self.cfg
        if cfg.refine and self.steps % cfg.refine_every == 0:
            self.refine()
        return self.action

    def refine(self) -> bool:
        """Re-centre the grid on the greedy IW action at half spacing; False if at the floor."""
        floor = self.cfg.refine_min_step_ms
        if self.step_ms <= floor:
            return False
        new_step = max(floor, self.step_ms // 2)
        n = len(self.actions_ms)
        best = self.actions_ms[self.greedy(IW)]
        first = best - (n // 2) * new_step
        first = max(self._lo, min(first, self._hi - (n - 1) * new_step))
        grid = tuple(first + i * new_step for i in range(n))
        old = np.asarray(self.actions_ms)
        nearest = [int(np.argmin(np.abs(old - g))) for g in grid]
        self.q = self.q[:, nearest].copy()
        self.e = np.zeros_like(self.q)
        # the current action maps to the new action nearest its interval
        cur = self.actions_ms[self.action]
        self.action = min(range(n), key=lambda i: abs(grid[i] - cur))
        self.actions_ms = grid
        self.step_ms = new_step
        return True
