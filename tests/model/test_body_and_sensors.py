"""Contact, support, tipping, falls and progression of the body; the tilt switches."""

from __future__ import annotations

import math
import random

import pytest

from hil.model.body import FALL_TILT_DEG, Body, support_plane
from hil.model.sensors import TiltSwitches, pot_noise_table
from hil.terrain import Slope

SQUARE_X = [0.3, 0.3, -0.3, -0.3]  # LF RF LB RB
SQUARE_Y = [0.14, -0.14, 0.14, -0.14]


def feet(e: list[float], x: list[float] | None = None) -> list[tuple[float, float, float]]:
    xs = x if x is not None else SQUARE_X
    return [(xs[i], SQUARE_Y[i], -e[i]) for i in range(4)]


def test_the_body_rests_level_on_four_equal_legs() -> None:
    sp = support_plane(SQUARE_X, SQUARE_Y, [0.5] * 4, 0.0, 0.0)
    assert sp is not None
    z, a, b = sp[0], sp[1], sp[2]
    assert (z, a, b) == pytest.approx((0.5, 0.0, 0.0))
    assert sum(sp[4:]) == pytest.approx(1.0)


def test_a_longer_front_leg_tilts_the_body_onto_three_feet() -> None:
    sp = support_plane(SQUARE_X, SQUARE_Y, [0.52, 0.5, 0.5, 0.5], 0.0, 0.0)
    assert sp is not None
    z, a, b = sp[0], sp[1], sp[2]
    assert z + a * 0.3 + b * 0.14 == pytest.approx(0.52)  # it rests on the raised foot
    assert a >= 0.0 and b >= 0.0 and a + b > 0.0  # tilted away from it
    # ... and on the diagonal opposite it (the COG lies on that diagonal).
    assert sp[3] in (1, 2)


def test_no_triangle_of_feet_holds_a_centre_of_gravity_outside_them() -> None:
    assert support_plane(SQUARE_X, SQUARE_Y, [0.5] * 4, 0.5, 0.0) is None


def test_a_body_standing_on_four_legs_stays_put_and_touches_with_every_foot() -> None:
    body = Body(lambda x, y: 0.0, 0.0, random.Random(0))
    f = feet([0.5] * 4)
    for _ in range(100):
        body.step(f, (0.0, 0.0), 0.005)
    assert body.z == pytest.approx(0.5)
    assert body.contact == [True, True, True, True]
    assert body.falls == 0 and body.x == pytest.approx(0.0)


def test_lifting_a_foot_the_diagonal_cannot_stand_in_for_tips_the_body_ever_faster() -> None:
    body = Body(lambda x, y: 0.0, 0.0, random.Random(0))
    body.step(feet([0.5] * 4), (0.05, 0.05), 0.005)  # COG toward LF
    lifted = feet([0.43, 0.5, 0.5, 0.5])
    tilt = []
    for _ in range(60):
        body.step(lifted, (0.05, 0.05), 0.005)
        tilt.append(math.hypot(body.a, body.b))
    assert tilt[5] - tilt[0] < tilt[30] - tilt[25]  # an inverted pendulum accelerates
    assert not body.contact[0] or body.supported  # it ends resting on the lifted foot
    assert body.falls == 0


def test_a_cog_outside_all_four_feet_makes_the_body_fall_and_the_fall_is_counted() -> None:
    body = Body(lambda x, y: 0.0, 0.0, random.Random(0))
    f = feet([0.5] * 4)
    body.step(f, (0.0, 0.0), 0.005)
    for _ in range(400):
        body.step(f, (0.45, 0.0), 0.005)
    assert body.falls >= 1
    assert math.degrees(math.atan(math.hypot(body.a, body.b))) <= FALL_TILT_DEG


def test_stance_feet_pushing_back_move_the_body_forward_with_some_slip() -> None:
    body = Body(lambda x, y: 0.0, 0.0, random.Random(0))
    xs = list(SQUARE_X)
    body.step(feet([0.5] * 4, xs), (0.0, 0.0), 0.005)
    for _ in range(200):
        xs = [x - 0.0005 for x in xs]  # 0.1 m/s backward relative to the body
        body.step(feet([0.5] * 4, xs), (0.0, 0.0), 0.005)
    assert 0.07 < body.x < 0.1  # 0.1 m pushed, less slip and the body's lag


def test_an_uphill_slope_makes_the_feet_slip_more_than_a_downhill_one() -> None:
    walked = {}
    for deg in (-5.0, 0.0, 3.5):
        body = Body(Slope(deg).height, deg, random.Random(1))
        xs = list(SQUARE_X)
        body.step(feet([0.5] * 4, xs), (0.0, 0.0), 0.005)
        for _ in range(200):
            xs = [x - 0.0005 for x in xs]
            body.step(feet([0.5] * 4, xs), (0.0, 0.0), 0.005)
        walked[deg] = body.x
    assert walked[3.5] < walked[0.0] < walked[-5.0]


def tilt(**kw: float) -> TiltSwitches:
    sw = TiltSwitches(random.Random(0))
    args = {"pitch": 0.0, "roll": 0.0, "vx": 0.0, "vy": 0.0, "impact": 0.0,
            "impact_pitch": 0.0, "impact_roll": 0.0, "dt": 0.005}
    args.update(kw)
    for _ in range(100):
        sw.update(**args)
    return sw


def test_the_front_5_degree_switch_closes_when_the_nose_is_6_degrees_down() -> None:
    assert tilt(pitch=math.radians(-6)).state == 0b01
    assert tilt(pitch=math.radians(-11)).state == 0b11
    assert tilt(pitch=math.radians(-3)).state == 0


def test_each_side_has_its_own_pair_of_switches() -> None:
    assert tilt(pitch=math.radians(6)).state == 0b0100  # back lower
    assert tilt(roll=math.radians(-6)).state == 0b010000  # left lower
    assert tilt(roll=math.radians(6)).state == 0b01000000  # right lower


def test_a_hard_forward_acceleration_closes_a_back_switch_on_a_level_body() -> None:
    sw = TiltSwitches(random.Random(0))
    v = 0.0
    closed = 0
    for _ in range(40):
        v += 1.2 * 0.005  # 1.2 m/s², like the cup of water in a car
        sw.update(0.0, 0.0, v, 0.0, 0.0, 0.0, 0.0, 0.005)
        closed |= sw.state
    assert closed & 0b0100 and not closed & 0b0001


def test_a_switch_has_hysteresis() -> None:
    sw = tilt(pitch=math.radians(-6))
    assert sw.state & 1
    sw.update(math.radians(-sw.thresholds[0] * 180 / math.pi + 0.2), 0, 0, 0, 0, 0, 0, 0.005)
    assert sw.state & 1


def test_pot_noise_is_small_and_seeded() -> None:
    a = pot_noise_table(random.Random(3))
    b = pot_noise_table(random.Random(3))
    assert a == b
    assert max(abs(v) for v in a) < 5.0


def test_a_foot_in_the_air_stops_against_an_obstacle_face_instead_of_climbing_it() -> None:
    from hil.terrain import Obstacle

    box = Obstacle(0.33, 0.6, -0.5, 0.5, 0.10)  # 100 mm high, just ahead of the front feet
    body = Body(box.height, 0.0, random.Random(0))
    body.step(feet([0.5] * 4), (0.0, 0.0), 0.005)
    z0 = body.z
    lifted = [0.43, 0.5, 0.5, 0.5]  # LF up 70 mm: less than the box
    x = list(SQUARE_X)
    x[0] = 0.305
    for _ in range(20):  # LF swings forward (10 mm a step) into the box's face
        x[0] += 0.01
        body.step(feet(lifted, x), (-0.02, -0.03), 0.005)
    assert body.against[0] and not body.contact[0]
    assert body.z == pytest.approx(z0, abs=0.01)  # the body was not lifted onto the box


def test_a_foot_coming_down_onto_an_obstacle_stands_on_it() -> None:
    from hil.terrain import Obstacle

    box = Obstacle(0.2, 0.4, 0.0, 0.3, 0.03)  # 30 mm under LF
    body = Body(box.height, 0.0, random.Random(0))
    e = [0.45, 0.5, 0.5, 0.5]
    for _ in range(40):  # LF extends down onto the box
        e[0] = min(0.47, e[0] + 0.001)
        body.step(feet(e), (0.0, 0.0), 0.005)
    assert body.contact[0] and not body.against[0]


def test_a_leg_pushing_while_the_body_tips_does_not_throw_it_onto_a_far_plane() -> None:
    body = Body(lambda x, y: 0.0, 0.0, random.Random(0))
    cog = (-0.02, -0.03)  # toward RB, outside LF RF LB
    body.step(feet([0.5] * 4), cog, 0.005)
    e = [0.5, 0.5, 0.5, 0.43]  # RB lifted: the body starts to tip toward it
    for _ in range(10):
        body.step(feet(e), cog, 0.005)
    assert body.tip_rate > 0.0
    before = math.hypot(body.a, body.b)
    e[1] = 0.505  # RF pushes
    body.step(feet(e), cog, 0.005)
    assert math.hypot(body.a, body.b) < before + 0.02 and body.falls == 0


def test_a_short_jolt_does_not_carry_the_mercury_across_but_a_sustained_push_does() -> None:
    sw = TiltSwitches(random.Random(0))
    v = 0.0
    closed = 0
    for k in range(60):  # 1.2 m/s² for 40 ms, then coasting
        v += 1.2 * 0.005 if k < 8 else 0.0
        sw.update(0.0, 0.0, v, 0.0, 0.0, 0.0, 0.0, 0.005)
        closed |= sw.state
    assert closed == 0
