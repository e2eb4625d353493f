"""The controller: four parallel Subsumption objects, the CPP and the learner, one pure step.

``Controller(robot).step(state) -> StepResult`` maps one STATE sample (anything with
``sample_seq``, ``t_us``, ``adc`` and ``di``) to the 16-channel valve command and an
:class:`~gateway.controller.observation.Observation`.  No I/O, clocks or threads: time is the
tick count derived from ``sample_seq`` (a jump of k means k ticks passed), so the same states
and seed always give the same commands and observations.

Per tick, in this order: derive the tick; read the tilt switches (Protect's "not recovered"
timer included); let the CPP fire if the WCI has elapsed — at a firing the cycle just walked
is judged IW / NIW, the learner (if on) makes its Sarsa step and picks the next WCI, and each
leg gets its new phase with the "fired" latch set; refresh each leg's context from the pots
and switches; step the four Subsumption objects LF, RF, LB, RB against that snapshot;
assemble the command; count behaviour codes.

A cycle (between two firings) is **IW** when no leg activated Balance, LegDown or Protect in
it, every leg's walking behaviour scheduled by that cycle's PSS ran to its end within the
cycle, and the cycle's walking quality reached ``learner.iw_quality`` (Stand waiting for the
CPP counts against it, as in the thesis's P).  Otherwise **NIW**.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from firmware_proto.messages import Valve, ValveMode
from gateway.controller.behaviours import LegContext, Out, build_leg
from gateway.controller.cpp import CentralPatternProducer
from gateway.controller.framework import Program, Subsumption
from gateway.controller.learner import IW, NIW, STATE_NAMES, SarsaLearner
from gateway.controller.observation import LegObservation, Observation
from gateway.exceptions import ControllerError
from gateway.robot import N_VALVES, RobotDescription

__all__ = ["Controller", "SensorState", "StepResult"]

_SEQ_MOD = 1 << 32
_SEQ_HALF = _SEQ_MOD // 2
_LOCK = ValveMode.LOCK  #: an enum member looked up once (the lookup is slow in the hot path)


class SensorState(Protocol):
    """What :meth:`Controller.step` reads (``firmware_proto.messages.State`` has it)."""

    @property
    def sample_seq(self) -> int: ...
    @property
    def t_us(self) -> int: ...
    @property
    def adc(self) -> tuple[int, ...]: ...
    @property
    def di(self) -> int: ...


@dataclass(frozen=True, slots=True)
class StepResult:
    command: tuple[Valve, ...]  #: 16 channels, index = valve channel
    observation: Observation


class _LegIO:
    """Precomputed channel numbers and calibration of one leg (hot-path constants)."""

    __slots__ = (
        "adc", "cal", "foot", "high", "low", "name", "p0", "p1", "valves", "x_min", "x_scale"
    )

    def __init__(self, robot: RobotDescription, i: int) -> None:
        leg = robot.legs[i]
        self.name = leg.name
        cyl = leg.cylinders
        self.adc = tuple(c.adc for c in cyl)
        self.x_min = tuple(float(c.raw_min) for c in cyl)
        self.x_scale = tuple(1.0 / (c.raw_max - c.raw_min) for c in cyl)
        self.valves = tuple(c.valve for c in cyl)
        self.foot = 1 << leg.foot_di
        # swing position p = p0 + p1 * (γ stroke), the linear form of leg.gamma_to_swing
        self.p0 = leg.gamma_to_swing(0.0)
        self.p1 = leg.gamma_to_swing(1.0) - self.p0
        # side flags are indexed 0 front, 1 back, 2 left, 3 right
        fb_low, fb_high = (0, 1) if leg.front else (1, 0)
        lr_low, lr_high = (2, 3) if leg.side == "left" else (3, 2)
        self.low = (fb_low, lr_low)
        self.high = (fb_high, lr_high)
        #: the hot path's constants in one tuple: A/D channels, raw minima, 1 / spans of
        #: α β γ δ, the swing's linear form, the foot bit
        self.cal: tuple[int, int, int, int, float, float, float, float, float, float, float,
                        float, float, float, int] = (
            *self.adc, *self.x_min, *self.x_scale, self.p0, self.p1, self.foot
        )  # type: ignore[assignment]

    def corner(self, sides: tuple[bool, bool, bool, bool]) -> int:
        """+1 if this leg's corner is low, -1 if high, 0 if level or ambiguous."""
        lo, hi = self.low, self.high
        score = sides[lo[0]] + sides[lo[1]] - sides[hi[0]] - sides[hi[1]]
        return 1 if score > 0 else -1 if score < 0 else 0


class Controller:
    """The walking controller of the thesis robot.

    Parameters
    ----------
    robot
        The robot description.
    wci_ms
        The walking cycle interval when not learning (default: ``robot.cpp.wci_ms``).
    learn
        Run the Sarsa learner (default: ``robot.learner.enabled``).  While learning the
        learner picks every interval and ``wci_ms`` is not used.
    seed
        The learner's RNG seed (default: ``robot.learner.seed``).
    """

    def __init__(
        self,
        robot: RobotDescription,
        *,
        wci_ms: int | None = None,
        learn: bool | None = None,
        seed: int | None = None,
    ) -> None:
        self.robot = robot
        self.learning = robot.learner.enabled if learn is None else bool(learn)
        self.fixed_wci_ms = robot.cpp.wci_ms if wci_ms is None else int(wci_ms)
        problem = robot.wci_problem(self.fixed_wci_ms)
        if problem is not None:
            raise ControllerError(f"wci_ms = {wci_ms}: {problem}")
        self.learner = SarsaLearner(robot.learner, seed=seed)
        self.cpp = CentralPatternProducer(robot.cpp.initial_pss)
        self.legs: tuple[Subsumption[LegContext, Out], ...] = tuple(
            build_leg(robot, leg) for leg in robot.legs
        )
        self.contexts: tuple[LegContext, ...] = ()
        self._io = tuple(_LegIO(robot, i) for i in range(len(robot.legs)))
        inp = robot.inputs
        self._side_masks = (
            (1 << inp.tilt_front_5) | (1 << inp.tilt_front_10),
            (1 << inp.tilt_back_5) | (1 << inp.tilt_back_10),
            (1 << inp.tilt_left_5) | (1 << inp.tilt_left_10),
            (1 << inp.tilt_right_5) | (1 << inp.tilt_right_10),
        )
        self._tilt_any = sum(self._side_masks)
        self._tilt_10 = (
            (1 << inp.tilt_front_10)
            | (1 << inp.tilt_back_10)
            | (1 << inp.tilt_left_10)
            | (1 << inp.tilt_right_10)
        )
        self._recover_ticks = robot.ticks(robot.timeouts.recover)
        self._stall_move = robot.gait.stall_move
        self._lock = Valve(ValveMode.LOCK, 0)
        self._n_adc = 1 + max(a for io in self._io for a in io.adc)
        #: the valve channels are LF α β γ δ, RF …, LB …, RB … (0..15): the command is the
        #: four legs' outputs end to end
        self._canonical = tuple(v for io in self._io for v in io.valves) == tuple(
            range(N_VALVES)
        )
        #: tilt bits of STATE.di -> each leg's corner sign (a function of the switches alone)
        self._corners: dict[int, tuple[int, ...]] = {}
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Back to the state before the first sample (learner, CPP, legs, counters)."""
        self.learner.reset()
        self.cpp.reset()
        for sub in self.legs:
            sub.reset()
        self.contexts = tuple(LegContext() for _ in self.legs)
        self._last_seq: int | None = None
        self.tick = -1  #: controller time in ticks (0 at the first sample)
        self._tilt_since = -1
        self._wci_ms = self.learner.wci_ms if self.learning else self.fixed_wci_ms
        self._cmd: list[Valve] = [self._lock] * N_VALVES
        lock4 = (self._lock,) * 4
        #: each leg's last output (α, β, γ, δ), LF RF LB RB
        self._outs: list[tuple[Valve, ...]] = [lock4] * len(self.legs)
        self._obs_cache: tuple[dict[tuple[object, ...], LegObservation], ...] = tuple(
            {} for _ in self.legs
        )
        #: per leg (LF, RF, LB, RB), ticks per table 6.1 code (index = code)
        self.leg_counts: tuple[list[int], ...] = tuple([0] * 9 for _ in self.legs)
        #: per leg, what :meth:`command` reads: index, Subsumption, its executor, context,
        #: calibration (``_LegIO.cal``) and code counts, gathered once (the hot path)
        self._hot = tuple(
            (i, sub, sub.executor, ctx, io.cal, counts)
            for i, (sub, ctx, io, counts) in enumerate(
                zip(self.legs, self.contexts, self._io, self.leg_counts, strict=True)
            )
        )
        self._cycle_walk = 0
        self._cycle_total = 0
        self._cycle_assist = False
        self._cycles = 0
        self.cycle_states: list[int] = []  #: IW / NIW of every completed cycle
        self._state_name: str | None = None
        self._reward: int | None = None
        self._q_changed = False
        self._last_seq_value = 0
        #: the table 6.1 code of each leg (LF RF LB RB) after the last step
        self.codes: list[int] = [0, 0, 0, 0]

    @property
    def canonical(self) -> bool:
        """Whether the command is the legs' outputs end to end (LF α β γ δ, RF …, LB …, RB …)."""
        return self._canonical

    @property
    def leg_outputs(self) -> list[tuple[Valve, ...]]:
        """Each leg's output (α, β, γ, δ) of the last command, LF RF LB RB (do not modify).

        An output that does not change from tick to tick is the same tuple object.
        """
        return self._outs

    @property
    def wci_ms(self) -> int:
        """The walking cycle interval in force (ms)."""
        return self._wci_ms

    @property
    def counts(self) -> list[int]:
        """Leg-ticks per table 6.1 code over all legs (index = code), from :attr:`leg_counts`."""
        return [sum(col) for col in zip(*self.leg_counts, strict=True)]

    @property
    def walking_quality(self) -> float:
        """P over every step so far (0.0 before the first step)."""
        c = self.counts
        total = sum(c)
        return (c[1] + c[2] + c[3] + c[4]) / total if total else 0.0

    # ------------------------------------------------------------------ learning
    def _judge_cycle(self) -> int:
        ok = (
            not self._cycle_assist
            and all(c.completed for c in self.contexts)
            and self._cycle_total > 0
            and self._cycle_walk >= self.robot.learner.iw_quality * self._cycle_total
        )
        return IW if ok else NIW

    def _on_fire(self, now: int) -> bool:
        """The CPP fired at ``now``: judge the cycle, learn, schedule. True if Q changed."""
        q_changed = False
        if self._cycles > 0:
            state = self._judge_cycle()
            self.cycle_states.append(state)
            self._state_name = STATE_NAMES[state]
            self._reward = 1 if state == IW else -1
            if self.learning:
                q_changed = not self.learner.frozen
                self.learner.learn(state)
                self._wci_ms = self.learner.wci_ms
        elif self.learning:
            q_changed = True  # publish the initial table with the first firing
        self._cycles += 1
        self._cycle_walk = self._cycle_total = 0
        self._cycle_assist = False
        self.cpp.schedule(now, self.robot.ticks(self._wci_ms))
        phases = self.cpp.phases
        for i, ctx in enumerate(self.contexts):
            ctx.phase = phases[i]
            ctx.owed = True
            ctx.completed = False
            ctx.cycle += 1
        return q_changed

    # ------------------------------------------------------------------ the step
    def step(self, state: SensorState) -> StepResult:
        """Answer one STATE sample with the command and the observation."""
        cmd = self.command(state)
        learning = self.learning
        lrn = self.learner
        obs_legs = []
        for sub, ctx, io, cache in zip(
            self.legs, self.contexts, self._io, self._obs_cache, strict=True
        ):
            ex = sub.executor
            prog = ex.program
            key = (sub.active, prog, ex.index, ctx.phase, sub.fired)
            lo_obs = cache.get(key)
            if lo_obs is None:
                lo_obs = cache[key] = self._leg_observation(io.name, sub, prog, ctx.phase)
            obs_legs.append(lo_obs)
        obs = Observation(
            self.tick,
            self._last_seq_value,
            tuple(obs_legs),
            self.cpp.fired,
            self.cpp.pss,
            self._wci_ms,
            self._state_name,
            lrn.action if learning else None,
            self._reward,
            tuple(tuple(row) for row in lrn.q.tolist()) if self._q_changed else None,
        )
        return StepResult(cmd, obs)

    def command(self, state: SensorState) -> tuple[Valve, ...]:
        """:meth:`step` without building the observation: the 16-channel command only.

        The same work as :meth:`step` (which calls it), for callers that need only the
        command and the behaviour codes (the in-process closed loop): afterwards
        :attr:`codes` holds the table 6.1 code of each leg (LF RF LB RB) and
        ``cpp.fired`` whether the CPP fired.
        """
        seq = state.sample_seq
        last = self._last_seq
        if last is None:
            now = 0
            dt = 1
        else:
            jump = (seq - last) % _SEQ_MOD
            if jump == 0 or jump >= _SEQ_HALF:
                raise ControllerError(
                    f"sample_seq {seq} after {last}: samples must move forward"
                    " (call reset() after a device restart)"
                )
            now = self.tick + jump
            dt = jump
        adc = state.adc
        if len(adc) < self._n_adc:
            raise ControllerError(f"state has {len(adc)} A/D values, need {self._n_adc}")
        di = state.di
        self._last_seq = seq
        self.tick = now

        # ---- tilt switches, Protect's trigger
        tbits = di & self._tilt_any
        tilt = tbits != 0
        if tilt:
            if self._tilt_since < 0:
                self._tilt_since = now
            protect = (di & self._tilt_10) != 0 or now - self._tilt_since >= self._recover_ticks
        else:
            self._tilt_since = -1
            protect = False
        corners = self._corners.get(tbits)
        if corners is None:
            m = self._side_masks
            sides = (di & m[0] != 0, di & m[1] != 0, di & m[2] != 0, di & m[3] != 0)
            corners = self._corners[tbits] = tuple(io.corner(sides) for io in self._io)

        # ---- CPP and learner
        fired = self.cpp.tick(now)
        q_changed = self._on_fire(now) if fired else False

        # ---- the four Subsumption objects
        outs = self._outs
        stall_move = self._stall_move
        lock = _LOCK

        codes = [0, 0, 0, 0]
        walk = 0
        assist = False
        for i, sub, ex, ctx, cal, counts in self._hot:
            ia, ib, ig, id_, ma, mb, mg, md, ka, kb, kg, kd, p0, p1, foot = cal
            a = (adc[ia] - ma) * ka
            b = (adc[ib] - mb) * kb
            g = (adc[ig] - mg) * kg
            d = (adc[id_] - md) * kd
            ctx.a = 0.0 if a < 0.0 else 1.0 if a > 1.0 else a
            ctx.b = 0.0 if b < 0.0 else 1.0 if b > 1.0 else b
            ctx.g = g = 0.0 if g < 0.0 else 1.0 if g > 1.0 else g
            ctx.d = 0.0 if d < 0.0 else 1.0 if d > 1.0 else d
            ctx.p = p = p0 + p1 * g
            dp = p - ctx.p_ref
            if dp > stall_move or dp < -stall_move:
                ctx.p_ref = p
                ctx.still = 0
            elif outs[i][2].mode is not lock:
                # Only the ticks γ was driven (last tick's command) count toward a stall:
                # a push held by its pace or interrupted by Balance / LegDown is not weak.
                ctx.still += dt
            ctx.pushed += dt
            ctx.foot = (di & foot) != 0
            ctx.tilt = tilt
            ctx.corner = corners[i]
            ctx.protect = protect

            outs[i] = sub.step(ctx, now)

            # the table 6.1 code, as _leg_observation gives it
            prog = ex.program
            code = 0 if prog is None or sub.active is None else prog.tag
            codes[i] = code
            counts[code] += 1
            if 1 <= code <= 4:
                walk += 1
            elif code >= 6:
                assist = True
        self._cycle_walk += walk
        self._cycle_total += 4
        if assist:
            self._cycle_assist = True
        self.codes = codes
        self._q_changed = q_changed
        self._last_seq_value = seq
        if self._canonical:
            o0, o1, o2, o3 = outs
            return o0 + o1 + o2 + o3
        cmd = self._cmd
        for io, out in zip(self._io, outs, strict=True):
            v = io.valves
            cmd[v[0]], cmd[v[1]], cmd[v[2]], cmd[v[3]] = out
        return tuple(cmd)

    @staticmethod
    def _leg_observation(
        name: str,
        sub: Subsumption[LegContext, Out],
        prog: Program[LegContext, Out] | None,
        phase: int,
    ) -> LegObservation:
        active = sub.active
        if active is None or prog is None:
            return LegObservation(name, "", 0, phase, 0, sub.fired, "", -1)
        idx = sub.executor.index
        return LegObservation(
            name, active.name, active.id, phase, prog.tag, sub.fired, prog.stages[idx].name, idx
        )
