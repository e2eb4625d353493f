"""Issue 16 on the real firmware in simavr, in simulated time (no wall clock, no pty).

The harness's scripted host (``fp_simavr --host``, hil/simavr/fp_host.c) asks CAPS for the
highest rate, configures it and answers every sample, at 57600, 115200 and 1 000 000 baud
in both protocol versions: every sample must arrive, none may be dropped for want of
transmit room, every command must reach the coils (and a reversing channel must never have
both coils on).  No timing figure is asserted here: bench/bench_firmware.py prints those.
A second case checks the A/D scan is fresh: every channel of every STATE was converted
within the sample period that STATE closes (spec.md 6).
"""

from __future__ import annotations

import subprocess
from dataclasses import dataclass
from pathlib import Path

import pytest

from firmware_proto import SCHEMA_HASH
from firmware_proto.linkrate import link_max_rate_hz
from firmware_proto.messages import Config, Hello, State
from hil.plant import HeldPlant
from hil.simavr import SimavrBoard
from hil.simavr.board import FIRMWARE_DIR, HARNESS_BIN, ensure_built

from ..simavr_tools import needs_simavr
from .test_simavr_board import SESSION, Host

pytestmark = [
    pytest.mark.simavr,
    pytest.mark.hil,
    needs_simavr,
]

F_CPU = 16_000_000
SCAN_MAX_HZ = 500  #: the firmware's own limit (its 16-channel A/D scan)


def line_bits_per_s(baud: int) -> int:
    """The rate the UART really runs at (U2X, UBRR rounded), as avr/main.c computes it."""
    ubrr = (F_CPU + 4 * baud) // (8 * baud) - 1
    return F_CPU // (8 * (ubrr + 1))


@dataclass
class Run:
    stats: dict[str, float]
    host: dict[str, float]
    cmd_lines: int


def _kv(line: str) -> dict[str, float]:
    return {k: float(v) for k, _, v in (item.partition("=") for item in line.split()[1:])}


@pytest.fixture(scope="module")
def elves(tmp_path_factory: pytest.TempPathFactory) -> dict[int, Path]:
    """The firmware built for each baud rate (1 Mbaud is the default build)."""
    elf, _ = ensure_built()
    out = {1_000_000: elf}
    for baud in (57600, 115200):
        build = tmp_path_factory.mktemp(f"fw{baud}")
        subprocess.run(["make", "-s", "-C", str(FIRMWARE_DIR), f"BUILD={build}",
                        f"BAUD={baud}", "all"], check=True, timeout=300)
        out[baud] = build / "firmware.elf"
    return out


def host_run(elf: Path, spec: str, tmp: Path) -> Run:
    timing = tmp / "timing.txt"
    proc = subprocess.run([str(HARNESS_BIN), "--elf", str(elf), "--host", spec,
                           "--timing", str(timing)],
                          capture_output=True, text=True, timeout=300, check=True)
    lines = proc.stdout.splitlines()
    stats = _kv(next(s for s in lines if s.startswith("stats ")))
    host = _kv(next(s for s in lines if s.startswith("host ")))
    cmds = sum(1 for ln in timing.read_text().splitlines() if ln.startswith("cmd "))
    return Run(stats, host, cmds)


@pytest.mark.parametrize("baud", [57600, 115200, 1_000_000])
@pytest.mark.parametrize("minor", [0, 1])
def test_at_the_caps_rate_every_sample_arrives_and_every_command_moves_the_coils(
    elves: dict[int, Path], tmp_path: Path, baud: int, minor: int
) -> None:
    r = host_run(elves[baud], f"minor={minor},rate=0,answer_us=300,seconds=1", tmp_path)
    h, st = r.host, r.stats
    limit = link_max_rate_hz(line_bits_per_s(baud), minor, SCAN_MAX_HZ)
    assert h["caps_max_rate"] == limit and h["rate"] == limit
    # (counted by when they end on the line: the first ones wait behind the ACKs)
    assert abs(h["states"] - limit) <= 2, f"{h['states']} samples in 1 s at {limit} Hz"
    assert abs(h["device_hz"] - limit) < 0.01 * limit  # by the device's clock
    assert h["lost"] == 0, "a sample is missing (sample_seq gap)"
    assert st["tx_dropped"] == 0, "a STATE was dropped for want of transmit room"
    assert h["errors"] == 0 and h["not_armed"] == 0
    assert (h["compact"] > 0) == (minor == 1) and h["full"] + h["compact"] == h["states"]
    assert h["bytes_per_state"] < (46 if minor else 91)
    # each command flips every channel EXTEND <-> CONTRACT: it must show at the coils,
    # and never with both coils of a channel on
    assert r.cmd_lines >= h["cmds"] > 0.9 * limit
    assert st["both_on"] == 0


class TimeCodedPlant(HeldPlant):
    """Every A/D channel reads the plant's time in milliseconds (mod 1024)."""

    def sense(self) -> tuple[tuple[int, ...], int]:
        _, di = super().sense()
        now_ms = (self.t_us // 1000) % 1024
        return tuple(now_ms for _ in range(16)), di


@pytest.mark.parametrize("rate", [500, 100])
def test_every_channel_of_a_state_is_from_its_own_sample_period(rate: int) -> None:
    with SimavrBoard(plant=TimeCodedPlant(), lockstep=True) as board:
        host = Host(board.url)
        host.send(Hello(1, 1, SESSION, SCHEMA_HASH))
        host.send(Config(rate_hz=rate))
        states = [f.msg for f in host.frames(0.8) if isinstance(f.msg, State)]
    # (lock-step runs faster than real time: the pty may drop what this host cannot read
    # in time, so not every sample arrives here; the scripted-host case counts them)
    states = [s for s in states if s.sample_seq >= 2]  # (after the CONFIG's restart)
    assert len(states) > 20
    period_ms = 1000 // rate
    for s in states:
        t_ms = s.t_us // 1000
        ages = [(t_ms - v + 512) % 1024 - 512 for v in s.adc]  # ms before the sample
        # the scan (1.66 ms) ends at the sample; the device clock and the plant's differ by
        # up to a millisecond and both are read in whole milliseconds: a channel from the
        # previous period would be at least a period (2 or 10 ms) older than that
        assert min(ages) >= -2 and max(ages) <= 2, (s.sample_seq, ages, period_ms)
