"""A Hypothesis state machine driving the controller with random sensor sequences."""

from __future__ import annotations

from hypothesis import settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, initialize, invariant, precondition, rule

from firmware_proto.messages import Valve, ValveMode
from gateway.controller import Controller, StepResult
from gateway.controller.behaviours import BEHAVIOUR_NAMES
from gateway.robot import LEGAL_PSS, load_robot
from tests.controller.toy_plant import Sample

ROBOT = load_robot()
INP = ROBOT.inputs
TILT_10 = (
    (1 << INP.tilt_front_10)
    | (1 << INP.tilt_back_10)
    | (1 << INP.tilt_left_10)
    | (1 << INP.tilt_right_10)
)
DUTIES = {
    ValveMode.LOCK: {0},
    ValveMode.EXTEND: {ROBOT.duty.half, ROBOT.duty.full},
    ValveMode.CONTRACT: {ROBOT.duty.half, ROBOT.duty.full},
}
CODES = {
    "Forward": {4},
    "Backward": {1, 2, 3},
    "Stand": {5},
    "Balance": {6},
    "LegDown": {7},
    "Protect": {8},
}


def safe_posture(adc: tuple[int, ...], leg_index: int) -> bool:
    leg = ROBOT.legs[leg_index]
    g = ROBOT.gait
    tol = g.tolerance
    targets = (g.stance, g.stance, leg.swing_to_gamma(g.safe_swing), g.delta_neutral)
    return all(
        abs(c.to_fraction(adc[c.adc]) - t) <= tol
        for c, t in zip(leg.cylinders, targets, strict=True)
    )


class ControllerMachine(RuleBasedStateMachine):
    def __init__(self) -> None:
        super().__init__()
        self.ctl = Controller(ROBOT, learn=True, seed=1)
        self.seq = 0
        self.last: StepResult | None = None
        self.last_state: Sample | None = None
        self.ticks: list[int] = []

    @initialize(learn=st.booleans(), seed=st.integers(0, 2**32))
    def configure(self, learn: bool, seed: int) -> None:
        self.ctl = Controller(ROBOT, learn=learn, seed=seed)

    @rule(
        jump=st.one_of(st.integers(1, 3), st.integers(40, 130)),
        adc=st.lists(st.integers(0, 1023), min_size=16, max_size=16),
        di=st.integers(0, (1 << 12) - 1),
    )
    def step_random(self, jump: int, adc: list[int], di: int) -> None:
        self._step(jump, tuple(adc), di)

    @rule(jump=st.integers(1, 3), di=st.sampled_from([0, 0xF00, 0x0F0F, 1 << INP.tilt_back_5]))
    @precondition(lambda self: self.last_state is not None)
    def step_same_pose(self, jump: int, di: int) -> None:
        assert self.last_state is not None
        self._step(jump, self.last_state.adc, di)

    @rule()
    def reset(self) -> None:
        self.ctl.reset()
        self.last = None
        self.ticks = []

    def _step(self, jump: int, adc: tuple[int, ...], di: int) -> None:
        self.seq = (self.seq + jump) % 2**32
        state = Sample(self.seq, self.seq * 5000, adc, di)
        self.last = self.ctl.step(state)
        self.last_state = state
        self.ticks.append(self.last.observation.tick)

    @invariant()
    def exactly_one_active_behaviour_per_leg(self) -> None:
        if self.last is None:
            return
        legs = self.last.observation.legs
        assert [leg.leg for leg in legs] == ["LF", "RF", "LB", "RB"]
        for leg in legs:
            assert leg.behaviour_id in BEHAVIOUR_NAMES
            assert BEHAVIOUR_NAMES[leg.behaviour_id] == leg.behaviour
            assert leg.code in CODES[leg.behaviour]
            assert leg.fired & 1  # Stand is always triggered

    @invariant()
    def no_cylinder_is_told_to_extend_and_contract(self) -> None:
        if self.last is None:
            return
        cmd = self.last.command
        assert len(cmd) == 16
        for leg in ROBOT.legs:
            for cyl in leg.cylinders:
                v = cmd[cyl.valve]
                assert isinstance(v, Valve) and v.mode in DUTIES and v.duty in DUTIES[v.mode]

    @invariant()
    def protect_wins_when_triggered(self) -> None:
        if self.last is None or self.last_state is None:
            return
        if self.last_state.di & TILT_10:
            for i, leg in enumerate(self.last.observation.legs):
                assert leg.fired & 32
                # Protect is active, unless it found the leg already in the safe posture
                assert leg.behaviour == "Protect" or safe_posture(self.last_state.adc, i)

    @invariant()
    def the_pss_is_always_legal(self) -> None:
        if self.last is not None:
            assert self.last.observation.pss in LEGAL_PSS

    @invariant()
    def the_wci_stays_within_the_action_range(self) -> None:
        if self.last is None:
            return
        wci = self.last.observation.wci_ms
        if self.ctl.learning:
            lc = ROBOT.learner
            assert lc.action_ms(0) <= wci <= lc.action_ms(lc.n_actions - 1)
            assert wci in self.ctl.learner.actions_ms
        else:
            assert wci == ROBOT.cpp.wci_ms

    @invariant()
    def time_only_moves_forward(self) -> None:
        assert all(a < b for a, b in zip(self.ticks, self.ticks[1:], strict=False))


ControllerMachine.TestCase.settings = settings(
    max_examples=60, stateful_step_count=40, deadline=None
)
TestControllerMachine = ControllerMachine.TestCase
