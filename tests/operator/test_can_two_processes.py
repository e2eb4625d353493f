"""A CAN session between two processes from the command line, over python-can's
``udp_multicast`` interface: ``fourphase device serve --can URL`` in one process,
``fourphase run --port URL`` in another.

Every test gets its own UDP port (a bus *is* its port on Linux, ``gateway/can_link.py``),
so concurrent test runs on this shared machine do not share a bus.
"""

from __future__ import annotations

import os
import random
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from firmware_proto.messages import DeviceState, State, ValveMode
from gateway.can_link import open_can_port, parse_can_url
from gateway.link import SerialLink
from replay.reader import load_session

from ..realtime import realtime

pytestmark = pytest.mark.hil

FOURPHASE = [sys.executable, "-m", "gateway.cli"]


def free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("", 0))
    port: int = s.getsockname()[1]
    s.close()
    return port


def bus_url(node: int = 1) -> str:
    group = f"239.74.{random.randrange(256)}.{random.randrange(1, 255)}"
    return f"can://udp_multicast/{group}?node={node}&port={free_udp_port()}"


def serve(url: str) -> subprocess.Popen[str]:
    dev = subprocess.Popen([*FOURPHASE, "device", "serve", "--can", url],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert dev.stdout is not None
    assert dev.stdout.readline().strip() == url
    return dev


def stop(dev: subprocess.Popen[str]) -> tuple[int, str]:
    dev.send_signal(signal.SIGINT)
    _, err = dev.communicate(timeout=15)
    return dev.returncode, err


@realtime
def test_a_can_session_between_two_processes_hands_shakes_walks_and_disarms(
        tmp_path: Path) -> None:
    url = bus_url(node=random.randrange(1, 128))
    dev = serve(url)
    try:
        run = subprocess.run([*FOURPHASE, "run", "--quiet", "--port", url, "--duration", "6",
                              "--log", str(tmp_path / "can.mcap")],
                             capture_output=True, text=True, timeout=120, check=False)
        assert run.returncode == 0, run.stdout + run.stderr
        # after the session the device is still on the bus, disarmed: its STATEs (for the
        # session that ended) say CONFIGURED with every valve in its safe mode
        link = SerialLink(open_can_port(url), url)
        try:
            deadline = time.monotonic() + 5
            after: list[State] = []
            while len(after) < 5 and time.monotonic() < deadline:
                after += [f.msg for f in link.receive(0.1) if isinstance(f.msg, State)]
        finally:
            link.close()
    finally:
        code, err = stop(dev)
    assert code == 0, err  # the device process ends cleanly on Ctrl-C
    assert "Traceback" not in err
    assert after, "the device stopped streaming"
    assert all(st.state == DeviceState.CONFIGURED for st in after)
    assert all(v.mode == ValveMode.LOCK for st in after for v in st.applied)

    session = load_session(tmp_path / "can.mcap")
    summary = session.topic("/summary")[-1][1]
    note = str({k: summary[k] for k in ("samples", "answered", "skipped", "lost", "late",
                                        "degraded", "host_us_p50", "host_us_p99",
                                        "latency_us_p50", "latency_us_p99", "safe_stop")})
    kinds = [e["kind"] for _, e in session.topic("/events")]
    assert "handshake" in kinds and "armed" in kinds, kinds
    assert summary["outcome"] == "completed", note
    assert "DISARM acknowledged" in summary["safe_stop"], note
    assert summary["caps"]["n_valves"] == 16, note
    # it walked: every leg went through Forward and Backward, driven by the device
    legs = {leg["leg"]: set() for leg in session.observations[0]["legs"]}
    for obs in session.observations:
        for leg in obs["legs"]:
            legs[leg["leg"]].add(leg["behaviour"])
    assert all({"Forward", "Backward"} <= b for b in legs.values()), (legs, note)
    driven = sum(1 for st in session.states if st["state"] == "ARMED"
                 and any(v["mode"] != "LOCK" for v in st["applied"]))
    assert driven > 0.5 * 6 * 200, note  # the device applied the commands
    assert summary["samples"] > 0.9 * 6 * 200, note
    assert summary["answered"] >= 0.97 * summary["samples"], note
    assert summary["lost"] <= 0.01 * summary["samples"], note  # UDP on loopback: ~none


def test_two_buses_on_one_machine_are_kept_apart_by_their_port() -> None:
    a, b = bus_url(), bus_url()
    assert parse_can_url(a).port != parse_can_url(b).port
    dev = serve(a)
    try:
        run = subprocess.run([*FOURPHASE, "run", "--no-rt", "--quiet", "--port", b,
                              "--duration", "1", "--reconnect", "0", "--log", "none"],
                             capture_output=True, text=True, timeout=60, check=False)
    finally:
        code, err = stop(dev)
    assert code == 0, err
    assert run.returncode == 1, run.stdout + run.stderr  # nobody answers on the other bus
    assert "no CAPS" in run.stdout + run.stderr


def _can_unshare_net() -> bool:
    if os.geteuid() != 0 or shutil.which("unshare") is None or shutil.which("ip") is None:
        return False
    return subprocess.run(["unshare", "-n", "true"], capture_output=True,
                          check=False).returncode == 0


# unshare (util-linux) and ip (iproute2) come with scripts/setup.sh --test; root is the one
# thing it cannot give (a network namespace)
@pytest.mark.skipif(not _can_unshare_net(), reason="needs root, unshare and ip")
def test_without_a_multicast_route_it_says_what_to_add_and_with_it_loopback_works(
        tmp_path: Path) -> None:
    # A network namespace with only `lo`: no route for multicast, as on a machine with no
    # network.  The bus cannot be opened, and the message says which route to add ...
    url = bus_url()
    group = parse_can_url(url).channel
    cmd = " ".join(FOURPHASE) + f" device serve --can '{url}' --duration 1"
    r = subprocess.run(["unshare", "-n", "sh", "-c", f"ip link set lo up && {cmd}"],
                       capture_output=True, text=True, timeout=60, check=False)
    assert r.returncode == 2, r.stdout + r.stderr
    assert "No such device" in r.stderr
    assert f"sudo ip route add {group}/32 dev lo" in r.stderr and "Traceback" not in r.stderr
    # ... and with that route a session runs on loopback alone
    run = " ".join(FOURPHASE) + f" run --no-rt --quiet --port '{url}' --duration 2 --log none"
    script = (f"ip link set lo up && ip route add {group}/32 dev lo || exit 9\n"
              f"{cmd.replace('--duration 1', '--duration 30')} > /dev/null 2>&1 &\n"
              f"DEV=$!; sleep 1.5; {run}; rc=$?; kill $DEV; wait $DEV; exit $rc")
    r = subprocess.run(["unshare", "-n", "sh", "-c", script], capture_output=True, text=True,
                       timeout=60, check=False, cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "DISARM acknowledged" in r.stdout


BAD = [
    ("can://udp_multicast/10.0.0.1", "a udp_multicast channel is a multicast group address"),
    ("can://udp_multicast/239.1.1.1?port=70000", "port must be 1..65535"),
    ("can://udp_multicast/239.1.1.1?port=x", "node, bitrate and port must be integers"),
    ("can://virtual/bus?port=5", "port= is an option of udp_multicast only"),
    ("can://nosuch/x", "cannot open CAN bus nosuch/x"),
]


@pytest.mark.parametrize(("url", "message"), BAD, ids=[u for u, _ in BAD])
def test_a_bad_can_url_is_refused_clearly_by_both_sides(url: str, message: str,
                                                        tmp_path: Path) -> None:
    for argv in (["run", "--no-rt", "--port", url, "--duration", "1"],
                 ["device", "serve", "--can", url]):
        r = subprocess.run([*FOURPHASE, *argv], capture_output=True, text=True, timeout=60,
                           check=False, cwd=tmp_path)
        assert r.returncode == 2, r.stdout + r.stderr
        assert message in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "sessions").exists()
