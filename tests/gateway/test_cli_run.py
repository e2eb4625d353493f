"""``fourphase run``'s inputs: every bad one is refused clearly, before anything is created."""

from __future__ import annotations

import io
import json
import sys
from pathlib import Path

import pytest

from gateway.cli import main
from replay.reader import load_session

from ..realtime import realtime


@pytest.fixture(autouse=True)
def in_tmp(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.chdir(tmp_path)
    return tmp_path


def run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    try:
        code = main(["run", "--no-rt", *argv])
    except SystemExit as exc:  # argparse's own refusals
        code = int(exc.code or 0)
    out, err = capsys.readouterr()
    return code, out, err


BAD = [
    (["--duration", "-1"], "must be a finite number > 0, got -1"),
    (["--duration", "nan"], "must be a finite number > 0, got nan"),
    (["--duration", "inf"], "must be a finite number > 0, got inf"),
    (["--duration", "0"], "must be a finite number > 0, got 0"),
    (["--session", "0"], "must be within 1..65535, got 0"),
    (["--session", "70000"], "must be within 1..65535, got 70000"),
    (["--learn", "--wci", "500"], "--wci has no effect with --learn"),
    (["--port", "/dev/ttyNOPE7", "--terrain", "incline"], "--terrain applies to the built-in"),
    (["--port", "/dev/ttyNOPE7", "--seed", "3"], "--seed has no effect here"),
    (["--port", "/dev/ttyNOPE7", "--rearm", "auto"], "--rearm auto is for unattended simulated"),
    (["--port", "hilsim://robot?terrain=flat", "--terrain", "incline"], "disagree"),
    (["--port", "/dev/ttyNOPE7"], "cannot open device '/dev/ttyNOPE7'"),
    (["--robot", "no-such-robot.toml"], "no-such-robot.toml"),
    (["--terrain", "lava"], "lava"),
    (["--reconnect", "-3"], "must be a finite number >= 0"),
    (["--link-loss", "0"], "must be a finite number > 0"),
    (["--baud", "fast"], "not an integer"),
    (["--port", "hilsim://robot?seed=-2"], "seed=-2: a seed is an integer within 0.."),
]


@pytest.mark.parametrize(("argv", "message"), BAD, ids=[" ".join(a) for a, _ in BAD])
def test_a_bad_input_is_refused_with_a_clear_message_and_leaves_no_file(
    argv: list[str], message: str, capsys: pytest.CaptureFixture[str], in_tmp: Path,
) -> None:
    code, out, err = run([*argv, "--duration", "0.5"] if "--duration" not in argv else argv,
                         capsys)
    assert code == 2, out + err
    assert message in err
    assert "Traceback" not in err
    assert not (in_tmp / "sessions").exists() or not any((in_tmp / "sessions").iterdir())


def test_an_existing_log_file_is_refused_before_the_port_is_opened(
    capsys: pytest.CaptureFixture[str], in_tmp: Path,
) -> None:
    (in_tmp / "old.mcap").write_bytes(b"precious")
    code, _, err = run(["--log", "old.mcap", "--duration", "0.5"], capsys)
    assert code == 2 and "old.mcap exists" in err
    assert (in_tmp / "old.mcap").read_bytes() == b"precious"


def test_a_robot_sampled_too_slowly_for_the_device_watchdog_is_refused_before_the_port_opens(
    capsys: pytest.CaptureFixture[str], in_tmp: Path,
) -> None:
    from importlib.resources import files

    src = (files("gateway") / "robots" / "peng2006.toml").read_text("utf-8")
    (in_tmp / "slow.toml").write_text(src.replace("tick_hz = 200", "tick_hz = 10"), "utf-8")
    code, out, err = run(["--robot", "slow.toml", "--duration", "0.5"], capsys)
    assert code == 2, out + err
    assert "10 Hz (robot.tick_hz) is too slow for the device's watchdog" in err
    assert "give more than 10 Hz" in err and "device:" not in out
    assert not (in_tmp / "sessions").exists()


def test_a_log_under_a_regular_file_is_refused_before_the_port_is_opened(
    capsys: pytest.CaptureFixture[str], in_tmp: Path,
) -> None:
    (in_tmp / "notes").write_text("precious")
    code, out, err = run(["--log", "notes/s.mcap", "--duration", "0.5"], capsys)
    assert code == 2, out + err
    assert "cannot write notes/s.mcap: notes is a file, not a folder" in err
    assert "device:" not in out and (in_tmp / "notes").read_text() == "precious"


class ReaderThatLeaves(io.StringIO):
    """A pipe whose reader goes away after ``lines`` lines (``fourphase run | head -2``)."""

    def __init__(self, lines: int) -> None:
        super().__init__()
        self.left = lines

    def write(self, text: str) -> int:
        if self.left <= 0:
            raise BrokenPipeError(32, "Broken pipe")
        self.left -= text.count("\n")
        return super().write(text)


@realtime
def test_a_reader_of_stdout_that_goes_away_neither_stops_nor_e_stops_the_session(
    monkeypatch: pytest.MonkeyPatch, in_tmp: Path,
) -> None:
    monkeypatch.setattr(sys, "stdout", ReaderThatLeaves(lines=2))  # gone before the progress
    code = main(["run", "--no-rt", "--duration", "1.5", "--log", "s.mcap"])
    assert code == 0
    summary = load_session(in_tmp / "s.mcap").topic("/summary")[-1][1]
    assert (summary["outcome"], summary["stop_reason"]) == ("completed", "duration reached")
    assert summary["safe_stop"] == "DISARM acknowledged"


@realtime
def test_seed_zero_is_a_seed_like_any_other(capsys: pytest.CaptureFixture[str],
                                            in_tmp: Path) -> None:
    code, out, err = run(["--seed", "0", "--duration", "0.6", "--log", "s.mcap", "--quiet"],
                         capsys)
    assert code == 0, out + err
    assert "seed=0" in out
    session = load_session(in_tmp / "s.mcap")
    assert session.metadata["run"]["seed"] == 0


@realtime
def test_the_real_time_self_test_is_printed_in_one_line_and_recorded(
    capsys: pytest.CaptureFixture[str], in_tmp: Path,
) -> None:
    code = main(["run", "--duration", "0.6", "--log", "rt.mcap", "--quiet"])
    out, err = capsys.readouterr()
    assert code == 0, out + err
    lines = [line for line in out.splitlines() if "real-time:" in line]
    assert len(lines) == 1
    for part in ("SCHED_FIFO", "mlockall", "cpu", "timer slack", "gc frozen"):
        assert part in lines[0]
    meta = load_session(in_tmp / "rt.mcap").metadata["realtime"]
    assert set(meta) >= {"sched_fifo", "priority", "mlockall", "timer_slack_ns", "gc_frozen"}
    if not meta["sched_fifo"]:
        assert "RLIMIT_RTPRIO" in meta["sched_note"]


@realtime
def test_the_default_run_records_a_complete_session_file(
    capsys: pytest.CaptureFixture[str], in_tmp: Path,
) -> None:
    import jsonschema
    from mcap.reader import make_reader

    code, out, err = run(["--duration", "1.5", "--quiet"], capsys)
    assert code == 0, out + err
    (path,) = (in_tmp / "sessions").iterdir()
    with open(path, "rb") as f:
        reader = make_reader(f)
        attachments = {a.name for a in reader.iter_attachments()}
        last_log = 0
        seen: set[str] = set()
        for schema, channel, message in reader.iter_messages():
            seen.add(channel.topic)
            if channel.message_encoding == "json":
                assert schema is not None
                jsonschema.validate(json.loads(message.data), json.loads(schema.data))
            if channel.topic != "/summary":
                last_log = max(last_log, message.log_time)
            else:
                summary_log = message.log_time
    assert attachments == {"robot.toml", "device_config.json"}
    assert seen >= {"/state", "/cmd", "/observation", "/timing", "/events", "/counters",
                    "/summary", "/link/rx", "/link/tx"}
    assert summary_log >= last_log, "the summary is stamped at the end"
