"""Forward kinematics of the legs and the cylinder stroke integration."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from hil.model.cylinders import CREEP_PER_LOAD, V_FREE, integrate_strokes, stroke_speed
from hil.model.geometry import BODY_HEIGHT_M, BODY_TOP_M, foot_position, leg_geometry

FRONT = leg_geometry(True)
BACK = leg_geometry(False)
fraction = st.floats(0.0, 1.0)


@given(fraction, fraction, fraction, fraction)
def test_extending_alpha_and_beta_lowers_the_foot(a: float, b: float, g: float, d: float) -> None:
    for geom in (FRONT, BACK):
        lo = min(a, b)
        z_short = foot_position(geom, True, lo * 0.5, lo * 0.5, g, d)[2]
        z_long = foot_position(geom, True, lo * 0.5 + 0.5, lo * 0.5 + 0.5, g, d)[2]
        assert z_long < z_short


def test_a_front_leg_swings_forward_by_extending_gamma_and_a_back_leg_by_contracting() -> None:
    assert foot_position(FRONT, True, 0.6, 0.6, 0.85, 0.5)[0] > foot_position(
        FRONT, True, 0.6, 0.6, 0.15, 0.5)[0]
    assert foot_position(BACK, True, 0.6, 0.6, 0.15, 0.5)[0] > foot_position(
        BACK, True, 0.6, 0.6, 0.85, 0.5)[0]


def test_extending_delta_pushes_the_foot_outward_on_either_side() -> None:
    assert foot_position(FRONT, True, 0.6, 0.6, 0.5, 1.0)[1] > foot_position(
        FRONT, True, 0.6, 0.6, 0.5, 0.0)[1] > 0
    assert foot_position(FRONT, False, 0.6, 0.6, 0.5, 1.0)[1] < foot_position(
        FRONT, False, 0.6, 0.6, 0.5, 0.0)[1] < 0


def test_the_robot_stands_about_73_cm_high_with_its_legs_extended() -> None:
    down = -foot_position(FRONT, True, 1.0, 1.0, 0.5, 0.5)[2]
    assert down + BODY_TOP_M == pytest.approx(BODY_HEIGHT_M, abs=0.03)


def test_the_swing_lift_clears_the_thesis_65_mm_obstacle_limit_but_not_much_more() -> None:
    for geom in (FRONT, BACK):
        lift = foot_position(geom, True, 0.3, 0.3, 0.5, 0.5)[2] - foot_position(
            geom, True, 0.6, 0.6, 0.5, 0.5)[2]
        assert 0.060 < lift < 0.080


def test_the_hip_swing_from_a_to_d_moves_the_foot_about_a_quarter_metre() -> None:
    stride = foot_position(FRONT, True, 0.6, 0.6, 0.85, 0.5)[0] - foot_position(
        FRONT, True, 0.6, 0.6, 0.15, 0.5)[0]
    assert 0.20 < stride < 0.27


def test_a_cylinder_runs_at_its_free_speed_at_full_duty_without_load() -> None:
    assert stroke_speed(1.0, 0.0, 3.0) == pytest.approx(3.0)


def test_half_duty_is_slower_and_stalls_at_half_the_load() -> None:
    assert stroke_speed(0.5, 0.0, 3.0) == pytest.approx(1.5)
    assert stroke_speed(0.5, 0.3, 3.0) < stroke_speed(1.0, 0.3, 3.0)
    assert stroke_speed(0.5, 0.5, 3.0) == 0.0
    assert stroke_speed(1.0, 0.5, 3.0) > 0.0


@given(st.floats(0.05, 1.0), st.floats(0.0, 0.9))
def test_speed_drops_as_the_load_grows(duty: float, load: float) -> None:
    assert stroke_speed(duty, load + 0.05, 1.0) <= stroke_speed(duty, load, 1.0)


def test_a_helping_load_speeds_a_cylinder_up_but_only_so_far() -> None:
    assert 1.0 < stroke_speed(1.0, -0.5, 1.0) <= 1.6
    assert stroke_speed(1.0, -100.0, 1.0) == pytest.approx(1.6)


def test_integration_moves_each_channel_by_its_mode_and_keeps_strokes_within_range() -> None:
    strokes = [0.5] * 16
    drive = [1.0, -1.0, 0.0, 0.5] * 4
    v = [V_FREE[k % 4] for k in range(16)]
    integrate_strokes(strokes, drive, [0.0] * 16, [0.0] * 16, v, 0.01)
    assert strokes[0] > 0.5 > strokes[1]
    assert strokes[2] == 0.5
    for _ in range(1000):
        integrate_strokes(strokes, drive, [0.0] * 16, [0.0] * 16, v, 0.01)
    assert strokes[0] == 1.0 and strokes[1] == 0.0


def test_a_locked_cylinder_creeps_slowly_in_the_direction_of_its_load() -> None:
    strokes = [0.5] * 16
    loads = [0.3] * 16
    integrate_strokes(strokes, [0.0] * 16, loads, [0.0] * 16, [1.0] * 16, 1.0)
    assert strokes[0] == pytest.approx(0.5 - CREEP_PER_LOAD * 0.3)
    assert 0.45 < strokes[0] < 0.5


def test_friction_opposes_motion_in_both_directions() -> None:
    ext = [0.5] * 16
    con = [0.5] * 16
    integrate_strokes(ext, [1.0] * 16, [0.0] * 16, [0.4] * 16, [1.0] * 16, 0.01)
    integrate_strokes(con, [-1.0] * 16, [0.0] * 16, [0.4] * 16, [1.0] * 16, 0.01)
    assert ext[0] - 0.5 == pytest.approx(0.5 - con[0])
    assert ext[0] - 0.5 < 0.01
