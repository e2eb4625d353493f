"""The RobotModel as a Plant: channels, calibration, determinism, errors."""

from __future__ import annotations

import pytest

from gateway.robot import load_robot
from hil.exceptions import ModelError
from hil.model.robot import RobotModel
from hil.plant import Plant

ROBOT = load_robot()
LF = ROBOT.leg("LF")
LOCK = [0.0] * 16


def test_the_model_is_a_plant() -> None:
    assert isinstance(RobotModel(ROBOT), Plant)


def test_it_starts_in_the_initial_pss_posture_with_every_foot_down() -> None:
    m = RobotModel(ROBOT)
    adc, di = m.sense()
    for leg in ROBOT.legs:
        assert di >> leg.foot_di & 1
        assert abs(leg.alpha.to_fraction(adc[leg.alpha.adc]) - ROBOT.gait.stance) < 0.01
    # LF is at position a (phase 0), LB at d (phase 3)
    assert abs(LF.gamma_to_swing(LF.gamma.to_fraction(adc[LF.gamma.adc]))) < 0.02
    lb = ROBOT.leg("LB")
    assert abs(lb.gamma_to_swing(lb.gamma.to_fraction(adc[lb.gamma.adc])) - 1.0) < 0.02


def test_extending_a_valve_channel_raises_its_pot_reading() -> None:
    m = RobotModel(ROBOT)
    before = m.sense()[0][LF.delta.adc]
    drive = list(LOCK)
    drive[LF.delta.valve] = 1.0
    m.advance(100_000, drive)
    assert m.sense()[0][LF.delta.adc] > before + 50


def test_lifting_a_leg_opens_its_foot_switch() -> None:
    m = RobotModel(ROBOT)
    drive = list(LOCK)
    drive[LF.alpha.valve] = drive[LF.beta.valve] = -1.0
    m.advance(200_000, drive)
    assert not m.sense()[1] >> LF.foot_di & 1


def test_pot_readings_are_10_bit_counts_with_a_little_noise() -> None:
    m = RobotModel(ROBOT, seed=5)
    readings = {m.sense()[0][LF.delta.adc] for _ in range(200)}
    assert 1 < len(readings) <= 8
    assert all(0 <= r <= 1023 and isinstance(r, int) for r in readings)


def run_ticks(seed: int, n: int = 400) -> list[tuple[tuple[int, ...], int]]:
    m = RobotModel(ROBOT, "uneven", seed=seed)
    out = []
    drive = list(LOCK)
    drive[LF.gamma.valve] = 0.5
    drive[ROBOT.leg("RB").alpha.valve] = -1.0
    for k in range(n):
        m.advance(5000 * (k + 1), drive)
        out.append(m.sense())
    return out


def test_the_same_seed_gives_the_same_run_and_another_seed_another() -> None:
    assert run_ticks(3) == run_ticks(3)
    assert run_ticks(3) != run_ticks(4)


def test_advancing_by_many_small_steps_or_one_big_step_agrees_closely() -> None:
    a = RobotModel(ROBOT)
    b = RobotModel(ROBOT)
    drive = list(LOCK)
    drive[LF.delta.valve] = 1.0
    for k in range(50):
        a.advance(1000 * (k + 1), drive)
    b.advance(50_000, drive)
    assert a.strokes[LF.delta.valve] == pytest.approx(b.strokes[LF.delta.valve], abs=1e-9)


def test_bad_drives_and_time_going_back_are_refused() -> None:
    m = RobotModel(ROBOT)
    with pytest.raises(ModelError, match="16 values"):
        m.advance(1000, [0.0] * 15)
    with pytest.raises(ModelError, match=r"drive\[3\]"):
        m.advance(1000, [0.0, 0.0, 0.0, 1.5] + [0.0] * 12)
    m.advance(5000, LOCK)
    with pytest.raises(ModelError, match="time went back"):
        m.advance(4000, LOCK)


def test_a_snapshot_reports_pose_contacts_and_falls() -> None:
    s = RobotModel(ROBOT).snapshot()
    assert s.contact == (True, True, True, True) and s.falls == 0
    assert abs(s.pitch_deg) < 3 and abs(s.roll_deg) < 3
    assert 0.45 < s.z < 0.6


def _gamma_slope_loads(model: RobotModel) -> list[float]:
    model._set_loads()
    return [abs(model._loads[leg.gamma.valve]) for leg in ROBOT.legs]


def test_uphill_each_stance_gamma_carries_the_slope_by_the_weight_on_its_foot(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import hil.model.robot as robot_module

    m = RobotModel(ROBOT, "slope:4")
    share = m.body.share
    loads = _gamma_slope_loads(m)
    # the derivation: a foot grips by its weight, so the legs' slope loads follow the shares
    assert max(share) - min(share) > 0.02
    heavy, light = share.index(max(share)), share.index(min(share))
    assert loads[heavy] > loads[light]
    # SLOPE_SHARING = 1 (the studies' stand-in for coupled legs) spreads it evenly
    monkeypatch.setattr(robot_module, "SLOPE_SHARING", 1.0)
    even = _gamma_slope_loads(m)
    on_ground = [even[i] for i in range(4) if m.body.contact[i]]
    assert max(on_ground) - min(on_ground) < 1e-12
    assert sum(on_ground) == pytest.approx(sum(loads[i] for i in range(4) if m.body.contact[i]))
