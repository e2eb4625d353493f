"""``fourphase run --live``: a real WebSocket client against the real foxglove-sdk server.

The gateway runs in its own process; the client speaks the Foxglove WebSocket protocol
(subprotocol ``foxglove.sdk.v1``, which foxglove-sdk 0.30 requires; the older name
``foxglove.websocket.v1`` is refused by it), gets the advertised channels with their JSON
Schemas, subscribes to ``/state`` and decodes the binary message frames.
"""

from __future__ import annotations

import asyncio
import json
import socket
import struct
import subprocess
import sys
from pathlib import Path
from typing import Any

import jsonschema
import pytest
import websockets
from mcap.reader import make_reader

from gateway.cli import build_parser, main
from gateway.live import LIVE_TOPICS, LiveViewError, parse_live_address
from gateway.record_worker import BackgroundRecorder
from gateway.schemas import RAW_TOPICS, SCHEMAS, TOPICS

from ..realtime import realtime
from .netprocs import listening

FOURPHASE = [sys.executable, "-m", "gateway.cli"]
SUBPROTOCOL = "foxglove.sdk.v1"


def start_gateway(cwd: Path, *args: str) -> subprocess.Popen[str]:
    return subprocess.Popen([*FOURPHASE, "run", "--no-rt", "--quiet", *args], cwd=cwd,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def live_url(proc: subprocess.Popen[str]) -> str:
    """The ws:// URL the gateway printed (it prints it before the session starts)."""
    assert proc.stdout is not None
    for _ in range(5):
        line = proc.stdout.readline()
        if line.startswith("live view: "):
            return line.split()[2]
    raise AssertionError(f"no live view line; stderr: {proc.stderr.read() if proc.stderr else ''}")


async def watch(url: str, topics: tuple[str, ...], n: int, timeout: float = 20.0
                ) -> tuple[dict[str, dict[str, Any]], dict[str, list[tuple[int, dict[str, Any]]]]]:
    """Connect, collect the advertised channels, subscribe to ``topics``, decode ``n``
    messages of the first topic (and whatever of the others arrives meanwhile)."""
    async with websockets.connect(url, subprotocols=[SUBPROTOCOL]) as ws:  # type: ignore[list-item]
        assert ws.subprotocol == SUBPROTOCOL
        channels: dict[str, dict[str, Any]] = {}
        info = json.loads(await asyncio.wait_for(ws.recv(), timeout))
        assert info["op"] == "serverInfo" and info["name"] == "fourphase"
        assert info["capabilities"] == []  # read-only: no publishing, services, parameters
        while not set(LIVE_TOPICS) <= set(channels):
            msg = json.loads(await asyncio.wait_for(ws.recv(), timeout))
            if msg["op"] == "advertise":
                channels.update({c["topic"]: c for c in msg["channels"]})
        subs = {k + 1: topic for k, topic in enumerate(topics)}
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": sid, "channelId": channels[t]["id"]} for sid, t in subs.items()]}))
        got: dict[str, list[tuple[int, dict[str, Any]]]] = {t: [] for t in topics}
        while len(got[topics[0]]) < n:
            frame = await asyncio.wait_for(ws.recv(), timeout)
            if isinstance(frame, str):
                continue
            op, sid, log_ns = struct.unpack_from("<BIQ", frame)
            assert op == 1  # MessageData
            got[subs[sid]].append((log_ns, json.loads(frame[13:])))
        return channels, got


@pytest.mark.hil
@realtime  # a whole session on the simulated robot must run to its end on a shared machine
def test_a_live_session_serves_the_files_channels_and_a_client_decodes_real_states(
        tmp_path: Path) -> None:
    proc = start_gateway(tmp_path, "--live", "127.0.0.1:0", "--duration", "8", "--log",
                         "s.mcap")
    try:
        url = live_url(proc)
        channels, got = asyncio.run(watch(url, ("/state", "/timing"), 100))
    finally:
        out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, out + err
    # the same topics and schemas as the file; the raw link bytes are left out
    assert set(channels) == set(TOPICS) and not set(channels) & set(RAW_TOPICS)
    for topic, ch in channels.items():
        assert ch["encoding"] == "json" and ch["schemaEncoding"] == "jsonschema"
        assert ch["schemaName"] == TOPICS[topic]
        assert json.loads(ch["schema"]) == SCHEMAS[TOPICS[topic]]
    states = got["/state"]
    for _, st in states:
        jsonschema.validate(st, SCHEMAS["fourphase.State"])
    seqs = [st["sample_seq"] for _, st in states]
    assert seqs == sorted(seqs) and seqs[-1] - seqs[0] >= 99  # a live stream, in order
    assert {st["state"] for _, st in states[-50:]} == {"ARMED"}  # (the first may be CONFIGURED)
    assert sum(st["answered"] for _, st in states) >= 0.9 * len(states)
    assert got["/timing"], "a second subscription gets its own messages"
    # the file has the same schema on /state, and the live log times are the file's
    with open(tmp_path / "s.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        schema = next(s for s in summary.schemas.values() if s.name == "fourphase.State")
        assert json.loads(schema.data) == json.loads(channels["/state"]["schema"])
        file_times = {json.loads(m.data)["sample_seq"]: m.log_time
                      for _, _, m in reader.iter_messages(topics=["/state"])}
    assert all(file_times[st["sample_seq"]] == t for t, st in states)


@pytest.mark.hil
@realtime
def test_live_only_with_log_none_records_nothing_and_still_serves(tmp_path: Path) -> None:
    proc = start_gateway(tmp_path, "--live", "127.0.0.1:0", "--duration", "5", "--log", "none")
    try:
        url = live_url(proc)
        _, got = asyncio.run(watch(url, ("/state",), 40))
    finally:
        out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, out + err
    assert len(got["/state"]) >= 40
    assert "session log" not in out and not list(tmp_path.rglob("*.mcap"))


def _wait_listening(proc: subprocess.Popen[str]) -> list[tuple[str, int]]:
    assert proc.stdout is not None
    while not (line := proc.stdout.readline()).startswith("live view: "):
        assert line, "no live view line"
    addrs = listening(proc.pid)  # the line is printed once the server listens
    assert ("reachable from the network" in line) == any(h != "127.0.0.1" for h, _ in addrs)
    return addrs


@pytest.mark.hil
def test_nothing_listens_without_live_and_loopback_unless_another_address_is_named(
        tmp_path: Path) -> None:
    proc = start_gateway(tmp_path, "--duration", "3", "--log", "none")
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().startswith("device:")
        proc.stdout.readline()  # "running ...": the session has started
        assert listening(proc.pid) == []
    finally:
        out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, out + err
    # --live PORT: loopback only
    proc = start_gateway(tmp_path, "--live", "0", "--duration", "3", "--log", "none")
    try:
        addrs = _wait_listening(proc)
    finally:
        proc.communicate(timeout=60)
    assert [h for h, _ in addrs] == ["127.0.0.1"], addrs
    # a remote address only when named, and then it is reachable from outside loopback
    proc = start_gateway(tmp_path, "--live", "0.0.0.0:0", "--duration", "4", "--log", "none")
    try:
        addrs = _wait_listening(proc)
        host, port = addrs[0]
        assert host == "0.0.0.0", addrs
        own = _own_address()
        if own is not None:
            with socket.create_connection((own, port), timeout=2):
                pass
    finally:
        out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, out + err


def _own_address() -> str | None:
    """This machine's address on its default route, if it has one."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.connect(("192.0.2.1", 9))
        addr: str = s.getsockname()[0]
    except OSError:
        return None
    finally:
        s.close()
    return None if addr.startswith("127.") else addr


def test_live_without_an_address_means_loopback_8765() -> None:
    args = build_parser().parse_args(["run", "--live"])
    assert parse_live_address(args.live) == ("127.0.0.1", 8765)
    assert build_parser().parse_args(["run"]).live is None
    assert parse_live_address("9000") == ("127.0.0.1", 9000)
    assert parse_live_address("[::1]:9000") == ("::1", 9000)
    assert parse_live_address("localhost") == ("localhost", 8765)


@pytest.fixture
def busy_port() -> Any:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen()
    yield s.getsockname()[1]
    s.close()


BAD_LIVE = [
    ("nope:xx", "the port must be a number"),
    ("127.0.0.1:99999", "the port must be a number within 0..65535"),
    (":8765", "no host before the port"),
    ("[::1", "write an IPv6 address as [ADDRESS]:PORT"),
    ("::1:8765", "write an IPv6 address as [ADDRESS]:PORT"),
    ("no-such-host.invalid:8765", "no such host"),
    ("203.0.113.77:8765", "not an address of this machine"),
    ("BUSY", "the address is in use"),
]


@pytest.mark.parametrize(("value", "message"), BAD_LIVE, ids=[v for v, _ in BAD_LIVE])
def test_a_bad_live_address_is_refused_before_anything_is_created(
        value: str, message: str, busy_port: int, tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.chdir(tmp_path)
    if value == "BUSY":
        value = f"127.0.0.1:{busy_port}"
    code = main(["run", "--no-rt", "--live", value, "--duration", "1"])
    out, err = capsys.readouterr()
    assert code == 2, out + err
    assert message in err and "Traceback" not in err
    assert not (tmp_path / "sessions").exists()


def test_the_recorder_child_refuses_an_address_taken_meanwhile_and_creates_no_file(
        busy_port: int, tmp_path: Path) -> None:
    from gateway.exceptions import RecorderError

    with pytest.raises(RecorderError, match="in use"):
        BackgroundRecorder(tmp_path / "s.mcap", live=("127.0.0.1", busy_port))
    assert not (tmp_path / "s.mcap").exists()
    with pytest.raises(RecorderError, match="nothing to do"):
        BackgroundRecorder(None)
    assert issubclass(LiveViewError, Exception)
