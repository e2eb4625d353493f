"""The pytest plugin: ``pytest --fourphase-sessions DIR`` runs the properties over a folder."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from .sessions import SIMS

ROOT = Path(__file__).resolve().parents[2]


def pytest_run(cwd: Path, *args: str) -> subprocess.CompletedProcess[str]:
    # the plugin of this checkout (not whichever one the venv is installed from)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])}
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                           "-p", "no:randomly", *args], cwd=cwd, capture_output=True,
                          text=True, timeout=300, check=False, env=env)


def test_the_option_collects_one_test_per_property_and_session(tmp_path: Path) -> None:
    sessions = tmp_path / "sessions"
    sessions.mkdir()
    shutil.copy(SIMS[0], sessions / "walk.mcap")
    out = pytest_run(tmp_path, "--fourphase-sessions", str(sessions),
                     "--fourphase-examples", "2")
    assert out.returncode == 0, out.stdout + out.stderr
    assert "11 passed" in out.stdout


def test_a_failing_session_fails_its_test_with_the_shrunk_example(tmp_path: Path) -> None:
    sessions = tmp_path / "sessions"
    sessions.mkdir()
    # a session kept by fourphase check for a faulty system: re-checked unperturbed it fails
    # for that system, but the plugin checks the real one, which passes: all 11 pass
    shutil.copy(Path(__file__).parents[1] / "data" / "regressions" / "protect_loses.mcap",
                sessions / "kept.mcap")
    (sessions / "broken.mcap").write_bytes(b"not a session")
    out = pytest_run(tmp_path, "--fourphase-sessions", str(sessions),
                     "--fourphase-examples", "2", "-k", "protect_wins or one_behaviour")
    text = out.stdout + out.stderr
    assert out.returncode == 1, text
    assert "not an MCAP file" in text and "Traceback" not in text
    assert "2 passed" in text


def test_an_unusable_session_fails_once_and_its_other_properties_are_skipped(
        tmp_path: Path) -> None:
    sessions = tmp_path / "sessions"
    sessions.mkdir()
    shutil.copy(SIMS[0], sessions / "walk.mcap")
    (sessions / "broken.mcap").write_bytes(b"not a session")
    out = pytest_run(tmp_path, "--fourphase-sessions", str(sessions),
                     "--fourphase-examples", "1", "-rs")
    text = out.stdout + out.stderr
    assert out.returncode == 1, text
    assert "1 failed, 11 passed, 10 skipped" in text  # the good file's 11 tests as before
    assert text.count("is not an MCAP file") == 1 and "Traceback" not in text
    assert "none of its properties can be checked" in text
    assert "broken.mcap cannot be used (reported by broken.mcap::" in text


def test_without_the_option_the_plugin_changes_nothing(tmp_path: Path) -> None:
    (tmp_path / "test_x.py").write_text("def test_x():\n    assert True\n")
    shutil.copy(SIMS[0], tmp_path / "walk.mcap")
    out = pytest_run(tmp_path)
    assert out.returncode == 0 and "1 passed" in out.stdout
    helptext = pytest_run(tmp_path, "--help").stdout
    assert "--fourphase-sessions" in helptext


def test_a_property_that_fails_reports_its_example_and_writes_the_session(tmp_path: Path) -> None:
    sessions = tmp_path / "sessions"
    sessions.mkdir()
    shutil.copy(Path(__file__).parents[1] / "data" / "run-hilsim.mcap", sessions / "run.mcap")
    # (a generous budget: the search stops at the first failure, and how many examples it
    # takes varies from process to process)
    out = pytest_run(tmp_path, "--fourphase-sessions", str(sessions), "--fourphase-examples",
                     "500", "--fourphase-system", "fault:protect_loses", "--fourphase-out",
                     str(tmp_path / "failures"), "-k", "protect_wins")
    text = out.stdout + out.stderr
    assert out.returncode == 1, text
    assert "protect_wins fails after" in text and "example: batches" in text
    (written,) = (tmp_path / "failures").glob("*.mcap")
    assert written.name == "run-protect_wins-seed0.mcap"


@pytest.mark.parametrize("option, says", [
    (("--fourphase-examples", "0"), "--fourphase-examples must be at least 1"),
    (("--fourphase-system", "nope"), "--fourphase-system: unknown system 'nope'; known:"),
])
def test_a_bad_option_is_a_usage_error_in_one_line(tmp_path: Path, option: tuple[str, str],
                                                   says: str) -> None:
    shutil.copy(SIMS[0], tmp_path / "walk.mcap")
    out = pytest_run(tmp_path, "--fourphase-sessions", str(tmp_path), *option)
    assert out.returncode == 4, out.stdout + out.stderr  # pytest's usage error
    assert says in out.stderr and "Traceback" not in out.stdout + out.stderr
    assert "passed" not in out.stdout


def test_a_damaged_session_is_checked_up_to_its_gap_with_a_warning(tmp_path: Path) -> None:
    from .sessions import RUN, chunks, damage

    sessions = tmp_path / "sessions"
    sessions.mkdir()
    damage(RUN, sessions / "damaged.mcap", [len(chunks(RUN)) // 2])
    out = pytest_run(tmp_path, "--fourphase-sessions", str(sessions),
                     "--fourphase-examples", "2", "-k", "valve_modes")
    text = out.stdout + out.stderr
    assert out.returncode == 0, text
    assert "1 passed" in text and "checked up to its first gap" in text
