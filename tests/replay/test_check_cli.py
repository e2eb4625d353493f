"""``fourphase check``: a table of verdicts, shrunk failures as sessions that replay reproduces."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from gateway.cli import main as fourphase
from replay.reader import load_session

from .sessions import RUN, SIMS


def test_check_prints_a_verdict_per_property_and_exits_0_when_all_hold(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = fourphase(["check", str(SIMS[0]), "--examples", "3", "--seed", "1", "--out",
                      str(tmp_path), "--no-progress"])
    out = capsys.readouterr().out
    assert code == 0, out
    assert "property" in out and "examples" in out and "verdict" in out
    assert out.count("  holds\n") == 11 and "every property holds" in out
    assert not list(tmp_path.iterdir())


def test_a_failing_property_is_shrunk_written_and_reproduced_by_replay(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = fourphase(["check", str(RUN), "--examples", "60", "--out", str(tmp_path),
                      "--system", "fault:protect_loses", "--property", "protect_wins",
                      "--no-progress"])
    out = capsys.readouterr().out
    assert code == 1 and "FAILS" in out and "Protect triggered" in out
    (written,) = tmp_path.glob("*.mcap")
    session = load_session(written)
    assert session.metadata["check"]["property"] == "protect_wins"
    assert session.count("/state") < 200  # shrunk to a short trace
    assert fourphase(["replay", str(written), "--jobs", "1"]) == 8
    assert "still fails" in capsys.readouterr().out


def test_check_refuses_a_bad_file_without_a_traceback(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "bad.mcap").write_bytes(b"\x89MCAP0\r\n")
    assert fourphase(["check", str(tmp_path / "bad.mcap"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "only the MCAP magic" in err and "Traceback" not in err


def test_check_takes_a_folder_and_shows_a_progress_bar(tmp_path: Path) -> None:
    shutil.copy(SIMS[1], tmp_path / "one.mcap")
    out = subprocess.run([sys.executable, "-m", "gateway.cli", "check", str(tmp_path),
                          "--examples", "2", "--property", "valve_modes_and_duties",
                          "--out", str(tmp_path / "f")], capture_output=True, text=True,
                         timeout=120, check=False)
    assert out.returncode == 0, out.stderr
    assert "one.mcap" in out.stdout and "holds" in out.stdout
    assert "ex/s" in out.stderr or "ex]" in out.stderr  # tqdm's bar


def test_the_same_seed_draws_the_same_examples(capsys: pytest.CaptureFixture[str],
                                               tmp_path: Path) -> None:
    args = ["check", str(RUN), "--examples", "40", "--system", "fault:no_miss_budget",
            "--property", "stand_on_miss_budget", "--out", str(tmp_path), "--no-progress",
            "--seed", "4"]
    fourphase(args)
    first = capsys.readouterr().out
    fourphase(args)
    assert capsys.readouterr().out == first
