"""Every file that cannot be (wholly) replayed gets a clear message, never a traceback."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from gateway.cli import main as fourphase
from gateway.recorder import SessionRecorder
from replay.exceptions import SessionContentError, SessionFileError
from replay.reader import MCAP_MAGIC, load_session

from .sessions import RUN, chunks, damage, edit_json, rewrite, without


def replay(path: Path, capsys: pytest.CaptureFixture[str], *extra: str) -> tuple[int, str]:
    code = fourphase(["replay", str(path), "--jobs", "1", *extra])
    out = capsys.readouterr()
    text = out.out + out.err
    assert "Traceback" not in text
    return code, text


def replay_without(topic: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
                   ) -> tuple[int, str]:
    """:func:`replay` of the corpus's run session with every ``topic`` message left out."""
    return replay(rewrite(RUN, tmp_path / "without.mcap", without(topic)), capsys)


def test_a_missing_file_is_named(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, text = replay(tmp_path / "nope.mcap", capsys)
    assert code == 2 and "cannot read session" in text and "nope.mcap" in text


def test_a_directory_is_not_a_session(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, text = replay(tmp_path, capsys)
    assert code == 2 and "is a directory" in text


def test_an_empty_file_says_nothing_was_recorded(tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "e.mcap").write_bytes(b"")
    code, text = replay(tmp_path / "e.mcap", capsys)
    assert code == 2 and "is empty (0 bytes)" in text


def test_a_file_of_only_the_magic_says_so(tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "m.mcap").write_bytes(MCAP_MAGIC)
    code, text = replay(tmp_path / "m.mcap", capsys)
    assert code == 2 and "holds only the MCAP magic (8 bytes)" in text


def test_another_kind_of_file_is_refused(tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "x.mcap").write_text("hello, I am a text file\n")
    code, text = replay(tmp_path / "x.mcap", capsys)
    assert code == 2 and "is not an MCAP file" in text


def test_an_mcap_file_of_another_profile_is_refused(tmp_path: Path) -> None:
    from mcap.writer import Writer

    path = tmp_path / "other.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2")
        w.finish()
    with pytest.raises(SessionFileError, match="not a fourphase session"):
        load_session(path)


def test_a_session_without_state_names_what_it_holds(tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    code, text = replay_without("/state", tmp_path, capsys)
    assert code == 2 and "holds no /state channel" in text and "/cmd" in text


@pytest.mark.parametrize("fraction", [0.05, 0.5, 0.97])
def test_a_truncated_session_replays_what_was_flushed_and_says_how_much(
        tmp_path: Path, fraction: float, capsys: pytest.CaptureFixture[str]) -> None:
    data = RUN.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * fraction)])
    try:
        session = load_session(cut)
    except SessionFileError as exc:  # cut before the first /state chunk: nothing to replay
        assert "no /state" in str(exc) and "recovered" in str(exc)
        code, text = replay(cut, capsys)
        assert code == 2
        return
    assert session.truncated and "recovered" in session.problem
    code, text = replay(cut, capsys)
    assert "truncated session" in text and "recovered" in text
    assert code == 0, text  # what is there replays bit-exactly


def test_one_state_message_of_bad_json_is_named_with_how_many_were_usable(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = rewrite(RUN, tmp_path / "json.mcap",
                  lambda topic, i, data: data[:-7] if (topic, i) == ("/state", 42) else data)
    with pytest.raises(SessionContentError, match="/state message 42") as exc:
        load_session(bad).topic("/state")
    assert exc.value.usable == 42
    code, text = replay(bad, capsys)
    assert code == 2
    assert "/state message 42" in text and "not valid JSON" in text
    assert "the 42 /state messages before it are usable" in text


def test_a_state_message_missing_a_field_names_the_field(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = rewrite(RUN, tmp_path / "field.mcap", edit_json("/state", 7, lambda d: d.pop("t_us")))
    code, text = replay(bad, capsys)
    assert code == 2
    assert "/state message 7 lacks the field 't_us'" in text
    assert "the 7 /state messages before it" in text


def test_a_state_of_an_impossible_value_is_refused_clearly(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = rewrite(RUN, tmp_path / "value.mcap",
                  edit_json("/state", 3, lambda d: d.__setitem__("state", "EXPLODED")))
    code, text = replay(bad, capsys)
    assert code == 2 and "/state message 3" in text


def test_a_corrupt_frame_on_the_wire_is_an_input_divergence_not_a_crash(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    def flip(topic: str, i: int, data: bytes) -> bytes:
        if topic == "/link/rx" and i == 100:
            return data[:20] + bytes([data[20] ^ 0x55]) + data[21:]
        return data

    bad = rewrite(RUN, tmp_path / "frame.mcap", flip)
    code, text = replay(bad, capsys)
    assert code == 3 and "input divergence" in text and "/state" in text


def test_a_hand_written_session_without_answers_has_nothing_to_rerun(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "hand.mcap"
    with SessionRecorder(path) as rec:
        rec.write("/state", 0, {"sample_seq": 0, "answered": False})
    code, text = replay(path, capsys)
    assert code == 2 and "lacks the field" in text


def test_events_that_are_not_objects_are_ignored(tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    bad = rewrite(RUN, tmp_path / "ev.mcap", lambda topic, i, data: json.dumps([1, 2]).encode()
                  if (topic, i) == ("/events", 4) else data)
    code, _ = replay(bad, capsys)
    assert code == 0


def test_a_command_message_of_bad_json_stops_the_replay_there_and_says_so(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = rewrite(RUN, tmp_path / "cmdjson.mcap",
                  lambda topic, i, data: b"{oops" if (topic, i) == ("/cmd", 77) else data)
    code, text = replay(bad, capsys)
    assert code == 2
    assert "/cmd message 77" in text and "not valid JSON" in text
    assert "the 77 steps before it were re-run" in text


def test_a_run_session_without_link_tx_says_its_states_cannot_be_checked_not_that_they_differ(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, text = replay_without("/link/tx", tmp_path, capsys)
    assert code == 0, text
    assert "input divergence" not in text
    assert "which is not recorded: the recorded STATEs cannot be checked" in text


def test_a_session_without_events_does_not_call_its_link_tx_missing(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, text = replay_without("/events", tmp_path, capsys)
    assert code == 0, text
    assert "no segment events" in text and "no raw bytes recorded (/link/tx)" not in text


def test_a_run_session_without_cmd_compares_the_rest_and_is_not_an_input_divergence(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, text = replay_without("/cmd", tmp_path, capsys)
    assert code == 0, text
    assert "no /cmd recorded: the" in text and "CMDs on /link/tx are not compared" in text
    assert "(not recorded: /cmd)" in text


def test_a_damaged_chunk_in_the_middle_is_skipped_and_the_chunks_after_it_are_read(
        tmp_path: Path) -> None:
    from mcap.reader import make_reader

    bad = tmp_path / "damaged.mcap"
    (middle,) = damage(RUN, bad, [len(chunks(RUN)) // 2])
    session = load_session(bad)
    assert session.damaged and not session.truncated
    (gap,) = session.gaps
    assert (gap.byte_start, gap.byte_end) == (middle.chunk_start_offset,
                                              middle.chunk_start_offset + middle.chunk_length)
    assert (gap.log_start_ns, gap.log_end_ns) == (middle.message_start_time,
                                                  middle.message_end_time)
    official: dict[str, list[tuple[int, bytes]]] = {}
    with open(RUN, "rb") as f:
        for _, channel, m in make_reader(f).iter_messages(log_time_order=False):
            official.setdefault(channel.topic, []).append((m.log_time, bytes(m.data)))
    total = sum(len(v) for v in official.values())
    kept = sum(len(v) for v in session.raw.values())
    assert gap.lost == total - kept > 0
    assert f"bytes {gap.byte_start}-{gap.byte_end}" in session.problem
    assert f"log time {middle.message_start_time / 1e9:.3f}-" in session.problem
    assert f"{kept} of {total} messages recovered" in session.problem
    # every message outside the damaged chunk, before and after it, in order
    for topic, msgs in session.raw.items():
        n = gap.before.get(topic, 0)
        assert [(t, bytes(d)) for t, d in msgs[:n]] == official[topic][:n]
        lost = len(official[topic]) - len(msgs)
        assert [(t, bytes(d)) for t, d in msgs[n:]] == official[topic][n + lost:]
    assert session.count("/state") > gap.before["/state"]  # the chunks after it were read


def test_a_damaged_session_replays_up_to_its_gap_and_says_what_it_left_out(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "damaged.mcap"
    damage(RUN, bad, [len(chunks(RUN)) // 2])
    after = load_session(bad).count("/state") - load_session(bad).gaps[0].before["/state"]
    code, text = replay(bad, capsys)
    assert code == 0, text  # what is there up to the gap replays bit-exactly
    assert "warning: damaged session" in text and "truncated" not in text
    assert "the session has 1 gap, bytes" in text
    assert f"the {after} /state messages read after it are neither checked nor re-run" in text
    assert "verdict: bit-exact up to the gap (log time" in text


def test_two_damaged_chunks_are_both_named(tmp_path: Path) -> None:
    bad = tmp_path / "damaged.mcap"
    hit = damage(RUN, bad, [2, 6])
    session = load_session(bad)
    assert [g.byte_start for g in session.gaps] == [c.chunk_start_offset for c in hit]
    assert session.problem.startswith("2 damaged chunks skipped: bytes ")


def test_a_damaged_chunk_with_a_damaged_summary_is_read_up_to_it_and_called_damaged(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "damaged.mcap"
    (middle,) = damage(RUN, bad, [len(chunks(RUN)) // 2], summary=True)
    session = load_session(bad)
    assert session.damaged and not session.truncated
    assert "index unreadable" in session.problem and "read up to the damage" in session.problem
    assert f"damaged at bytes {middle.chunk_start_offset}-" in session.problem
    assert max(t for t, _ in session.raw["/state"]) < middle.message_start_time
    code, text = replay(bad, capsys)
    assert code == 0, text
    assert "warning: damaged session" in text and "nothing after it could be read" in text


def test_the_verdict_names_only_the_outputs_it_compared(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, text = replay(RUN, capsys)
    assert code == 0 and "decisions, commands and observations reproduced" in text, text
    code, text = replay_without("/cmd", tmp_path, capsys)
    assert code == 0, text
    assert "verdict: bit-exact" in text and "decisions and observations reproduced" in text
    assert "commands" not in text.split("verdict:")[1]
