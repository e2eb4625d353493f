"""Calibrating the joint pots: what it finds on a stand, what it refuses, what it writes."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from gateway.calibration import CalibrationProgram, JointResult, check, drift, write_robot
from gateway.controller import Controller
from gateway.link import SerialLink
from gateway.robot import load_robot
from gateway.run_config import RunnerConfig
from gateway.runner import GatewayRunner
from hil.stand import StandPlant
from hil.urlhandler.protocol_hilsim import register_device, unregister_device
from hil.virtual_device import VirtualDevice

from ..realtime import realtime

LEG = {"RF.alpha", "RF.beta", "RF.gamma", "RF.delta"}


def calibrate_in_process(plant: StandPlant, only: set[str]) -> CalibrationProgram:
    dev = VirtualDevice(plant)
    url = register_device("calibration-test", dev)
    program = CalibrationProgram(load_robot(), auto_go=True, duty=60, only=only)
    try:
        with SerialLink.open(url) as link:
            summary = GatewayRunner(link, program, None, RunnerConfig(duration_s=60)).run()
    finally:
        unregister_device("calibration-test")
        dev.close()
    assert summary.stop_reason == "the program finished", summary.stop_reason
    return program


@pytest.mark.hil
@realtime
def test_calibration_finds_each_pots_ends_and_direction_on_a_stand() -> None:
    plant = StandPlant.miscalibrated(seed=11)
    program = calibrate_in_process(plant, LEG)
    assert [r.name for r in program.results] == ["RF alpha", "RF beta", "RF gamma", "RF delta"]
    for r in program.results:
        lo, hi = plant.pots[r.adc]
        assert r.ok, r.problems
        assert r.contracted == pytest.approx(lo, abs=4) and r.extended == pytest.approx(hi, abs=4)
    assert any(r.extended < r.contracted for r in program.results), "a reversed pot is found"
    strokes = [plant.strokes[r.valve] for r in program.results]
    assert all(0.4 < s < 0.6 for s in strokes), "each joint is put back about where it was"


@pytest.mark.hil
@realtime
def test_the_calibrated_robot_file_loads_and_drives_the_controller(tmp_path: Path) -> None:
    plant = StandPlant.miscalibrated(seed=12)
    program = calibrate_in_process(plant, LEG)
    text = (Path(__file__).parents[2] / "gateway" / "robots" / "peng2006.toml").read_text()
    new_text, _ = write_robot(text, program.results)
    out = tmp_path / "robot.toml"
    out.write_text(new_text)
    loaded = load_robot(out)
    rf = loaded.leg("RF")
    for r, cyl in zip(program.results, rf.cylinders, strict=True):
        assert (cyl.raw_min, cyl.raw_max) == (r.contracted, r.extended)
    assert loaded.leg("LF") == load_robot().leg("LF"), "joints not calibrated are unchanged"
    assert "# fourphase robot description" in new_text, "comments are kept"
    Controller(loaded)  # the controller takes it
    rows = drift(loaded, program.results)
    assert all(row["d_min"] == 0 and row["d_max"] == 0 for row in rows)


def result(**kw: object) -> JointResult:
    base: dict[str, object] = {"leg": "LF", "cylinder": "alpha", "valve": 0, "adc": 0,
                               "rest": [500, 501, 500, 499], "extended": 900,
                               "contracted": 120}
    base.update(kw)
    return JointResult(**base)  # type: ignore[arg-type]


@pytest.mark.parametrize(("kw", "problem"), [
    ({"extended": 560, "contracted": 500}, "range 60 counts"),
    ({"rest": [500, 520, 480, 510, 490]}, "noisy at rest"),
    ({"monotonic": 0.6}, "not monotonic"),
    ({"extended": 1023}, "at the A/D rail"),
    ({"timed_out": ["extended"]}, "did not reach its extended end"),
    ({"extended": None}, "not measured"),
])
def test_a_pot_that_makes_no_sense_is_refused_with_the_reason(kw: dict[str, object],
                                                               problem: str) -> None:
    problems = check(result(**kw))
    assert any(problem in p for p in problems), problems


def test_a_good_pot_passes_every_check() -> None:
    assert check(result()) == []


def test_a_joint_stopped_before_its_checks_is_not_written_to_the_robot_file() -> None:
    r = result()  # both ends measured, then the session stopped on the way back: unchecked
    text = (Path(__file__).parents[2] / "gateway" / "robots" / "peng2006.toml").read_text()
    assert not r.ok
    assert write_robot(text, [r])[0] == text


@pytest.mark.hil
@realtime
def test_a_pot_that_does_not_move_is_found_by_a_real_sweep() -> None:
    plant = StandPlant(seed=3)
    plant.speed[5] = 0.0  # RF beta's cylinder does not move (no air, or blocked)
    program = calibrate_in_process(plant, {"RF.beta"})
    (r,) = program.results
    assert not r.ok and any("range" in p for p in r.problems)


FOURPHASE = [sys.executable, "-m", "gateway.cli"]


@pytest.mark.hil
@realtime
def test_fourphase_calibrate_writes_a_file_and_shows_the_drift_when_run_again(
    tmp_path: Path,
) -> None:
    dev = VirtualDevice(StandPlant.miscalibrated(seed=21))
    path = dev.serve_pty()
    try:
        out = tmp_path / "robot.toml"
        first = subprocess.run([*FOURPHASE, "calibrate", "--port", path, "--yes", "--only",
                                "LB.gamma,LB.delta", "--duty", "60", "--out", str(out)],
                               capture_output=True, text=True, timeout=120, check=False)
        assert first.returncode == 0, first.stdout + first.stderr
        assert f"wrote {out} (validated)" in first.stdout
        again = subprocess.run([*FOURPHASE, "calibrate", "--port", path, "--yes", "--only",
                                "LB.gamma,LB.delta", "--duty", "60", "--robot", str(out),
                                "--out", str(tmp_path / "again.toml")],
                               capture_output=True, text=True, timeout=120, check=False)
        assert again.returncode == 0, again.stdout + again.stderr
        assert f"drift against {out}" in again.stdout
        assert "LB gamma" in again.stdout and "% of its range" in again.stdout
    finally:
        dev.close()
    robot = load_robot(out)
    lo, hi = dev.plant.pots[10]  # type: ignore[attr-defined]
    gamma = robot.leg("LB").gamma
    assert abs(gamma.raw_min - lo) <= 4 and abs(gamma.raw_max - hi) <= 4


@pytest.mark.parametrize(("argv", "message"), [
    (["--port", "/dev/ttyACM9", "--yes"], "--yes drives every cylinder"),
    (["--yes", "--only", "LF.knee"], "unknown joint"),
    (["--yes", "--duty", "5"], "--duty must be within 10..100"),
    ([], "needs an operator at a terminal"),
])
def test_calibrate_refuses_bad_input_before_moving_anything(argv: list[str], message: str,
                                                             tmp_path: Path) -> None:
    proc = subprocess.run([*FOURPHASE, "calibrate", "--out", str(tmp_path / "r.toml"), *argv],
                          capture_output=True, text=True, timeout=60, check=False,
                          stdin=subprocess.DEVNULL)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert message in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "r.toml").exists()


@pytest.mark.parametrize(("out", "message"), [
    ("a-folder", "--out {tmp}/a-folder is a directory"),
    ("a-file/robot.toml", "{tmp}/a-file is a file, not a folder"),
])
def test_calibrate_refuses_an_out_file_it_could_not_write_before_moving_anything(
    out: str, message: str, tmp_path: Path,
) -> None:
    (tmp_path / "a-folder").mkdir()
    (tmp_path / "a-file").write_text("precious")
    proc = subprocess.run([*FOURPHASE, "calibrate", "--yes", "--force", "--only", "LF.alpha",
                           "--out", str(tmp_path / out)],
                          capture_output=True, text=True, timeout=60, check=False)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert message.format(tmp=tmp_path) in proc.stderr and "Traceback" not in proc.stderr
    assert "calibrating" not in proc.stdout  # nothing was driven
    assert (tmp_path / "a-file").read_text() == "precious"


@pytest.mark.hil
@realtime
def test_calibrate_makes_the_folder_of_its_out_file(tmp_path: Path) -> None:
    out = tmp_path / "robots" / "new" / "robot.toml"
    proc = subprocess.run([*FOURPHASE, "calibrate", "--yes", "--only", "LF.alpha",
                           "--out", str(out)],
                          capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert load_robot(out).name == "peng2006"


def test_calibrate_will_not_overwrite_a_robot_file(tmp_path: Path) -> None:
    out = tmp_path / "robot.toml"
    out.write_text("precious")
    proc = subprocess.run([*FOURPHASE, "calibrate", "--yes", "--out", str(out)],
                          capture_output=True, text=True, timeout=60, check=False)
    assert proc.returncode == 2 and "give --force" in proc.stderr
    assert out.read_text() == "precious"


@pytest.mark.hil
@realtime
def test_calibrate_stopped_in_the_middle_of_a_joint_keeps_the_joints_done_and_says_how_to_go_on(
    tmp_path: Path,
) -> None:
    plant = StandPlant(seed=3)
    plant.speed[1] = 0.2  # LF beta moves slowly: its sweep takes seconds, a stop lands in it
    dev = VirtualDevice(plant)
    path = dev.serve_pty()
    out = tmp_path / "robot.toml"
    try:
        proc = subprocess.Popen([*FOURPHASE, "calibrate", "--port", path, "--yes", "--only",
                                 "LF.alpha,LF.beta", "--duty", "60", "--out", str(out)],
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        assert proc.stdout is not None
        seen = ""
        while "[2/2] LF beta" not in seen:
            line = proc.stdout.readline()
            assert line, seen
            seen += line
        time.sleep(8.5)  # LF beta extended (about 4.5 s), contracting (8 s more)
        proc.send_signal(signal.SIGTERM)
        rest, _ = proc.communicate(timeout=30)
    finally:
        dev.close()
    text = seen + rest
    assert proc.returncode == 128 + signal.SIGTERM, text
    assert "Traceback" not in text
    assert "safe stop: DISARM acknowledged" in text
    assert "LF beta" in text and "stopped halfway: not kept" in text
    assert f"--robot {out} --out {out} --force --only LF.beta" in text
    robot = load_robot(out)
    lo, hi = plant.pots[0]
    alpha = robot.leg("LF").alpha
    assert abs(alpha.raw_min - lo) <= 4 and abs(alpha.raw_max - hi) <= 4, "LF alpha is kept"
    assert robot.leg("LF").beta == load_robot().leg("LF").beta, "LF beta is left as it was"
