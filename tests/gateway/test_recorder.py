"""The session file: complete, typed, and honest about a full disk; the recorder in a child."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import jsonschema
import pytest
from mcap.reader import make_reader

from gateway.exceptions import RecorderError, RecorderWriteError
from gateway.record_worker import BackgroundRecorder
from gateway.recorder import SessionRecorder
from gateway.schemas import SCHEMAS, JsonEncoder, cmd_to_json, state_to_json
from replay.reader import load_session

DEV_FULL = Path("/dev/full")


def test_a_write_to_a_full_disk_fails_the_recorder_with_what_was_kept() -> None:
    rec = SessionRecorder(DEV_FULL, overwrite=True, flush_every_s=0.01)
    with pytest.raises(RecorderWriteError, match="No space left on device") as err:
        for i in range(100):
            rec.write("/events", i * 10_000_000, {"level": "info", "text": f"line {i}"})
    assert "0 of" in err.value.recorded and "messages" in err.value.recorded
    assert rec.failure is not None
    with pytest.raises(RecorderWriteError, match="failed earlier"):
        rec.write("/events", 0, {"level": "info", "text": "after"})
    rec.close({"x": 1})  # a failed recorder only closes its file: no second traceback
    assert rec.closed


def test_attachments_and_metadata_are_read_back_by_the_official_reader(tmp_path: Path) -> None:
    path = tmp_path / "a.mcap"
    with SessionRecorder(path, {"run": {"seed": 3}}) as rec:
        rec.add_attachment("robot.toml", "application/toml", b"name = 'x'\n", 5)
        rec.write("/events", 10, {"level": "info", "kind": "note", "text": "hello"})
    with open(path, "rb") as f:
        reader = make_reader(f)
        attachments = {a.name: a for a in reader.iter_attachments()}
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    assert attachments["robot.toml"].data == b"name = 'x'\n"
    assert attachments["robot.toml"].media_type == "application/toml"
    assert json.loads(metadata["run"]["seed"]) == 3
    assert "code_version" in metadata


def test_the_summary_is_stamped_at_the_end_of_the_session(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    rec = SessionRecorder(path)
    rec.write("/state", 1_000, {"sample_seq": 0, "answered": True})
    rec.write("/events", 7_000_000_000, {"level": "info", "text": "late"})
    rec.close({"url": "x", "stop_reason": "done", "wall_s": 7.0, "samples": 0, "answered": 0})
    session = load_session(path)
    (log_ns, _), = session.topic("/summary")
    assert log_ns == 7_000_000_000


def test_the_fast_encoder_writes_the_same_json_as_the_dict_forms() -> None:
    from firmware_proto.messages import (
        LOCKED,
        Cmd,
        DeviceState,
        State,
        StateFlags,
        Valve,
        ValveMode,
    )
    from gateway.controller import Controller
    from gateway.robot import load_robot

    valves = tuple(Valve(ValveMode(i % 3), i * 6) for i in range(16))
    st = State(123, 4, tuple(range(16)), 0x5A5, 9, 100, valves, DeviceState.STALE,
               StateFlags.STALE | StateFlags.LATE)
    enc = JsonEncoder()
    assert json.loads(enc.state(st, False, 2)) == {**state_to_json(st, False), "segment": 2}
    assert json.loads(enc.cmd(7, 4, valves, 0)) == cmd_to_json(Cmd(4, valves), 7, 0)
    ctrl = Controller(load_robot(), learn=True, seed=1)
    for k in range(300):
        obs = ctrl.step(State(k * 5000, k, (512,) * 16, 0, 0, 0, LOCKED,
                              DeviceState.ARMED, StateFlags.NONE)).observation
        assert json.loads(enc.observation(obs)) == json.loads(json.dumps(obs.to_dict()))


def test_without_a_segment_the_fast_encoder_writes_the_dict_forms_byte_for_byte() -> None:
    # what `fourphase sim --log` writes: the bytes the recorder would write for the dicts
    from firmware_proto.messages import LOCKED, Cmd, DeviceState, State, StateFlags
    from gateway.controller import Controller
    from gateway.robot import load_robot

    def dumps(d: object) -> bytes:
        return json.dumps(d, separators=(",", ":")).encode()

    enc = JsonEncoder()
    ctrl = Controller(load_robot(), learn=True, seed=1)
    for k in range(300):
        st = State(k * 5000, k, tuple((512 + 37 * k + i) % 1024 for i in range(16)),
                   k % 4096, k, k * 5000, LOCKED, DeviceState.ARMED, StateFlags.CMD_APPLIED)
        res = ctrl.step(st)
        assert enc.state(st, True, None) == dumps(state_to_json(st))
        assert enc.cmd(k, k, res.command, None) == dumps(cmd_to_json(Cmd(k, res.command), k))
        assert enc.observation(res.observation) == dumps(res.observation.to_dict())


@pytest.mark.parametrize("name", sorted(SCHEMAS))
def test_every_schema_is_a_valid_json_schema(name: str) -> None:
    jsonschema.Draft202012Validator.check_schema(SCHEMAS[name])


def test_the_background_recorder_writes_a_whole_session_from_a_child_process(
    tmp_path: Path,
) -> None:
    path = tmp_path / "bg.mcap"
    rec = BackgroundRecorder(path, {"run": {"seed": 1}}, flush_every_s=0.05)
    rec.add_attachment("robot.toml", "application/toml", b"x = 1\n")
    for i in range(2000):
        rec.write("/events", i * 1_000_000, {"level": "info", "text": str(i)})
        rec.write("/link/rx", i * 1_000_000, bytes([i % 256]) * 40)
        rec.commit()
    rec.close({"url": "u", "stop_reason": "done", "wall_s": 2.0, "samples": 0, "answered": 0},
              2_000_000_000)
    with open(path, "rb") as f:
        reader = make_reader(f)
        topics: dict[str, int] = {}
        for _, channel, _ in reader.iter_messages():
            topics[channel.topic] = topics.get(channel.topic, 0) + 1
        assert [a.name for a in reader.iter_attachments()] == ["robot.toml"]
    assert topics == {"/events": 2000, "/link/rx": 2000, "/summary": 1}


def test_the_background_recorder_refuses_an_existing_file_before_starting(
    tmp_path: Path,
) -> None:
    path = tmp_path / "x.mcap"
    path.write_bytes(b"")
    with pytest.raises(RecorderError, match="exists"):
        BackgroundRecorder(path)


def test_a_child_recorder_on_a_full_disk_is_reported_at_a_commit_not_hidden() -> None:
    rec = BackgroundRecorder(DEV_FULL, overwrite=True, flush_every_s=0.01)
    deadline = time.monotonic() + 10
    with pytest.raises(RecorderWriteError, match="No space left on device"):
        i = 0
        while time.monotonic() < deadline:
            rec.write("/events", i * 20_000_000, {"level": "info", "text": "x" * 100})
            rec.commit()
            i += 1
            time.sleep(0.001)
    with pytest.raises(RecorderWriteError):
        rec.close()


def test_a_parent_that_dies_still_leaves_an_indexed_file(tmp_path: Path) -> None:
    path = tmp_path / "orphan.mcap"
    script = (
        "import os\n"
        "from gateway.record_worker import BackgroundRecorder\n"
        f"rec = BackgroundRecorder({str(path)!r})\n"
        "for i in range(500):\n"
        "    rec.write('/events', i * 1000, {'level': 'info', 'text': str(i)})\n"
        "    rec.commit()\n"
        "os._exit(9)  # no close: as if the gateway were killed\n"
    )
    proc = subprocess.run([sys.executable, "-c", script], timeout=60, check=False)
    assert proc.returncode == 9
    deadline = time.monotonic() + 20
    summary = None
    while time.monotonic() < deadline:
        try:
            with open(path, "rb") as f:
                summary = make_reader(f).get_summary()
            if summary is not None:
                break
        except Exception:  # the child is still finishing the file
            pass
        time.sleep(0.1)
    assert summary is not None, "the child finished the file with its index"
    assert summary.statistics is not None and summary.statistics.message_count == 500
