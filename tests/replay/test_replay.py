"""Replay: sessions read back with the official reader, re-run bit-exactly, plotted."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from gateway.recorder import SessionRecorder
from replay.exceptions import ReplayMismatchError, SessionFileError
from replay.reader import load_session
from replay.rerun import rerun

FOURPHASE = [sys.executable, "-m", "gateway.cli"]


def _run(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*FOURPHASE, *args], capture_output=True, text=True, cwd=cwd,
                          timeout=120, check=False)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("sessions")
    out = _run("run", "--port", "hilsim://held", "--duration", "2", "--log", "s.mcap",
               "--quiet", cwd=d)
    assert out.returncode == 0, out.stderr
    assert "session log: s.mcap" in out.stdout
    assert "walking quality" in out.stdout
    return d / "s.mcap"


def test_fourphase_run_records_a_session_that_replays_bit_exactly(recorded: Path) -> None:
    session = load_session(recorded)
    assert {"robot", "run", "firmware_caps", "code_version"} <= set(session.metadata)
    report = rerun(session)
    # a loaded machine may skip slots, but every answered one must replay
    assert report.exact and report.steps == len(session.cmds) > 50


def test_a_tampered_command_is_caught_by_the_rerun(recorded: Path, tmp_path: Path) -> None:
    session = load_session(recorded)
    session.messages["/cmd"][10][1]["valves"][0]["duty"] ^= 1
    with pytest.raises(ReplayMismatchError, match="step 10"):
        rerun(session, strict=True)
    assert rerun(session).first_mismatch == 10


def test_fourphase_replay_verifies_and_plots(recorded: Path, tmp_path: Path) -> None:
    png = tmp_path / "b.png"
    out = _run("replay", str(recorded), "--plot", str(png), cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert "bit-exact" in out.stdout
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_file_that_is_not_mcap_is_refused_clearly(tmp_path: Path) -> None:
    bad = tmp_path / "x.mcap"
    bad.write_text("hello")
    with pytest.raises(SessionFileError, match="not an MCAP file"):
        load_session(bad)
    out = _run("replay", str(bad), cwd=tmp_path)
    assert out.returncode == 2 and "not an MCAP file" in out.stderr


def test_an_mcap_file_without_fourphase_channels_is_refused(tmp_path: Path) -> None:
    from mcap.writer import Writer

    path = tmp_path / "other.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="other")
        w.finish()
    with pytest.raises(SessionFileError, match="not a fourphase session"):
        load_session(path)


def test_the_main_job_rejects_a_bad_port_with_exit_code_2(tmp_path: Path) -> None:
    out = _run("run", "--port", "/dev/ttyNOPE9", "--duration", "1", "--log", "none",
               cwd=tmp_path)
    assert out.returncode == 2
    assert "cannot open device '/dev/ttyNOPE9'" in out.stderr


def test_the_main_job_rejects_a_bad_robot_file(tmp_path: Path) -> None:
    bad = tmp_path / "robot.toml"
    bad.write_text("[robot]\nname = 'x'\nbogus = 1\n")
    out = _run("run", "--robot", str(bad), "--duration", "1", "--log", "none", cwd=tmp_path)
    assert out.returncode == 2 and "robot" in out.stderr


def test_a_session_written_by_hand_replays_against_its_metadata(tmp_path: Path) -> None:
    path = tmp_path / "empty.mcap"
    with SessionRecorder(path) as rec:
        rec.write("/state", 0, {"sample_seq": 0, "answered": False})
    session = load_session(path)
    assert rerun(session).steps == 0


def test_a_learning_sim_session_on_a_slope_replays_bit_exactly(tmp_path: Path) -> None:
    out = _run("sim", "--terrain", "slope:2.5", "--duration", "8", "--learn", "--seed", "5",
               "--log", "learn.mcap", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    session = load_session(tmp_path / "learn.mcap")
    assert session.metadata["sim"]["learn"] is True
    report = rerun(session)
    assert report.exact and report.steps == 1600
