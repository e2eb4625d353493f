"""The faithful replay: sessions re-run bit for bit, every input checked against the wire."""

from __future__ import annotations

from pathlib import Path

import pytest

from gateway.cli import main as fourphase
from replay.divergence import EXIT_CODES
from replay.exceptions import ReplayMismatchError
from replay.reader import load_session
from replay.rerun import replay_file, rerun

from .sessions import CORPUS, RUN, SIMAVR, SIMS, edit_json, rewrite


@pytest.mark.parametrize("path", CORPUS, ids=lambda p: p.name)
def test_every_corpus_session_replays_bit_exactly(path: Path) -> None:
    session, rep = replay_file(path, jobs=1)
    assert rep.first is None, rep.first and rep.first.line()
    assert rep.steps == session.count("/cmd") > 500
    assert rep.compared["/cmd"] and rep.compared["/observation"]


@pytest.mark.parametrize("path", [RUN, SIMAVR], ids=lambda p: p.name)
def test_a_run_session_has_every_state_and_command_checked_against_the_wire(path: Path) -> None:
    session, rep = replay_file(path, jobs=2)
    assert rep.wire is not None and rep.wire.verified
    assert rep.wire.states_checked == session.count("/state")
    assert rep.wire.cmds_checked == session.count("/cmd")
    assert rep.compared["/timing"]


def test_a_sim_session_says_its_inputs_cannot_be_checked_against_the_wire() -> None:
    _, rep = replay_file(SIMS[0], jobs=1)
    assert rep.first is None and rep.wire is not None and not rep.wire.verified
    assert any("/link/rx" in n for n in rep.wire.notes)


def test_one_altered_ad_value_in_state_is_an_input_divergence_naming_it(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = rewrite(RUN, tmp_path / "adc.mcap",
                  edit_json("/state", 200, lambda d: d["adc"].__setitem__(3, d["adc"][3] + 300)))
    original = load_session(RUN).topic("/state")[200][1]
    _, rep = replay_file(bad, jobs=1)
    first = rep.first
    assert first is not None and first.kind == "input" and first.channel == "/state"
    assert (first.step, first.field) == (200, "adc[3]")
    assert (first.recorded, first.other) == (original["adc"][3] + 300, original["adc"][3])
    assert first.sample_seq == original["sample_seq"]
    assert fourphase(["replay", str(bad), "--jobs", "1"]) == EXIT_CODES["input"] == 3
    out = capsys.readouterr().out
    assert "input divergence at message 200" in out and "/state adc[3]" in out


def test_a_command_changed_on_the_wire_and_in_cmd_alike_is_a_command_divergence(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    session = load_session(RUN)
    k = 300
    cmd = session.topic("/cmd")[k][1]
    old = dict(cmd["valves"][0])
    new_mode = "LOCK" if old["mode"] != "LOCK" else "EXTEND"
    new = {"mode": new_mode, "duty": 0 if new_mode == "LOCK" else 100}
    # the frame on /link/tx must say the same, or it is an input divergence instead
    from firmware_proto import FrameDecoder
    from firmware_proto.messages import Cmd, Valve, ValveMode
    from replay.wire import encode_cmd

    tx_index = None
    n = 0
    for i, (_, data) in enumerate(session.raw["/link/tx"]):
        frames = FrameDecoder().feed(data)
        if frames and isinstance(frames[0].msg, Cmd):
            if n == k:
                tx_index, frame = i, frames[0]
                break
            n += 1
    assert tx_index is not None
    valves = (Valve(ValveMode[new_mode], new["duty"]), *frame.msg.valves[1:])
    raw = encode_cmd(Cmd(frame.msg.answers, valves), frame.session, frame.seq)

    def change(topic: str, i: int, data: bytes) -> bytes | None:
        if topic == "/link/tx" and i == tx_index:
            return raw
        return edit_json("/cmd", k, lambda d: d["valves"].__setitem__(0, new))(topic, i, data)

    bad = rewrite(RUN, tmp_path / "cmd.mcap", change)
    _, rep = replay_file(bad, jobs=1)
    first = rep.first
    assert first is not None and first.kind == "command", first and first.line()
    assert (first.step, first.channel, first.field) == (k, "/cmd", "valves[0].mode")
    assert (first.recorded, first.other) == (new_mode, old["mode"])
    assert fourphase(["replay", str(bad), "--jobs", "1"]) == 5
    assert "command divergence at step 300" in capsys.readouterr().out


def test_an_altered_observation_is_an_observation_divergence_with_its_field_path(
        tmp_path: Path) -> None:
    bad = rewrite(RUN, tmp_path / "obs.mcap", edit_json(
        "/observation", 123, lambda d: d["legs"][2].__setitem__("behaviour", "Protect")))
    _, rep = replay_file(bad, jobs=1)
    first = rep.first
    assert first is not None and first.kind == "observation"
    assert (first.step, first.field, first.recorded) == (123, "legs[2].behaviour", "Protect")
    assert first.exit_code == 6


def test_a_decision_the_runner_did_not_make_is_a_decision_divergence(tmp_path: Path) -> None:
    bad = rewrite(RUN, tmp_path / "timing.mcap", edit_json(
        "/timing", 50, lambda d: d.__setitem__("degraded", not d["degraded"])))
    _, rep = replay_file(bad, jobs=1)
    first = rep.first
    assert first is not None and first.kind == "decision" and first.exit_code == 4
    assert (first.step, first.channel, first.field) == (50, "/timing", "degraded")


def test_a_strict_rerun_raises_at_the_first_divergence(tmp_path: Path) -> None:
    bad = rewrite(RUN, tmp_path / "o.mcap", edit_json(
        "/observation", 10, lambda d: d.__setitem__("wci_ms", 1)))
    with pytest.raises(ReplayMismatchError, match="step 10"):
        rerun(load_session(bad), strict=True)


def test_another_code_version_is_named_and_strict_makes_it_an_error(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    def meta(name: str, rec: dict[str, str]) -> dict[str, str]:
        if name == "code_version":
            rec["version"] = "0.0.1+gdeadbee"
        return rec

    old = rewrite(RUN, tmp_path / "old.mcap", metadata=meta)
    assert fourphase(["replay", str(old), "--jobs", "1"]) == 0
    assert "recorded by fourphase 0.0.1+gdeadbee; running" in capsys.readouterr().out
    assert fourphase(["replay", str(old), "--strict"]) == 7
    captured = capsys.readouterr()
    assert "0.0.1+gdeadbee" in captured.out and "--strict" in captured.err


def test_another_robot_description_is_named_by_its_differing_keys(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    def meta(name: str, rec: dict[str, str]) -> dict[str, str]:
        if name == "robot":
            rec["description"] = rec["description"].replace("wci_ms = 500", "wci_ms = 520")
        return rec

    other = rewrite(RUN, tmp_path / "robot.mcap", metadata=meta)
    code = fourphase(["replay", str(other), "--jobs", "1"])
    out = capsys.readouterr().out
    assert "cpp.wci_ms: 520 -> 500" in out
    assert code == 6  # the recorded outputs came from WCI 500: the re-run with 520 differs


def test_a_segment_or_an_arming_that_never_was_on_the_wire_is_an_input_divergence(
        tmp_path: Path) -> None:
    from firmware_proto import FrameDecoder

    def drop_arm(topic: str, i: int, data: bytes) -> bytes | None:
        if topic == "/link/tx":
            frames = FrameDecoder().feed(data)
            if frames and frames[0].msg.TYPE.name == "ARM":
                return None
        return data

    bad = rewrite(RUN, tmp_path / "noarm.mcap", drop_arm)
    _, rep = replay_file(bad, jobs=1)
    assert rep.first is not None and (rep.first.kind, rep.first.channel, rep.first.field) == (
        "input", "/events", "armed")


def test_the_plot_is_written_where_replay_says_it_is(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert fourphase(["replay", str(SIMS[0]), "--jobs", "1", "--plot",
                      str(tmp_path / "behaviours")]) == 0
    assert f"behaviour plot: {tmp_path / 'behaviours.png'}\n" in capsys.readouterr().out
    assert [p.name for p in tmp_path.iterdir()] == ["behaviours.png"]


@pytest.mark.parametrize("where, says", [
    (".", "is a folder: name the plot's file"),
    ("b.xyz", "cannot write a plot as '.xyz'"),
    ("nowhere/b.png", "there is no folder"),
])
def test_a_plot_that_cannot_be_written_is_refused_before_the_rerun(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], where: str, says: str) -> None:
    code = fourphase(["replay", str(SIMS[0]), "--jobs", "1", "--plot", str(tmp_path / where)])
    out = capsys.readouterr()
    assert code == 2 and says in out.err and "Traceback" not in out.err
    assert out.out == ""  # nothing re-run
    assert not list(tmp_path.parent.glob(f"{tmp_path.name}.png"))
    assert not list(tmp_path.iterdir())


def test_a_plot_that_cannot_be_drawn_keeps_the_replays_verdict_and_exit_code_and_says_why(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = rewrite(RUN, tmp_path / "noobs.mcap",
                  lambda topic, i, data: None if topic == "/observation" else data)
    code = fourphase(["replay", str(bad), "--jobs", "1", "--plot", str(tmp_path / "b.png")])
    out = capsys.readouterr()
    assert code == 0, out.out + out.err  # the replay's own verdict: bit-exact
    assert "verdict: bit-exact" in out.out
    assert "no plot written:" in out.err and "has no /observation records" in out.err
    assert "the exit code is the replay's: 0" in out.err and "Traceback" not in out.err
    assert not (tmp_path / "b.png").exists()


def test_a_divergence_is_still_its_exit_code_when_the_plot_cannot_be_drawn(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    def change(topic: str, i: int, data: bytes) -> bytes | None:
        if topic == "/observation":
            return None
        if topic == "/summary":  # the recording claims one answer more than the re-run
            return edit_json("/summary", 0, lambda d: d.__setitem__(
                "answered", d["answered"] + 1))(topic, i, data)
        return data

    bad = rewrite(RUN, tmp_path / "noobs.mcap", change)
    code = fourphase(["replay", str(bad), "--jobs", "1", "--plot", str(tmp_path / "b.png")])
    out = capsys.readouterr()
    assert code == EXIT_CODES["decision"], out.out + out.err
    assert "verdict: decision divergence" in out.out
    assert "no plot written:" in out.err and "the exit code is the replay's: 4" in out.err


def test_with_no_rerun_a_plot_that_cannot_be_drawn_exits_2(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = rewrite(RUN, tmp_path / "noobs.mcap",
                  lambda topic, i, data: None if topic == "/observation" else data)
    code = fourphase(["replay", str(bad), "--no-rerun", "--plot", str(tmp_path / "b.png")])
    out = capsys.readouterr()
    assert code == 2 and "no plot written:" in out.err
    assert "exit code is the replay's" not in out.err
