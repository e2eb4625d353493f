"""The whole controller step: time, CPP, commands, observations, learning, determinism."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest

from firmware_proto.messages import LOCKED, DeviceState, State, StateFlags, Valve, ValveMode
from gateway.controller import Controller, Observation, StepResult, walking_quality
from gateway.exceptions import ControllerError
from gateway.robot import RobotDescription, load_robot
from tests.controller.toy_plant import Sample, ToyPlant

ROBOT = load_robot()


def sample(
    seq: int,
    *,
    swing: dict[str, float] | None = None,
    feet: bool = True,
    di: int = 0,
    robot: RobotDescription = ROBOT,
) -> Sample:
    """All legs standing at the given swing positions (default: their 0321 positions)."""
    g = robot.gait
    swing = swing or {"LF": g.a, "LB": g.d, "RF": g.c, "RB": g.b}
    adc = [0] * 16
    bits = di
    for leg in robot.legs:
        strokes = (g.stance, g.stance, leg.swing_to_gamma(swing[leg.name]), g.delta_neutral)
        for cyl, s in zip(leg.cylinders, strokes, strict=True):
            adc[cyl.adc] = cyl.to_raw(s)
        if feet:
            bits |= 1 << leg.foot_di
    return Sample(seq, seq * 5000, tuple(adc), bits)


def closed_loop(
    ticks: int,
    *,
    learn: bool = False,
    disturb: float = 0.004,
    seed: int = 3,
    wci_ms: int | None = None,
) -> tuple[list[Sample], list[StepResult], Controller]:
    ctl = Controller(ROBOT, learn=learn, wci_ms=wci_ms)
    plant = ToyPlant(ROBOT, disturb=disturb, seed=seed)
    states, results = [], []
    for _ in range(ticks):
        s = plant.sample()
        r = ctl.step(s)
        plant.apply(r.command)
        states.append(s)
        results.append(r)
    return states, results, ctl


def test_the_first_step_fires_the_cpp_and_starts_the_0321_behaviours() -> None:
    ctl = Controller(ROBOT)
    obs = ctl.step(sample(7)).observation
    assert obs.cpp_fired and obs.pss == "0321" and obs.tick == 0 and obs.sample_seq == 7
    by_leg = {leg.leg: leg for leg in obs.legs}
    assert [leg.leg for leg in obs.legs] == ["LF", "RF", "LB", "RB"]
    assert (by_leg["LF"].behaviour, by_leg["LF"].code, by_leg["LF"].stage) == (
        "Forward",
        4,
        "prepare",
    )
    assert (by_leg["LB"].behaviour, by_leg["LB"].phase, by_leg["LB"].code) == ("Backward", 3, 3)
    assert (by_leg["RF"].phase, by_leg["RF"].code) == (2, 2)
    assert (by_leg["RB"].phase, by_leg["RB"].code) == (1, 1)
    assert by_leg["LF"].fired == 1 | 4 and by_leg["LF"].behaviour_id == 4


def test_the_command_maps_each_cylinder_to_its_valve_channel() -> None:
    ctl = Controller(ROBOT)
    cmd = ctl.step(sample(0)).command
    assert len(cmd) == 16 and all(isinstance(v, Valve) for v in cmd)
    lf = ROBOT.leg("LF")
    full = Valve(ValveMode.EXTEND, ROBOT.duty.full)
    assert [cmd[c.valve] for c in lf.cylinders] == [full, full, Valve(ValveMode.LOCK, 0), full]
    lb = ROBOT.leg("LB")  # Backward@3 of a back leg: γ extends at half duty
    assert cmd[lb.gamma.valve] == Valve(ValveMode.EXTEND, ROBOT.duty.half)


def test_the_cpp_fires_every_wci_in_ticks_and_advances_the_pss() -> None:
    ctl = Controller(ROBOT, wci_ms=480)
    fired = []
    for seq in range(400):
        obs = ctl.step(sample(seq)).observation
        if obs.cpp_fired:
            fired.append((obs.tick, obs.pss))
    assert fired == [(0, "0321"), (96, "3210"), (192, "2103"), (288, "1032"), (384, "0321")]
    assert ctl.wci_ms == 480


def test_a_sample_seq_jump_advances_time_by_the_jump_and_wraps_at_32_bits() -> None:
    ctl = Controller(ROBOT)
    ctl.step(sample(2**32 - 3))
    obs = ctl.step(sample(2**32 - 1)).observation
    assert obs.tick == 2
    obs = ctl.step(sample(97)).observation  # wrapped: 2 + 98
    assert obs.tick == 100 and obs.cpp_fired and obs.pss == "3210"


def test_samples_must_move_forward() -> None:
    ctl = Controller(ROBOT)
    ctl.step(sample(10))
    with pytest.raises(ControllerError, match="must move forward"):
        ctl.step(sample(10))
    with pytest.raises(ControllerError, match="must move forward"):
        ctl.step(sample(9))


def test_a_state_with_too_few_adc_values_is_rejected() -> None:
    with pytest.raises(ControllerError, match="A/D values"):
        Controller(ROBOT).step(Sample(0, 0, (0,) * 8, 0))


def test_a_firmware_state_message_is_accepted_as_is() -> None:
    s = sample(0)
    msg = State(
        t_us=s.t_us,
        sample_seq=0,
        adc=s.adc,
        di=s.di,
        cmd_seq=0,
        cmd_t_us=0,
        applied=LOCKED,
        state=DeviceState.ARMED,
        flags=StateFlags.NONE,
    )
    assert Controller(ROBOT).step(msg) == Controller(ROBOT).step(s)


def test_a_10_degree_switch_puts_every_leg_into_protect_at_once() -> None:
    ctl = Controller(ROBOT)
    ctl.step(sample(0))
    obs = ctl.step(sample(1, di=1 << ROBOT.inputs.tilt_left_10)).observation
    assert [leg.behaviour for leg in obs.legs] == ["Protect"] * 4
    assert all(leg.code == 8 and leg.fired & 32 for leg in obs.legs)


def test_a_5_degree_tilt_not_recovered_in_time_triggers_protect() -> None:
    ctl = Controller(ROBOT)
    recover = ROBOT.ticks(ROBOT.timeouts.recover)
    tilt = 1 << ROBOT.inputs.tilt_front_5
    ctl.step(sample(0))
    for seq in range(1, recover + 1):
        obs = ctl.step(sample(seq, di=tilt)).observation
        assert "Protect" not in {leg.behaviour for leg in obs.legs}
        assert {leg.behaviour for leg in obs.legs} == {"Balance"}
    obs = ctl.step(sample(recover + 1, di=tilt)).observation
    assert {leg.behaviour for leg in obs.legs} == {"Protect"}


def test_balance_levels_a_nose_down_body_with_the_front_legs_up_and_back_legs_down() -> None:
    ctl = Controller(ROBOT)
    cmd = ctl.step(sample(0, di=1 << ROBOT.inputs.tilt_front_5)).command
    half = ROBOT.duty.half
    for leg in ROBOT.legs:
        mode = ValveMode.EXTEND if leg.front else ValveMode.CONTRACT
        assert cmd[leg.alpha.valve] == cmd[leg.beta.valve] == Valve(mode, half)


def test_a_lifted_foot_under_tilt_triggers_legdown() -> None:
    ctl = Controller(ROBOT)
    obs = ctl.step(sample(0, feet=False, di=1 << ROBOT.inputs.tilt_right_5)).observation
    assert {leg.behaviour for leg in obs.legs} == {"LegDown"}


def test_the_same_states_and_seed_give_the_same_commands_and_observations_bit_for_bit() -> None:
    states, results, _ = closed_loop(3000, learn=True, disturb=0.01)
    again = Controller(ROBOT, learn=True)
    replayed = [again.step(s) for s in states]
    assert replayed == results
    blob = json.dumps([r.observation.to_dict() for r in results])
    blob2 = json.dumps([r.observation.to_dict() for r in replayed])
    assert blob == blob2
    codes = {c for r in results for c in r.observation.codes}
    assert {1, 2, 3, 4, 5, 6} <= codes  # the sequence exercises walking and balancing


def test_a_different_seed_changes_what_the_learner_does() -> None:
    states, results, _ = closed_loop(2000, learn=True)
    other = Controller(ROBOT, learn=True, seed=12345)
    assert [other.step(s).observation.wci_ms for s in states] != [
        r.observation.wci_ms for r in results
    ]


def test_reset_replays_the_same_sequence() -> None:
    states, results, ctl = closed_loop(800, learn=True)
    ctl.reset()
    assert [ctl.step(s) for s in states] == results


def test_observations_are_json_plain_data() -> None:
    _, results, _ = closed_loop(300, learn=True)
    first = results[0].observation
    d = first.to_dict()
    assert json.loads(json.dumps(d)) == d
    assert isinstance(first, Observation)
    assert d["q"] == [[0.0] * 10, [0.0] * 10] and d["learner_action"] is not None
    assert d["legs"][0]["behaviour"] == "Forward"


def test_the_q_table_is_published_only_when_it_changes() -> None:
    _, results, ctl = closed_loop(1500, learn=True)
    published = [r.observation for r in results if r.observation.q is not None]
    firings = [r.observation for r in results if r.observation.cpp_fired]
    assert [o.tick for o in published] == [o.tick for o in firings]
    assert np.array_equal(np.array(published[-1].q), ctl.learner.q)
    assert len(ctl.learner.history) == len(firings) - 1


def test_while_learning_the_wci_is_always_one_of_the_actions() -> None:
    _, results, ctl = closed_loop(4000, learn=True)
    actions = set(ctl.learner.actions_ms)
    wcis = {r.observation.wci_ms for r in results}
    assert wcis <= actions and len(wcis) > 1
    fires = [r.observation.tick for r in results if r.observation.cpp_fired]
    gaps = {b - a for a, b in itertools.pairwise(fires)}
    assert gaps <= {ROBOT.ticks(ms) for ms in actions}


def test_without_learning_the_cycles_are_still_judged_but_not_learnt() -> None:
    _, results, ctl = closed_loop(1000)
    last = results[-1].observation
    assert last.learner_action is None and last.q is None
    assert last.learner_state in ("IW", "NIW") and last.learner_reward in (1, -1)
    assert not ctl.learner.history and not ctl.learner.q.any()


def test_a_cycle_with_an_assisting_reflex_is_never_ideal_walking() -> None:
    _, results, ctl = closed_loop(6000, disturb=0.003, wci_ms=480)
    cycles: list[list[tuple[int, ...]]] = []
    for r in results:
        if r.observation.cpp_fired:
            cycles.append([])
        cycles[-1].append(r.observation.codes)
    judged = ctl.cycle_states
    assert len(judged) == len(cycles) - 1
    assert 0 in judged and 1 in judged  # both IW and NIW occur
    for codes, state in zip(cycles, judged, strict=False):
        assisted = any(c >= 6 for row in codes for c in row)
        quality = walking_quality(np.array(codes))
        if state == 0:
            assert not assisted and quality >= ROBOT.learner.iw_quality
        if assisted or quality < ROBOT.learner.iw_quality:
            assert state == 1


def test_walking_quality_counter_matches_the_function_over_the_observations() -> None:
    _, results, ctl = closed_loop(2000)
    codes = np.array([r.observation.codes for r in results])
    assert codes.shape == (2000, 4)
    assert ctl.walking_quality == pytest.approx(walking_quality(codes))
    assert sum(ctl.counts) == codes.size
    assert 0.3 < ctl.walking_quality < 1.0


def test_walking_quality_is_forward_plus_backward_over_all() -> None:
    codes = np.array([[1, 2, 3, 4], [5, 6, 7, 8], [4, 4, 5, 5]])
    assert walking_quality(codes) == pytest.approx(6 / 12)
    with pytest.raises(ControllerError, match="shape"):
        walking_quality(np.array([1, 2, 3]))
    with pytest.raises(ControllerError, match="undefined"):
        walking_quality(np.zeros((0, 4), dtype=int))
    with pytest.raises(ControllerError, match=r"0\.\.8"):
        walking_quality(np.array([[9, 1, 1, 1]]))
    with pytest.raises(ControllerError, match="integers"):
        walking_quality(np.array([[1.0, 1, 1, 1]]))


def test_the_wci_option_must_be_within_one_tick_and_the_robot_files_limit() -> None:
    for wci in (0, 4, 60_001):
        with pytest.raises(ControllerError, match=r"must be within 5\.\.60000 ms"):
            Controller(ROBOT, wci_ms=wci)
    assert Controller(ROBOT, wci_ms=5).wci_ms == 5


def test_a_walking_start_drives_valves_rather_than_locking_them_all() -> None:
    used = {c.valve for leg in ROBOT.legs for c in leg.cylinders}
    assert used == set(range(16))
    assert Controller(ROBOT).step(sample(0)).command != LOCKED


def test_time_comes_from_the_sample_sequence_not_the_device_timestamp() -> None:
    states, results, _ = closed_loop(600)
    skewed = [Sample(s.sample_seq, s.t_us * 3 + 17, s.adc, s.di) for s in states]
    again = Controller(ROBOT)
    assert [again.step(s) for s in skewed] == results


def test_a_wci_too_short_for_the_steps_is_never_ideal_walking_despite_high_quality() -> None:
    _, _, short = closed_loop(3000, disturb=0.0, wci_ms=350)
    assert short.walking_quality > 0.85 and set(short.cycle_states) == {1}
    _, _, fitting = closed_loop(3000, disturb=0.0, wci_ms=480)
    # ideal walking once the legs have found their phases (the start-up cycles are not)
    assert set(fitting.cycle_states[5:]) == {0}
    _, _, long = closed_loop(3000, disturb=0.0, wci_ms=600)  # legs stand too long
    assert long.walking_quality < 0.7 and set(long.cycle_states) == {1}


def test_each_leg_counts_the_ticks_its_push_drove_without_moving_the_swing() -> None:
    ctl = Controller(ROBOT)
    for k in range(5):
        ctl.step(sample(k))
    # Standing still; the walking behaviours restarted the count when they took over.
    # LF's Forward prepare holds γ locked, so its count does not run; the pushes' does.
    assert [c.still for c in ctl.contexts] == [0, 4, 4, 4]
    ctl.step(sample(7))  # a jump of three samples is three ticks
    assert [c.still for c in ctl.contexts] == [0, 7, 7, 7]
    moved = {"LF": ROBOT.gait.a, "LB": ROBOT.gait.d - 2 * ROBOT.gait.stall_move,
             "RF": ROBOT.gait.c, "RB": ROBOT.gait.b}
    ctl.step(sample(8, swing=moved))
    assert [c.still for c in ctl.contexts] == [0, 8, 0, 8]  # LF RF LB RB: LB moved


def test_a_push_held_by_balance_is_not_judged_stalled_but_a_weak_one_is() -> None:
    ctl = Controller(ROBOT)
    stall = ROBOT.ticks(ROBOT.timeouts.stall)
    tilt = 1 << ROBOT.inputs.tilt_back_5
    seq = 0
    for _ in range(3):  # the pushes start
        ctl.step(sample(seq))
        seq += 1
    for _ in range(stall + 20):  # a long Balance: every γ locked, nothing moves
        obs = ctl.step(sample(seq, di=tilt)).observation
        seq += 1
        assert {leg.behaviour for leg in obs.legs} == {"Balance"}
    obs = ctl.step(sample(seq)).observation  # the tilt clears: the pushes go on
    seq += 1
    pushes = {leg.leg for leg in obs.legs if leg.behaviour == "Backward"}
    assert pushes == {"RF", "LB", "RB"}
    for _ in range(stall):  # driven, but the swing does not move: no strength left
        obs = ctl.step(sample(seq)).observation
        seq += 1
    assert {leg.leg for leg in obs.legs if leg.behaviour == "Stand"} >= pushes
