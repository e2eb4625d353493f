"""``python -m replay.corpus``: its options are checked before anything is recorded."""

from __future__ import annotations

from pathlib import Path

import pytest

from replay.corpus import main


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
