"""The in-process closed loop: the controller and the kinematic stub stepped together.

No bytes, no device: each tick the model is sensed, the controller answers the sample, and
the model is advanced one tick under the command.  This is the fast path for experiments
and learning (:func:`run`), returning a :class:`RunResult` with the per-tick behaviour
codes and the thesis's figures: distance, speed, walking quality, behaviour counts, falls,
and the learned walking cycle interval.
"""

from __future__ import annotations

import hashlib
import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from firmware_proto.messages import Valve, ValveMode
from gateway.controller import Controller, StepResult, walking_quality
from gateway.controller.learner import IW
from gateway.robot import LEG_NAMES, RobotDescription, load_robot
from hil.exceptions import ClosedLoopError
from hil.model.robot import RobotModel
from hil.terrain import Terrain, parse_terrain

__all__ = ["CODE_NAMES", "MAX_DURATION_S", "RunResult", "SimState", "run"]

#: Table 6.1 code → name (0: no behaviour active).
#: the longest run, in robot seconds (a day): ``run(duration_s=...)`` and ``sim --duration``
MAX_DURATION_S = 24 * 3600

CODE_NAMES = (
    "None",
    "Backward@1",
    "Backward@2",
    "Backward@3",
    "Forward",
    "Stand",
    "Balance",
    "LegDown",
    "Protect",
)
_SIGN = {ValveMode.LOCK: 0.0, ValveMode.EXTEND: 0.01, ValveMode.CONTRACT: -0.01}


class SimState(NamedTuple):
    """One sample of the in-process loop (the fields the controller reads from a STATE)."""

    sample_seq: int
    t_us: int
    adc: tuple[int, ...]
    di: int


class _Sample:
    """A :class:`SimState` refilled in place every tick, for runs that keep no sample.

    The controller reads a sample's fields during :meth:`Controller.command` and keeps
    none of it, so without ``on_step`` one object serves every tick (no allocation).
    """

    __slots__ = ("adc", "di", "sample_seq", "t_us")

    def __init__(self) -> None:
        self.sample_seq = 0
        self.t_us = 0
        self.adc: tuple[int, ...] = ()
        self.di = 0


@dataclass(frozen=True)
class RunResult:
    """The outcome of one closed-loop run.

    ``codes`` has shape (n_ticks, 4) (columns LF RF LB RB, table 6.1 codes); ``fired`` shape
    (n_ticks,) marks the ticks at which the CPP fired; ``q`` is the learner's Q table,
    shape (2, n_actions), when learning.
    """

    terrain: str
    seed: int
    tick_hz: int
    codes: npt.NDArray[np.int8]
    fired: npt.NDArray[np.bool_]
    distance_m: float
    falls: int
    wci_ms: int
    learning: bool
    cycles: int
    q: npt.NDArray[np.float64] | None = None
    cycle_states: tuple[int, ...] = field(default=())
    #: when learning: Q(IW, a) after every learning step, shape (n_steps, n_actions)
    q_iw_trace: npt.NDArray[np.float64] | None = None
    #: when learning: the WCI (ms) of each action column at every step, shape
    #: (n_steps, n_actions) (constant unless the grid is refined)
    actions_trace: npt.NDArray[np.int32] | None = None

    @property
    def n_ticks(self) -> int:
        return int(self.codes.shape[0])

    @property
    def duration_s(self) -> float:
        return self.n_ticks / self.tick_hz

    @property
    def speed_m_min(self) -> float:
        """Mean speed over the run (m/min)."""
        return 60.0 * self.distance_m / self.duration_s if self.n_ticks else 0.0

    @property
    def walking_quality(self) -> float:
        """The thesis's P = Σ(Forward + Backward) / Σ(all), over all legs and ticks."""
        return walking_quality(self.codes)

    @property
    def learned_wci_ms(self) -> int | None:
        """The WCI of the best action of the IW state, when learning (else None)."""
        return self.wci_ms if self.learning else None

    def greedy_wci_trace(self) -> npt.NDArray[np.int32]:
        """The greedy IW interval (ms) after every learning step, shape (n_steps,).

        Looked up on the grid in force at that step (refinement moves it).
        """
        if self.q_iw_trace is None or self.actions_trace is None:
            raise ClosedLoopError("the run did not learn: it has no learning trace")
        best = np.argmax(self.q_iw_trace, axis=1)
        return np.asarray(self.actions_trace[np.arange(len(best)), best], dtype=np.int32)

    def digest(self) -> str:
        """SHA-256 (hex) of everything the run produced: codes, firings, distance, falls, Q, states.

        Two runs with the same digest walked bit for bit alike; the experiment report records
        it for every run, so a figure cannot depend on where (which process, which machine)
        a run ran.
        """
        h = hashlib.sha256()
        h.update(np.ascontiguousarray(self.codes, dtype=np.int8).tobytes())
        h.update(np.packbits(np.asarray(self.fired, dtype=bool)).tobytes())
        h.update(struct.pack("<dqq", self.distance_m, self.falls, self.n_ticks))
        if self.q is not None:
            h.update(np.ascontiguousarray(self.q, dtype="<f8").tobytes())
        h.update(bytes(self.cycle_states))
        return h.hexdigest()

    def counts(self) -> dict[str, dict[str, int]]:
        """Ticks spent in each behaviour, per leg: ``{leg: {code name: ticks}}``."""
        out: dict[str, dict[str, int]] = {}
        for j, leg in enumerate(LEG_NAMES):
            col = np.bincount(self.codes[:, j].astype(np.intp), minlength=9)
            out[leg] = {CODE_NAMES[c]: int(col[c]) for c in range(9) if col[c]}
        return out

    def summary(self) -> str:
        """A human-readable report of the run."""
        lines = [
            f"terrain {self.terrain}, seed {self.seed}: {self.duration_s:.1f} s "
            f"({self.n_ticks} ticks at {self.tick_hz} Hz, {self.cycles} CPP cycles)",
            f"distance {self.distance_m:.2f} m, speed {self.speed_m_min:.2f} m/min, "
            f"walking quality {100 * self.walking_quality:.1f} %, falls {self.falls}",
        ]
        if self.learning:
            lines.append(f"learned WCI {self.wci_ms} ms")
        else:
            lines.append(f"WCI {self.wci_ms} ms")
        names = CODE_NAMES[1:]
        lines.append("leg  " + " ".join(f"{n:>10}" for n in names))
        for leg, cnt in self.counts().items():
            lines.append(f"{leg:<4} " + " ".join(f"{cnt.get(n, 0):>10}" for n in names))
        return "\n".join(lines)


_MAX_LEG_OUTPUTS = 4096  #: distinct leg output tuples the closed loop maps by identity


def _learn_drives(
    cmd: tuple[Valve, ...], drive_of_id: dict[int, float], keep: list[object]
) -> list[float]:
    """The 16 drives of ``cmd``, checking and remembering each valve object not seen yet."""
    for v in cmd:
        if id(v) not in drive_of_id:
            u = _SIGN[v.mode] * v.duty
            if not -1.0 <= u <= 1.0:
                raise ClosedLoopError(f"valve {v} drives {u!r}, outside -1..1")
            keep.append(v)
            drive_of_id[id(v)] = u
    return [drive_of_id[id(v)] for v in cmd]


def run(
    terrain: Terrain | str = "flat",
    *,
    duration_s: float | None = None,
    cycles: int | None = None,
    wci_ms: int | None = None,
    learn: bool = False,
    seed: int = 0,
    robot: RobotDescription | None = None,
    on_step: Callable[[SimState, StepResult, RobotModel], None] | None = None,
) -> RunResult:
    """Walk the simulated robot under the controller, in process.

    Parameters
    ----------
    terrain
        A terrain or its specification (:func:`~hil.terrain.parse_terrain`).
    duration_s, cycles
        Stop after this much robot time, or after this many CPP firings (learning steps);
        exactly one must be given.
    wci_ms
        Fixed walking cycle interval (default: the robot description's); not with ``learn``.
    learn
        Let the Sarsa learner choose the interval.
    seed
        The model's seed (pot noise, switches, slip, terrain layout) and the learner's.
    robot
        The robot description (default: the packaged thesis robot).
    on_step
        Called after every tick with the sample, the controller's answer and the model
        (for recording); the model must not be modified.

    Raises
    ------
    ClosedLoopError
        Conflicting or out-of-range options.
    """
    if (duration_s is None) == (cycles is None):
        raise ClosedLoopError("give exactly one of duration_s and cycles")
    if learn and wci_ms is not None:
        raise ClosedLoopError("when learning, the learner picks wci_ms: give one or neither")
    robot = robot if robot is not None else load_robot()
    if wci_ms is not None and (problem := robot.wci_problem(wci_ms)) is not None:
        raise ClosedLoopError(f"wci_ms = {wci_ms}: {problem}")
    terr = parse_terrain(terrain, seed) if isinstance(terrain, str) else terrain
    model = RobotModel(robot, terr, seed)
    ctrl = Controller(robot, wci_ms=wci_ms, learn=learn, seed=seed)
    tick_us = 1_000_000 // robot.tick_hz
    if duration_s is not None:
        if not 0.0 < duration_s <= MAX_DURATION_S:
            raise ClosedLoopError(f"duration_s must be within (0, {MAX_DURATION_S}], got "
                                  f"{duration_s}")
        max_ticks = round(duration_s * robot.tick_hz)
        max_fires = -1
    else:
        assert cycles is not None
        if cycles < 1:
            raise ClosedLoopError(f"cycles must be at least 1, got {cycles}")
        max_ticks = -1
        max_fires = cycles + 1  # the first firing starts cycle 1; cycle n ends at firing n+1

    # Drive of each valve object the controller uses, keyed by identity (hashing the
    # dataclass is slow); ``keep`` holds the objects so that their ids stay theirs.
    drive_of_id: dict[int, float] = {}
    # The same for each leg's output tuple (4 drives), when the command is the legs' outputs
    # end to end: the controller's outputs are a few shared tuples (a cap keeps a
    # controller that builds new ones each tick from filling it).
    legwise = ctrl.canonical
    drive_of_leg: dict[int, list[float]] = {}
    keep: list[object] = []
    codes = bytearray()  # 4 codes per tick (int8 0..8)
    fired = bytearray()  # 1 per tick
    fires = 0
    t = 0
    k = 0
    sense = model.sense
    advance = model.advance_unchecked  # each valve's drive is checked once, below
    step = ctrl.step
    command = ctrl.command
    cpp = ctrl.cpp
    learner = ctrl.learner
    q_trace: list[list[float]] = []  # Q(IW, ·) after each learning step
    grid_trace: list[tuple[int, ...]] = []
    sample = _Sample()
    while k != max_ticks:
        if on_step is None:
            sample.adc, sample.di = sense()
            sample.sample_seq = k
            sample.t_us = t
            cmd = command(sample)
            res = None
        else:
            adc, di = sense()
            state = SimState(k, t, adc, di)
            res = step(state)
            cmd = res.command
        cpp_fired = cpp.fired
        if cpp_fired:
            fires += 1
            if learn and fires > 1 and len(learner.history) > len(q_trace):
                q_trace.append(learner.q[IW].tolist())
                grid_trace.append(learner.actions_ms)
            if fires == max_fires:
                break
        try:
            if legwise:
                o0, o1, o2, o3 = ctrl.leg_outputs
                drive = drive_of_leg[id(o0)] + drive_of_leg[id(o1)] + drive_of_leg[id(o2)] + (
                    drive_of_leg[id(o3)])
            else:
                drive = [drive_of_id[id(v)] for v in cmd]
        except KeyError:
            drive = _learn_drives(cmd, drive_of_id, keep)
            if legwise and len(drive_of_leg) < _MAX_LEG_OUTPUTS:
                for o in ctrl.leg_outputs:
                    if id(o) not in drive_of_leg:
                        keep.append(o)
                        drive_of_leg[id(o)] = [drive_of_id[id(v)] for v in o]
        t += tick_us
        advance(t, drive)
        codes.extend(ctrl.codes)
        fired.append(cpp_fired)
        if res is not None:
            assert on_step is not None
            on_step(state, res, model)
        k += 1
    q = np.array(ctrl.learner.q, dtype=np.float64) if learn else None
    wci = ctrl.wci_ms
    if q is not None:  # the greedy action of the IW state, on the grid it was learned on
        wci = ctrl.learner.actions_ms[int(np.argmax(q[IW]))]
    return RunResult(
        terrain=terr.name,
        seed=seed,
        tick_hz=robot.tick_hz,
        codes=np.frombuffer(bytes(codes), dtype=np.int8).reshape(-1, 4).copy(),
        fired=np.frombuffer(bytes(fired), dtype=np.bool_).copy(),
        distance_m=model.distance_m,
        falls=model.falls,
        wci_ms=wci,
        learning=learn,
        cycles=max(0, fires - 1),
        q=q,
        cycle_states=tuple(ctrl.cycle_states),
        q_iw_trace=np.array(q_trace, dtype=np.float64).reshape(-1, len(ctrl.learner.actions_ms))
        if learn else None,
        actions_trace=np.array(grid_trace, dtype=np.int32).reshape(-1, len(ctrl.learner.actions_ms))
        if learn else None,
    )

