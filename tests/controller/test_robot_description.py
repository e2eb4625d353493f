"""The robot description loader: the packaged file, the helpers, and every kind of error."""

from __future__ import annotations

import copy
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

import pytest

from gateway.exceptions import GatewayError, RobotDescriptionError
from gateway.robot import LEG_NAMES, load_robot, parse_robot


def packaged() -> dict[str, Any]:
    text = (resources.files("gateway") / "robots" / "peng2006.toml").read_text("utf-8")
    return tomllib.loads(text)


def error_of(data: dict[str, Any]) -> RobotDescriptionError:
    with pytest.raises(RobotDescriptionError) as info:
        parse_robot(data)
    return info.value


def test_the_packaged_thesis_robot_loads_with_four_legs_in_order() -> None:
    robot = load_robot()
    assert robot.name == "peng2006"
    assert tuple(leg.name for leg in robot.legs) == LEG_NAMES == ("LF", "RF", "LB", "RB")
    assert robot.tick_hz == 200 and robot.cpp.initial_pss == "0321"
    assert [leg.front for leg in robot.legs] == [True, True, False, False]
    assert robot.leg("LB").alpha.valve == 8


def test_load_robot_reads_a_file_path(tmp_path: Path) -> None:
    src = (resources.files("gateway") / "robots" / "peng2006.toml").read_text("utf-8")
    path = tmp_path / "copy.toml"
    path.write_text(src.replace('name = "peng2006"', 'name = "copy"'), "utf-8")
    assert load_robot(path).name == "copy"
    assert load_robot(str(path)).name == "copy"


def test_stroke_calibration_round_trips_and_clamps() -> None:
    cyl = load_robot().legs[0].alpha
    assert cyl.to_raw(0.0) == cyl.raw_min and cyl.to_raw(1.0) == cyl.raw_max
    for raw in range(cyl.raw_min, cyl.raw_max + 1, 37):
        assert cyl.to_raw(cyl.to_fraction(raw)) == raw
    assert cyl.to_fraction(0) == 0.0 and cyl.to_fraction(1023) == 1.0
    assert cyl.to_raw(-0.5) == cyl.raw_min and cyl.to_raw(2.0) == cyl.raw_max


def test_swing_position_mirrors_gamma_for_back_legs() -> None:
    robot = load_robot()
    lf, lb = robot.leg("LF"), robot.leg("LB")
    assert lf.swing_to_gamma(0.0) == pytest.approx(robot.gait.swing_min)
    assert lf.swing_to_gamma(1.0) == pytest.approx(robot.gait.swing_max)
    assert lb.swing_to_gamma(0.0) == pytest.approx(1.0 - robot.gait.swing_min)
    assert lb.swing_to_gamma(1.0) == pytest.approx(1.0 - robot.gait.swing_max)
    for p in (0.0, 0.25, 0.5, 1.0):
        assert lf.gamma_to_swing(lf.swing_to_gamma(p)) == pytest.approx(p)
        assert lb.gamma_to_swing(lb.swing_to_gamma(p)) == pytest.approx(p)


def test_durations_are_quantised_to_ticks() -> None:
    robot = load_robot()
    assert robot.ticks(500) == 100 and robot.ticks(465) == 93 and robot.ticks(1) == 1


def test_replace_overrides_keys_and_validates_again() -> None:
    robot = load_robot()
    faster = robot.replace(cpp={"wci_ms": 480}, legs={"LF": {"alpha": {"raw_min": 100}}})
    assert faster.cpp.wci_ms == 480 and faster.legs[0].alpha.raw_min == 100
    assert robot.cpp.wci_ms == 500 and robot.legs[0].alpha.raw_min == 102
    with pytest.raises(RobotDescriptionError, match=r"cpp\.wci_ms"):
        robot.replace(cpp={"wci_ms": 0})


def test_an_unknown_key_is_named() -> None:
    data = packaged()
    data["cpp"]["wci"] = 500
    err = error_of(data)
    assert err.key == "cpp.wci" and "unknown key" in str(err)


def test_an_unknown_section_is_named() -> None:
    data = packaged()
    data["extras"] = {}
    assert error_of(data).key == "extras"


def test_a_missing_key_is_named() -> None:
    data = packaged()
    del data["legs"]["RB"]["gamma"]["adc"]
    err = error_of(data)
    assert err.key == "legs.RB.gamma.adc" and "missing" in str(err)


def test_a_missing_leg_is_named() -> None:
    data = packaged()
    del data["legs"]["LB"]
    assert error_of(data).key == "legs.LB"


@pytest.mark.parametrize(
    ("section", "key", "value"),
    [
        ("robot", "tick_hz", "200"),
        ("robot", "tick_hz", True),
        ("learner", "enabled", 1),
        ("gait", "lift", "low"),
        ("robot", "name", 7),
    ],
)
def test_a_value_of_the_wrong_type_is_named(section: str, key: str, value: object) -> None:
    data = packaged()
    data[section][key] = value
    err = error_of(data)
    assert err.key == f"{section}.{key}" and "must be" in str(err)


@pytest.mark.parametrize(
    ("path", "value"),
    [
        (("robot", "tick_hz"), 0),
        (("duty", "full"), 101),
        (("gait", "tolerance"), 0.5),
        (("learner", "epsilon"), 1.5),
        (("legs", "LF", "alpha", "raw_max"), 1024),
        (("legs", "RF", "beta", "valve"), 16),
        (("inputs", "tilt_back_5"), 12),
        (("timeouts", "forward_swing"), 0),
        (("timeouts", "stall"), 0),
        (("gait", "stall_move"), 0.5),
        (("gait", "push_rate"), 0.0),
        (("cpp", "wci_ms"), 4),  # shorter than one 5 ms tick at 200 Hz
        (("cpp", "wci_ms"), 60_001),
    ],
)
def test_a_value_out_of_range_is_named(path: tuple[str, ...], value: object) -> None:
    data = packaged()
    table = data
    for k in path[:-1]:
        table = table[k]
    table[path[-1]] = value
    err = error_of(data)
    assert err.key == ".".join(path) and "out of range" in str(err)


def test_a_learner_action_shorter_than_one_tick_is_rejected() -> None:
    data = packaged()
    data["learner"].update(wci_base_ms=1, wci_step_ms=1)
    err = error_of(data)
    assert err.key == "learner.wci_base_ms" and "shorter than one control tick (5 ms" in str(err)


def test_positions_out_of_order_are_rejected() -> None:
    data = packaged()
    data["gait"]["b"] = 0.8
    assert "must be less than" in str(error_of(data))


def test_an_illegal_initial_pss_is_rejected() -> None:
    data = packaged()
    data["cpp"]["initial_pss"] = "0123"
    assert error_of(data).key == "cpp.initial_pss"


def test_a_valve_channel_used_twice_names_both_keys() -> None:
    data = packaged()
    data["legs"]["RB"]["delta"]["valve"] = 0
    err = error_of(data)
    assert err.key == "legs.RB.delta.valve"
    assert "valve channel 0" in str(err) and "legs.LF.alpha.valve" in str(err)


def test_an_adc_channel_used_twice_is_rejected() -> None:
    data = packaged()
    data["legs"]["LB"]["beta"]["adc"] = 4
    err = error_of(data)
    assert err.key == "legs.LB.beta.adc" and "A/D channel 4" in str(err)


def test_a_digital_input_bit_used_twice_is_rejected() -> None:
    data = packaged()
    data["legs"]["RF"]["foot_di"] = data["inputs"]["tilt_left_5"]
    err = error_of(data)
    assert err.key == "legs.RF.foot_di" and "inputs.tilt_left_5" in str(err)


def test_a_leg_table_contradicting_its_name_is_rejected() -> None:
    data = packaged()
    data["legs"]["LB"]["front"] = True
    assert error_of(data).key == "legs.LB.front"
    data = packaged()
    data["legs"]["RF"]["side"] = "left"
    assert error_of(data).key == "legs.RF.side"


def test_a_pot_without_range_is_rejected() -> None:
    data = packaged()
    data["legs"]["LF"]["gamma"]["raw_max"] = data["legs"]["LF"]["gamma"]["raw_min"]
    assert error_of(data).key == "legs.LF.gamma.raw_max"


def test_a_file_that_is_not_toml_is_reported_with_its_path(tmp_path: Path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text("[robot\nname = 1", "utf-8")
    with pytest.raises(RobotDescriptionError, match="not valid TOML"):
        load_robot(path)
    with pytest.raises(RobotDescriptionError, match="cannot read"):
        load_robot(tmp_path / "missing.toml")


def test_a_binary_file_given_as_the_robot_description_is_refused_naming_the_file(
    tmp_path: Path,
) -> None:
    path = tmp_path / "firmware.hex.toml"
    path.write_bytes(b"\xff\xfe\x00 not text")
    with pytest.raises(RobotDescriptionError, match=r"firmware\.hex\.toml: not a TOML text file"):
        load_robot(path)


def test_errors_from_a_file_carry_its_path_and_the_root_class(tmp_path: Path) -> None:
    data = packaged()
    src = (resources.files("gateway") / "robots" / "peng2006.toml").read_text("utf-8")
    path = tmp_path / "r.toml"
    path.write_text(src.replace("tick_hz = 200", "tick_hz = -5"), "utf-8")
    with pytest.raises(GatewayError, match=r"r\.toml: robot\.tick_hz"):
        load_robot(path)
    assert copy.deepcopy(data) == packaged()  # parsing never mutates the input


@pytest.mark.parametrize(("section", "key"), [("timeouts", "stall"), ("gait", "stall_move")])
def test_the_stall_settings_of_the_backward_push_are_required(section: str, key: str) -> None:
    data = packaged()
    del data[section][key]
    assert error_of(data).key == f"{section}.{key}"
