"""``fourphase check``: a table of verdicts, shrunk failures as sessions that replay reproduces."""

from __future__ import annotations

import errno
import gc
import shutil
import signal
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


def test_a_bad_session_among_good_ones_is_named_and_the_good_ones_are_still_checked(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "empty.mcap").write_bytes(b"")
    code = fourphase(["check", str(SIMS[0]), str(tmp_path / "empty.mcap"), str(SIMS[1]),
                      "--examples", "2", "--property", "valve_modes_and_duties",
                      "--out", str(tmp_path), "--no-progress"])
    out = capsys.readouterr()
    assert code == 2
    assert str(SIMS[0]) in out.out and str(SIMS[1]) in out.out
    assert out.out.count("  holds\n") == 2 and "every property checked holds" in out.out
    assert "empty.mcap is empty" in out.err
    assert f"1 of 3 session files could not be used (not checked): {tmp_path}" in out.err


def test_a_failing_property_outranks_an_unusable_session_in_the_exit_code(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "empty.mcap").write_bytes(b"")
    code = fourphase(["check", str(tmp_path / "empty.mcap"), str(RUN), "--examples", "60",
                      "--system", "fault:protect_loses", "--property", "protect_wins",
                      "--out", str(tmp_path / "f"), "--no-progress"])
    assert code == 1 and "FAILS" in capsys.readouterr().out


@pytest.mark.parametrize("out, says", [("file", "is a file, not a folder"),
                                       ("file/sub", "file is a file, not a folder")])
def test_an_out_that_cannot_be_a_folder_is_refused_before_the_search(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], out: str, says: str) -> None:
    (tmp_path / "file").write_text("")
    code = fourphase(["check", str(RUN), "--out", str(tmp_path / out), "--no-progress"])
    text = capsys.readouterr()
    assert code == 2 and says in text.err and text.out == ""


def test_failures_that_cannot_be_written_are_still_reported_with_their_example(
        tmp_path: Path, capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch) -> None:
    def disk_full(*_: object, **__: object) -> Path:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr("replay.check_cli.write_failure", disk_full)
    code = fourphase(["check", str(RUN), "--examples", "60", "--out", str(tmp_path),
                      "--system", "fault:protect_loses", "--property", "protect_wins",
                      "--no-progress"])
    out = capsys.readouterr()
    assert code == 1 and "Traceback" not in out.err
    assert "Protect triggered" in out.out and "example: batches" in out.out
    assert "NOT WRITTEN (No space left on device)" in out.out
    assert "cannot write the shrunk failures" in out.err and "--seed 0" in out.err


@pytest.mark.parametrize(("sig", "says"), [(signal.SIGINT, "interrupted (Ctrl-C) during"),
                                          (signal.SIGTERM, "stopped by SIGTERM during")])
def test_a_stop_signal_stops_the_check_and_lists_the_checks_done_even_inside_the_gc(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], sig: int, says: str) -> None:
    # a KeyboardInterrupt raised in a garbage collector callback (Hypothesis keeps one) is
    # printed as "Exception ignored" and lost: a stop must not depend on where it lands
    seen = [0]

    def ctrl_c_in_the_gc(phase: str, info: dict[str, int]) -> None:
        seen[0] += 1
        if seen[0] == 300:
            signal.raise_signal(sig)

    gc.callbacks.append(ctrl_c_in_the_gc)
    try:
        code = fourphase(["check", str(SIMS[0]), "--examples", "150", "--out", str(tmp_path),
                          "--no-progress"])
    finally:
        gc.callbacks.remove(ctrl_c_in_the_gc)
    out = capsys.readouterr()
    assert seen[0] >= 300, "the gc never ran: the test proves nothing"
    assert code == 128 + sig, out.out
    assert "every property holds" not in out.out
    assert says in out.err and "checks done (listed above)" in out.err


def test_a_progress_bar_that_is_not_on_a_terminal_does_not_flood_the_log(tmp_path: Path) -> None:
    out = subprocess.run([sys.executable, "-m", "gateway.cli", "check", str(SIMS[0]),
                          "--examples", "40", "--property", "valve_modes_and_duties",
                          "--property", "protect_wins", "--out", str(tmp_path)],
                         capture_output=True, text=True, timeout=120, check=False)
    assert out.returncode == 0, out.stderr
    assert out.stderr.count("check:") <= 3, out.stderr  # the start and the end
    assert "80/80" in out.stderr


def test_a_damaged_session_is_checked_up_to_its_first_gap_and_says_so(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from replay.check import session_trace

    from .sessions import chunks, damage

    bad = tmp_path / "damaged.mcap"
    damage(RUN, bad, [len(chunks(RUN)) // 2])
    whole, note = session_trace(RUN)
    assert note is None
    part, note = session_trace(bad)
    before = load_session(bad).gaps[0].before["/state"]
    assert note is not None and "checked up to its first gap" in note
    assert f"{before} of {load_session(bad).count('/state')} /state messages" in note
    # the trace ends where the gap begins: no link loss that never happened
    assert 0 < len(part.batches) < len(whole.batches)
    assert part.batches == whole.batches[:len(part.batches)]
    code = fourphase(["check", str(bad), "--examples", "2", "--property",
                      "valve_modes_and_duties", "--out", str(tmp_path / "f"), "--no-progress"])
    text = capsys.readouterr()
    assert code == 0, text.out + text.err
    assert "damaged" in text.err and "checked up to its first gap" in text.err
