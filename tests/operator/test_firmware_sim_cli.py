"""``fourphase firmware sim --terrain T``: the real firmware in simavr with the robot model as
its plant, in its own process, walked by ``fourphase run --port <its pty>`` in another.

"Every sample answered", honestly: three busy processes share this 2-core machine (simavr
pacing the AVR in real time, the model answering the harness every AVR millisecond, the
gateway), and other engineers' tests run beside them.  With the gateway's real-time
self-test in effect (SCHED_FIFO; the default of ``fourphase run``) a 10 s walk was measured
with 0 skipped of ~2000 samples on a quiet machine and 0-8 skipped (<= 0.4 %) at a load
average of 3; without it, ~1.5 % were skipped.  The firmware's real time also slips under
load (simavr made 92-99 % of the 2000 samples in 10 s), and the device flagged 0-3.5 % of
the commands late.  So "every sample answered" is asserted as: no sample lost on the way,
at least 99 % of the samples the gateway received answered (at most 1 % skipped), at most
5 % late at the device, and at least 80 % of duration x rate samples made.  A run disturbed
from outside is re-run (``tests/realtime.py``).
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from replay.reader import load_session

from ..realtime import realtime
from ..simavr_tools import needs_simavr

FOURPHASE = [sys.executable, "-m", "gateway.cli"]


def start_sim(*args: str) -> tuple[subprocess.Popen[str], str]:
    proc = subprocess.Popen([*FOURPHASE, "firmware", "sim", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    line = proc.stdout.readline()
    m = re.search(r"serial port (/dev/pts/\d+)", line)
    if m is None:
        proc.kill()
        raise AssertionError(f"no pty in {line!r}: {proc.communicate(timeout=10)}")
    return proc, line


def stop_sim(proc: subprocess.Popen[str], sig: int) -> tuple[int, str, str]:
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=30)
    return proc.returncode, out, err


@pytest.mark.hil
@pytest.mark.simavr
@pytest.mark.scenario
@realtime
@needs_simavr
def test_run_walks_the_robot_model_through_the_real_firmware_for_10_s(tmp_path: Path) -> None:
    sim, first = start_sim("--terrain", "flat", "--seed", "1")
    assert "plant: the robot model on flat ground (seed 1)" in first
    pty = first.split("serial port ")[1].split()[0]
    try:
        run = subprocess.run([*FOURPHASE, "run", "--quiet", "--port", pty, "--duration", "10",
                              "--log", str(tmp_path / "walk.mcap")],
                             capture_output=True, text=True, timeout=120, check=False)
    finally:
        code, out, err = stop_sim(sim, signal.SIGINT)
    assert run.returncode == 0, run.stdout + run.stderr
    assert code == 0, out + err
    m = re.search(r"simulated robot: walked ([0-9.]+) m in ([0-9.]+) s of firmware time "
                  r"\(([0-9.]+) m/min\), falls (\d+)", out)
    assert m is not None, out + err
    distance, falls = float(m.group(1)), int(m.group(4))
    summary = load_session(tmp_path / "walk.mcap").topic("/summary")[-1][1]
    note = f"{summary}; {m.group(0)}"
    samples, answered = summary["samples"], summary["answered"]
    assert distance > 0.2, note  # it walked (1.0-1.2 m in 10 s measured, 0 falls mostly)
    assert falls <= 2, note
    assert summary["lost"] == 0, note  # every sample the firmware sent arrived
    assert answered >= 0.99 * samples, note  # ... and was answered (0-8 skipped measured)
    assert summary["skipped"] <= 0.01 * samples, note
    assert summary["late"] <= 0.05 * samples, note  # 0-3.5 % measured, by the load
    assert samples >= 0.8 * 10 * 200, note  # simavr kept (nearly) real time: 92-99 %
    assert "DISARM acknowledged" in summary["safe_stop"], note


@pytest.mark.hil
@pytest.mark.simavr
@needs_simavr
def test_sigterm_ends_the_sim_with_what_the_robot_did_and_held_keeps_todays_plant() -> None:
    sim, first = start_sim("--terrain", "incline", "--seed", "4")
    assert "the robot model on incline ground (seed 4)" in first
    code, out, err = stop_sim(sim, signal.SIGTERM)
    assert code == 0, out + err
    assert re.search(r"simulated robot: walked 0\.00 m in [0-9.]+ s of firmware time", out)
    sim, first = start_sim("--plant", "held")
    assert "plant: held inputs (A/D 512, switches open)" in first
    code, out, err = stop_sim(sim, signal.SIGINT)
    assert code == 0 and "simulated robot" not in out, out + err


BAD = [
    (["--terrain", "lava"], "unknown terrain 'lava'"),
    (["--seed", "-2"], "argument --seed: a seed is an integer within 0.."),
    (["--plant", "held", "--terrain", "flat"], "--terrain and --seed are for the robot model"),
    (["--elf", "/nonexistent/fw.elf"], "firmware ELF /nonexistent/fw.elf does not exist"),
    (["--elf", "/tmp"], "firmware ELF /tmp is a directory, not an ELF file"),
    (["--elf", __file__], f"firmware ELF {__file__} is not an ELF file (no ELF header)"),
    (["--elf", os.path.realpath(sys.executable)], "is an ELF file for another processor"),
]


@pytest.mark.parametrize(("argv", "message"), BAD, ids=[" ".join(a) for a, _ in BAD])
def test_bad_options_are_refused_before_simavr_starts(argv: list[str], message: str) -> None:
    r = subprocess.run([*FOURPHASE, "firmware", "sim", *argv], capture_output=True, text=True,
                       timeout=60, check=False)
    assert r.returncode == 2, r.stdout + r.stderr
    assert message in r.stderr and "Traceback" not in r.stderr
    if argv[0] == "--elf":  # one line of ours (argparse's refusals add its usage): no simavr
        assert len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_an_avr_elf_header_is_taken_as_firmware(tmp_path: Path) -> None:
    from hil.simavr.board import elf_problem

    elf = tmp_path / "fw.elf"  # what avr-gcc writes: ELF32, little-endian, e_machine 83
    elf.write_bytes(b"\x7fELF\x01\x01\x01" + bytes(9) + (2).to_bytes(2, "little")
                    + (83).to_bytes(2, "little") + bytes(32))
    assert elf_problem(elf) is None
