"""The framework is generic: the thesis's robot-car example (5.2.2) built on it.

Behaviours align, forward, turn, avoid, backward, approach, escape drive two wheel speeds.
The masks are deliberately not a total order: turn and approach cannot suppress each other,
so whichever became active first keeps the car.
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass

import gateway.controller.framework as framework
from gateway.controller.framework import Action, Behaviour, Executor, Program, Stage, Subsumption

Wheels = tuple[float, float]


@dataclass
class Car:
    obstacle_cm: float = 500.0
    bumper: bool = False
    heading_error_deg: float = 0.0
    target_cm: float = 1000.0
    stuck_ticks: int = 0


FORWARD, ALIGN, APPROACH, TURN, AVOID, BACKWARD, ESCAPE = 1, 2, 4, 8, 16, 32, 64


def const(w: Wheels):  # type: ignore[no-untyped-def]
    return lambda c: w


def build_car() -> Subsumption[Car, Wheels]:
    def one(name: str, out: Wheels, done, ticks: int) -> Program[Car, Wheels]:  # type: ignore[no-untyped-def]
        return Program(name, (Stage(name, const(out), done, ticks),))

    forward = one("cruise", (1.0, 1.0), None, 10)
    align = Action(
        (
            one("align-left", (-0.5, 0.5), lambda c: abs(c.heading_error_deg) < 3, 50),
            one("align-right", (0.5, -0.5), lambda c: abs(c.heading_error_deg) < 3, 50),
        ),
        lambda c: 0 if c.heading_error_deg < 0 else 1,
    )
    approach = Program(
        "approach",
        (
            Stage("creep", const((0.3, 0.3)), lambda c: c.target_cm < 5, 200),
            Stage("stop", const((0.0, 0.0)), None, 5),
        ),
    )
    turn = one("steer", (0.2, 0.8), lambda c: c.obstacle_cm >= 60, 100)
    avoid = one("spin", (-0.6, 0.6), lambda c: c.obstacle_cm >= 30, 100)
    backward = Program(
        "back-off",
        (
            Stage("reverse", const((-0.5, -0.5)), None, 5),
            Stage("pivot", const((-0.5, 0.5)), None, 3),
        ),
    )
    escape = Program(
        "escape",
        (
            Stage("rock", const((-1.0, -1.0)), None, 10),
            Stage("twist", const((1.0, -1.0)), None, 10),
        ),
    )
    behaviours = (
        Behaviour("forward", FORWARD, 0, lambda c: True, Action(forward)),
        Behaviour("align", ALIGN, FORWARD, lambda c: abs(c.heading_error_deg) > 10, align),
        Behaviour(
            "approach", APPROACH, FORWARD | ALIGN, lambda c: c.target_cm < 50, Action(approach)
        ),
        Behaviour("turn", TURN, FORWARD | ALIGN, lambda c: c.obstacle_cm < 40, Action(turn)),
        Behaviour(
            "avoid",
            AVOID,
            FORWARD | ALIGN | APPROACH | TURN,
            lambda c: c.obstacle_cm < 15,
            Action(avoid),
        ),
        Behaviour("backward", BACKWARD, 31, lambda c: c.bumper, Action(backward)),
        Behaviour("escape", ESCAPE, 63, lambda c: c.stuck_ticks >= 20, Action(escape)),
    )
    return Subsumption("car", behaviours, Executor((0.0, 0.0)))


def run(car: Subsumption[Car, Wheels], sensors: Car, start: int, ticks: int) -> list[Wheels]:
    return [car.step(sensors, t) for t in range(start, start + ticks)]


def test_the_framework_module_knows_nothing_of_legs_or_robots() -> None:
    source = inspect.getsource(framework)
    for word in ("import gateway.robot", "from gateway.robot", "firmware_proto", "Valve"):
        assert word not in source


def test_the_car_cruises_when_nothing_is_sensed() -> None:
    car = build_car()
    assert set(run(car, Car(), 0, 25)) == {(1.0, 1.0)}
    assert car.active is not None and car.active.name == "forward"


def test_the_car_aligns_toward_the_side_of_its_heading_error_until_aligned() -> None:
    car = build_car()
    s = Car(heading_error_deg=-30)
    assert run(car, s, 0, 3) == [(-0.5, 0.5)] * 3
    s.heading_error_deg = 2
    assert run(car, s, 3, 1) == [(1.0, 1.0)]
    s.heading_error_deg = 25
    assert run(car, s, 4, 1) == [(0.5, -0.5)]


def test_an_obstacle_makes_the_car_turn_then_avoid_when_closer() -> None:
    car = build_car()
    s = Car(obstacle_cm=35)
    assert run(car, s, 0, 2) == [(0.2, 0.8)] * 2
    s.obstacle_cm = 10
    assert run(car, s, 2, 2) == [(-0.6, 0.6)] * 2
    s.obstacle_cm = 45  # avoid done (>= 30); turn is not re-triggered (>= 40); cruise
    assert run(car, s, 4, 1) == [(1.0, 1.0)]


def test_the_bumper_backs_the_car_off_in_two_stages_whatever_else_is_sensed() -> None:
    car = build_car()
    s = Car(obstacle_cm=5, bumper=True, heading_error_deg=40, target_cm=10)
    out = run(car, s, 0, 1)
    s.bumper = False
    out += run(car, s, 1, 7)
    assert out == [(-0.5, -0.5)] * 5 + [(-0.5, 0.5)] * 3
    assert car.active is not None and car.active.name == "backward"
    run(car, s, 8, 1)
    assert car.active is not None and car.active.name == "avoid"


def test_escape_pre_empts_everything_when_the_car_is_stuck() -> None:
    car = build_car()
    s = Car(bumper=True)
    run(car, s, 0, 1)
    s.stuck_ticks = 25
    assert run(car, s, 1, 1) == [(-1.0, -1.0)]
    assert car.active is not None and car.active.name == "escape"


def test_approach_and_turn_do_not_suppress_each_other() -> None:
    car = build_car()
    s = Car(target_cm=40)
    assert run(car, s, 0, 1) == [(0.3, 0.3)]
    s.obstacle_cm = 30  # turn triggered, but cannot suppress approach
    assert run(car, s, 1, 3) == [(0.3, 0.3)] * 3
    assert car.fired & TURN and car.active is not None and car.active.name == "approach"
    car2 = build_car()
    s2 = Car(obstacle_cm=30)
    run(car2, s2, 0, 1)
    s2.target_cm = 40  # approach triggered, but cannot suppress turn
    assert run(car2, s2, 1, 2) == [(0.2, 0.8)] * 2


def test_approach_creeps_to_the_target_then_stops() -> None:
    car = build_car()
    s = Car(target_cm=30)
    run(car, s, 0, 4)
    s.target_cm = 3
    assert run(car, s, 4, 5) == [(0.0, 0.0)] * 5
    assert car.active is not None and car.active.name == "approach"
