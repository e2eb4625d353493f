"""``python -m replay.corpus``: its options are checked before anything is recorded, and an
old session is replaced only by a complete new one."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from replay import corpus
from replay.corpus import main

from .sessions import RUN, SIMS


@pytest.mark.parametrize("args, says", [
    (["--out", "{tmp}/file"], "--out {tmp}/file: cannot be a folder (File exists)"),
    (["--out", "{tmp}/file/sub"], "cannot be a folder (Not a directory)"),
    (["--out", "{tmp}/new", "--seconds", "0"], "--seconds must be more than 0, got 0.0"),
])
def test_a_bad_option_is_one_line_and_records_nothing(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str], says: str) -> None:
    (tmp_path / "file").write_text("")
    with pytest.raises(SystemExit) as exc:
        main([a.format(tmp=tmp_path) for a in args])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and says.format(tmp=tmp_path) in err
    assert "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]


def _logs_to(args: tuple[str, ...]) -> Path:
    return Path(args[args.index("--log") + 1])


def test_a_recording_that_fails_leaves_the_old_session_as_it_was(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    old = tmp_path / "run-hilsim.mcap"
    shutil.copy(RUN, old)

    def dies_half_way(*args: str, timeout: float = 300) -> None:
        _logs_to(args).write_bytes(RUN.read_bytes()[:5000])
        raise SystemExit("fourphase run failed (1)")

    monkeypatch.setattr(corpus, "_fourphase", dies_half_way)
    with pytest.raises(SystemExit) as exc:
        corpus.record_run(tmp_path, 1.0)
    assert f"{old} is left as it was" in str(exc.value.code)
    assert old.read_bytes() == RUN.read_bytes()
    assert [p.name for p in tmp_path.iterdir()] == ["run-hilsim.mcap"]  # no partial file left


def test_a_recording_that_succeeds_but_is_truncated_does_not_replace_the_old_one(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    old = tmp_path / "run-hilsim.mcap"
    shutil.copy(RUN, old)
    monkeypatch.setattr(corpus, "_fourphase", lambda *args, timeout=300: _logs_to(
        args).write_bytes(RUN.read_bytes()[: RUN.stat().st_size // 2]))
    with pytest.raises(SystemExit) as exc:
        corpus.record_run(tmp_path, 1.0)
    assert "is incomplete" in str(exc.value.code)
    assert old.read_bytes() == RUN.read_bytes()
    assert [p.name for p in tmp_path.iterdir()] == ["run-hilsim.mcap"]


def test_a_complete_recording_replaces_the_old_session(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    old = tmp_path / "sim-flat.mcap"
    old.write_bytes(b"the old one")
    monkeypatch.setattr(corpus, "_fourphase", lambda *args, timeout=300: shutil.copy(
        SIMS[0], _logs_to(args)))
    monkeypatch.setattr(corpus, "TERRAINS", ("flat",))
    (p, learn) = corpus.record_sim(tmp_path, 1.0)
    assert p == old and old.read_bytes() == SIMS[0].read_bytes()
    assert learn.read_bytes() == SIMS[0].read_bytes()
    assert sorted(q.name for q in tmp_path.iterdir()) == ["sim-flat.mcap", "sim-learn.mcap"]
